# @package tokenizer
# jepa: L_rec + JEPA-Traj (lambda_pred * L_pred + lambda_sigreg * SIGReg) on the semantic channels
# (walt.models.jepa.JEPATrajTerm). scale/jepa_<scale>.yaml holds what a scale preset changes.
defaults:
  - _self_
  - optional scale@_here_: jepa_${scale}
objective: jepa
task: walt.tasks.JEPATrajPretraining
terms:
  jepa:
    _target_: walt.models.jepa.JEPATrajTerm
    lambda_pred: 1.0          # (LeWM)
    lambda_sigreg: 5.0e-4     # (paper)
    sigreg_reference_batch: 128   # the batch size lambda_sigreg refers to (LeWM's)
    slices: 1024              # (LeWM)
    knots: 17                 # (LeWM)
    t_max: 3.0                # (LeWM)
    predictor:                # the tokenizer's width, depth and heads unless set
      hidden: ${tokenizer.model.hidden}
      depth: ${tokenizer.model.depth}
      heads: ${tokenizer.model.heads}
