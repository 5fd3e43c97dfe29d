# @package tokenizer
# Stage 1 as the paper gives it: AdamW at a constant learning rate of 1e-4, the last step's weights
# exported (walt.models.optim.OptimConfig). The preset of scale=paper; tokenizer/optim=paper elsewhere.
optim:
  lr: 1.0e-4                # constant (paper)
  betas: [0.9, 0.999]       # AdamW (torch's default)
  weight_decay: 0.01
  schedule: constant
  warmup_steps: 0
  floor: 0.0
  decay_vectors: false      # no decay on biases, norms, the logit scale and positional embeddings
ema_decay: null             # no average: the last step's weights (paper)
