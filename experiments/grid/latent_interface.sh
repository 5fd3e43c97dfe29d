#!/usr/bin/env bash
# The latent-interface study on the embedded default (experiments/results/latent_interface.md), in
# resumable pieces: every stage lands in the stage store, so rerunning this script after an
# interruption continues where it stopped (finished stages are reused). Seed 0 of every experiment
# comes first. Then:  walt-report <the sweep folders under walt-outputs/logs/all/multiruns/>
#
#   bash experiments/grid/latent_interface.sh            # WALT_HOME selects the store (default ./walt-outputs)
set -euo pipefail
train=${WALT_TRAIN:-walt-train}
seeds=${SEEDS:-0,1,2}

# 1. The ablation at the paper-faithful defaults: six experiments x three seeds.
$train -m seed=$seeds experiment=walt,ae,raw,jepa,repa,blind

# 2. Beyond the paper, each a switch (ours), its runs named by experiment_name (which only names them):
#    the centred teacher (walt only: the other objectives have no teacher);
$train -m seed=$seeds experiment=walt experiment_name=walt_centred tokenizer.align.centre_teacher=true
#    plans whose starting noise is shared by the scenes of a log, or zero (every variant; these replan
#    and rescore the planners of step 1; report them against raw_log_noise / raw_zero_noise);
for noise in log zero; do
  for e in raw ae jepa repa walt blind; do
    $train -m seed=$seeds experiment=$e experiment_name=${e}_${noise}_noise plan.noise=$noise
  done
done
#    the kinematic reconstruction term (every variant with a tokenizer; repa's is jepa's), at the weight
#    that makes a lone xy error at one waypoint cost as much in it as in L_rec (it costs 151x its size
#    there: EC's thresholds at dt = 0.5 s); weight 1 let it swamp L_rec (val ADE 0.89 m, walt seed 0).
for e in walt ae jepa; do
  $train -m seed=$seeds experiment=$e experiment_name=${e}_kinematics tokenizer.lambda_kinematics=0.0066
done
