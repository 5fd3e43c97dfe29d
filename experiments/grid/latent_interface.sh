#!/usr/bin/env bash
# The latent-interface study on the embedded default (experiments/results/latent_interface.md), in
# resumable pieces: every stage lands in the stage store, so rerunning this script after an
# interruption continues where it stopped. Seed 0 of every experiment comes first.
#
#   bash experiments/grid/latent_interface.sh            # WALT_HOME selects the store (default ./walt-outputs)
set -euo pipefail
train=${WALT_TRAIN:-walt-train}

# 1. The ablation at the paper-faithful defaults: six experiments x three seeds.
$train -m seed=0,1,2 experiment=walt,ae,raw,jepa,repa,blind

# 2. Beyond the paper, each a switch (ours):
#    the centred teacher (walt only: the other objectives have no teacher),
$train -m seed=0,1,2 experiment=walt tokenizer.align.centre_teacher=true
#    the kinematic reconstruction term (every variant with a tokenizer; repa reuses jepa's),
$train -m seed=0,1,2 experiment=ae,jepa,walt tokenizer.lambda_kinematics=1.0
#    and plans whose starting noise is shared by the scenes of a log (every variant; replans and
#    rescores the trained planners of step 1).
$train -m seed=0,1,2 experiment=raw,ae,jepa,repa,walt,blind plan.noise=log
