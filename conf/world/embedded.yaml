# The embedded driving world (walt.data.synth): procedural maps, IDM traffic and an expert ego,
# written as NAVSIM-format logs, maps and metric caches into the stage store. scale/<scale>.yaml: what a
# scale preset changes.
defaults:
  - _self_
  - optional scale@_here_: ${scale}
kind: embedded
seed: 0                 # world.seed: one world for every variant and seed of a grid
logs: {train: 2000, val: 200, test: 400}
scenes_per_log: {train: 6, val: 5, test: 5}   # scenes per log (frame_interval 1): short logs keep each on its event
templates:              # shares of the logs of each split (allocated exactly, not sampled); each twin gets
                        # >= 0.7x its original and each of the six classes >= 10% of the scenes
  cruise: 0.2
  follow: 0.22
  follow_braking: 0.16
  overtake_left: 1.46
  overtake_right: 1.47
  overtake_blocked: 1.03
  lane_drop: 1.58
  lane_drop_twin: 1.11
  turn_left: 1.21
  turn_right: 1.12
  turn_red: 0.82
  t_junction: 2.13
  red_light: 0.19
  green_light: 0.24
  start_light: 1.68
  start_light_red: 1.17
  start_queue: 2.48
  queue_stopped: 1.73
workers: 2              # processes; the world does not depend on it
progress: true
preview: 0              # render this many scenes to PNG in the run folder (walt-synth preview=N)
