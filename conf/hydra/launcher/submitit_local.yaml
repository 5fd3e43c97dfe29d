# Hydra's submitit launcher on this machine (pip install walt[sweep]): each sweep point a separate
# local job (process), as on a cluster, with its log folder inside the sweep folder. For trying a
# grid's jobs and their requeueing before submitting them to SLURM (hydra/launcher=submitit_slurm).
# Merged over the plugin's own typed config of this name (hydra_submitit_launcher.config.LocalQueueConf).
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 240
nodes: 1
tasks_per_node: 1
gpus_per_node: null
cpus_per_task: null
