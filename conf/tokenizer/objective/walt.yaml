# @package tokenizer
# walt: L_rec + lambda_align * L_WALT, the semantic channels aligned with the frozen world model's tokens
# (walt.models.alignment.AlignmentTerm). scale/walt_<scale>.yaml holds what a scale preset changes.
defaults:
  - _self_
  - optional scale@_here_: walt_${scale}
objective: walt
task: walt.tasks.TokenizerPretraining
terms:
  align:
    _target_: walt.models.alignment.AlignmentTerm
    lambda_align: 0.1         # (paper)
    hidden: 256               # projector g: z_sem -> d_w
    init_temperature: 0.07    # alpha = exp(s), s from ln(1/0.07) (CLIP)
    max_scale: 100.0          # s clamped to [0, ln 100] after each step (CLIP)
    scale_reach: 0.5          # s's own learning rate lets it reach ln 100 within half the schedule (ours: at the
                              # tokenizer's lr it cannot; experiments/results/stage1_curves.md); null: the shared lr
    centre_teacher: false     # ours, beyond the paper: teacher tokens minus their per-position train mean
