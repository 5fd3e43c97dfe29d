# Stage 1: the dual-branch trajectory tokenizer (walt.models.tokenizer) and its objective.
# (paper) marks the WALT paper's values, (LeWM) LeWorldModel's, the rest are ours.
defaults:
  - _self_
  - objective: null         # ae | walt | jepa (conf/tokenizer/objective/), chosen by the experiment; raw and
                            # blind have no Stage 1
  - optim: warmup_cosine    # the optimiser, its schedule and the exported weights' average (conf/tokenizer/optim/):
                            # warmup_cosine (ours, by experiments/results/stage1_convergence.md) | paper
objective: null             # the objective's name, set by its file
task: null                  # the LightningModule that trains it (walt.tasks), set by its file
terms: {}                   # the objective's loss terms besides L_rec, by name: a _target_ and its settings each
model:                      # the network: walt.models.tokenizer.TokenizerConfig's fields
  _target_: walt.models.tokenizer.TrajectoryTokenizer
  num_poses: 8              # P (paper)
  num_tokens: 2             # K, q = P / K = 4 (paper)
  sem_channels: 24          # (paper)
  rec_channels: 8           # (paper)
  hidden: 128
  depth: 2
  heads: 4
  p_sem: 0.5                # probability of masking the whole z_sem before decoding (paper)
lambda_rec: 1.0
rec_loss: paper             # L_rec = E ||A_hat - A||_1 per trajectory, metres and radians (paper) | normalized:
                            # the mean error of per-waypoint standardised coordinates (walt.models.objectives)
lambda_kinematics: 0.0      # ours, beyond the paper (0: off): + the l1 error of the reconstruction's accelerations,
                            # jerks, yaw rates and yaw accelerations (EC's signals), each in units of EC's threshold
ema_decay: null             # ours, beyond the paper: the exported tokenizer (and its val metrics) is an exponential
                            # moving average of the weights with this decay (Lightning's EMAWeightAveraging); null:
                            # the last step's weights. Set by the optim preset (warmup_cosine: 0.99; paper: null)
compile: false              # torch.compile the network: not worth it on 2 CPU cores (training_precision_cpu.md)
train:                      # the only place for Stage 1's epochs and batch size
  epochs: 60                # ours: 30 (the stage1_convergence criterion's epochs) leaves a round trip that costs the
                            # planner ~1 PDMS and 5 EC points at every seed; 60 meets every target (round_trip_epochs_60.md)
  batch_size: 128           # global
  group_size: 4             # batches of groups of up to 4 consecutive scenes of a log: same-clip negatives, as
                            # the paper's flattened batch x frames (its clip length is not given; 4 is ours)
