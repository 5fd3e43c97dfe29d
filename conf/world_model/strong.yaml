# A stronger embedded world model (ours, for the teacher-strength study, experiments/results/teacher_strength.md):
# the default's network and targets trained for 12 epochs instead of 4. Chosen among the candidates of
# experiments/grid/teacher_strength.sh (12 epochs; width 32) by its own validation loss (the lowest), its probes
# no worse than the default's; never by a planner's score. Its tokens are Stage 1's teacher and Stage 2's
# condition alike.
defaults:
  - embedded
  - _self_
train:
  epochs: 12
