# Hydra's submitit launcher on SLURM (pip install walt[sweep]), as walt runs it: one SLURM job per
# sweep point, each running the whole stage chain of that point against the shared stage store. Each
# task of a job is one DDP rank (Lightning's SLURM environment): with trainer=ddp give
# tasks_per_node = gpus_per_node and trainer.num_nodes = nodes (docs/training.md, "On a cluster").
# Merged over the plugin's own typed config of this name (hydra_submitit_launcher.config.SlurmQueueConf).
submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # each job's sbatch script, stdout/stderr, pickles
timeout_min: 240          # the job's time limit (a stage resumes from the store after a requeue)
nodes: 1
tasks_per_node: 1         # = gpus_per_node for trainer=ddp: one task per GPU, each a rank
gpus_per_node: null
cpus_per_task: 8          # data.num_workers of the paper scale
mem_gb: null
partition: null
account: null
constraint: null
qos: null
signal_delay_s: 120       # SIGUSR1 this long before the time limit: the job is checkpointed and requeued
max_num_timeout: 3        # requeues after a time-out or preemption: the stage store resumes each
additional_parameters: {} # any other sbatch option, e.g. {mail-type: END, mail-user: me@lab.org}
array_parallelism: 256    # jobs of one sweep running at once
setup: null               # shell lines run before srun, e.g. ["source ~/venvs/walt/bin/activate"]
