# Stage 2: the rectified-flow planner (walt.models.planner.TrajDiT, walt.models.flow.RectifiedFlow).
# (paper) marks the WALT paper's values, (Epona) Epona's TrajDiT, (REPA) REPA's, the rest are ours.
defaults:
  - _self_
  - objective: flow         # flow | repa (conf/planner/objective/): the rectified-flow loss, plus REPA-Traj
target: null                # raw | latent, set by the experiment
objective: null             # the objective's name, set by its file
task: null                  # the LightningModule that trains it (walt.tasks), set by its file
model:                      # the network: walt.models.planner.PlannerConfig's fields (the token shapes
  _target_: walt.models.planner.TrajDiT   # and the condition's width and grid come from the data)
  hidden: 128               # 1024 (Epona) at scale=paper
  heads: 4                  # 8 (Epona)
  dual_blocks: 2            # 1 (Epona)
  single_blocks: 2          # 1 (Epona)
  mlp_ratio: 4.0            # (Epona)
  qkv_bias: true            # (Epona)
  cond_pos: true            # learned 2-D positional embedding of the world-model grid cells
  cond_pool: [4, 4]         # average-pool the 8 x 8 world-model grid for the planner (null: every token)
  ego_channels: 8           # ego-status token: velocity, acceleration, driving command (0: none)
  rope_theta: 10000.0       # (Epona)
flow:
  steps: 10                 # Euler steps on a uniform grid, the same for every variant
  sample_seed: 0            # keys the starting noise of each scene's plan
optim:                      # walt.models.optim.OptimConfig
  lr: 2.0e-4
  betas: [0.9, 0.95]        # (Epona)
  weight_decay: 0.01        # (Epona)
  schedule: cosine          # cosine to `floor` after a linear warm-up (or constant after it)
  warmup_steps: 200
  floor: 0.0
  decay_vectors: false      # no decay on biases, norms and the condition's positional embeddings
compile: false              # torch.compile the network: not worth it on 2 CPU cores (training_precision_cpu.md)
train:                      # the only place for Stage 2's epochs and batch size
  epochs: 20
  batch_size: 64            # global
  eval_batch_size: 256      # planning the val split after training
  val_every: 5              # epochs between validations (sampled plans, open-loop errors)
