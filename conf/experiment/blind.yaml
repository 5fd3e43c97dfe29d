# @package _global_
# blind (control): the raw planner, but every scene is conditioned on the world-model tokens of
# another scene of its split, so the comparison with raw shows what the tokens are worth.
experiment_name: blind
planner:
  target: raw
data:
  shuffle_tokens: true
