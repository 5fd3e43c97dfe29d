# A privileged world model (ours, a control, never a deployable setting): the embedded world model's
# encoder also given the ground-truth future (+0.5 ... +2.0 s) of the other vehicles and the red
# lights, not the ego's: what a perfect world model would predict. Pretrained as the embedded one
# (the same targets), then frozen; its tokens are Stage 1's teacher and Stage 2's condition alike.
defaults:
  - embedded
  - _self_
name: walt-bev-world-model-privileged
privileged: [vehicles, red_lights]   # walt.world_model.bev.PRIVILEGED
