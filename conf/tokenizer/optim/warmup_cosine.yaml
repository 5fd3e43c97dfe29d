# Stage 1's optimiser as a warm-up + cosine schedule (ours): AdamW with a linear warm-up to 1e-3 and a
# cosine decay to zero over the stage's epochs (tokenizer/optim=warmup_cosine). The peak was chosen by a
# sweep at seed 0 (experiments/results/stage1_convergence_peak.md); whether it becomes the default, the
# scale translation of "the paper's converged tokenizer", is decided by the criterion of
# experiments/results/stage1_convergence.md. The paper's constant: tokenizer/optim=paper (the default).
lr: 1.0e-3                # the peak (ours, by the sweep)
betas: [0.9, 0.999]       # AdamW (torch's default)
weight_decay: 0.01
schedule: cosine
warmup_steps: 200         # ours: about 7% of the default's 2,790 steps
floor: 0.0                # the last step's rate, as a fraction of the peak
decay_vectors: false      # no decay on biases, norms, the logit scale and positional embeddings
