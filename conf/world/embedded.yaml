# The embedded driving world (walt.data.synth): procedural maps, IDM traffic and an expert ego,
# written as NAVSIM-format logs, maps and metric caches into the stage store.
kind: embedded
seed: 0                 # world.seed: one world for every variant and seed of a grid
logs: {train: 1500, val: 200, test: 400}
scenes_per_log: {train: 8, val: 5, test: 5}   # scenes per log with frame_interval 1 (short val/test logs)
templates:              # relative weights of the scenario templates (twins balance their originals)
  cruise: 0.3
  follow: 0.3
  follow_braking: 0.4
  overtake_left: 1.7
  overtake_right: 1.6
  overtake_blocked: 0.9
  lane_drop: 1.0
  lane_drop_twin: 0.6
  turn_left: 1.4
  turn_right: 1.3
  turn_red: 0.8
  t_junction: 0.7
  red_light: 0.4
  green_light: 0.4
  start_light: 2.2
  start_light_red: 0.7
  start_queue: 2.2
  queue_stopped: 0.7
workers: 2              # processes; the world does not depend on it
progress: true
preview: 0              # render this many scenes to PNG in the run folder (walt-synth preview=N)
