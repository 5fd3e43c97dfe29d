# @package tokenizer
# Stage 1's default (ours): AdamW with a linear warm-up to 1e-3 and a cosine decay to zero over the stage's
# epochs, and an exponential moving average of the weights (decay 0.99, a horizon of about one epoch of the
# default's 93 steps) as the exported tokenizer. The scale translation of "the paper's converged tokenizer":
# the criterion of experiments/results/stage1_convergence.md chose it before any planner was trained (the
# peak by a sweep at seed 0, experiments/results/stage1_convergence_peak.md). The paper's constant 1e-4:
# tokenizer/optim=paper.
optim:
  lr: 1.0e-3                # the peak (ours, by the sweep)
  betas: [0.9, 0.999]       # AdamW (torch's default)
  weight_decay: 0.01
  schedule: cosine
  warmup_steps: 200         # ours: about 7% of the default's 2,790 steps
  floor: 0.0                # the last step's rate, as a fraction of the peak
  decay_vectors: false      # no decay on biases, norms, the logit scale and positional embeddings
ema_decay: 0.99             # ours (Lightning's EMAWeightAveraging): the exported weights and their val metrics
