#!/usr/bin/env bash
# A round trip that costs the planner nothing (experiments/results/round_trip.md): the latent ceiling of
# every tokenizer of the default at 3 seeds and, where it misses its targets, what limits it, in resumable
# pieces (every tokenizer lands in the stage store; a rerun continues where it stopped).
#
#   bash experiments/grid/round_trip.sh              # WALT_HOME selects the store (default ./walt-outputs)
#   STEPS="default" bash ...                         # only some steps (default diagnostics epochs)
#   OBJECTIVES="ae" DIAGNOSTICS="p_sem0 depth4" bash ... # only some diagnostics of step 2
#
# 1. default: Stage 1 of ae, walt and jepa (repa's tokenizer is jepa's) at 3 seeds, and their latent
#    ceilings on the test split against the targets (walt.analysis.ceiling.CeilingTargets).
# 2. diagnostics: one change at a time at seed 0, each a candidate cause named by the question it asks:
#    the semantic mask's share (p_sem = 0: z_rec never decodes alone), L_rec's weighting of headings (the
#    normalised L_rec weighs each coordinate by its spread instead of metres + radians), capacity (depth 4,
#    hidden 256) and, to tell the schedule from the budget, twice the epochs.
# 3. epochs: every tokenizer of step 1 at EPOCHS epochs (default 60, the one change of step 2 that met
#    every target at seed 0), 3 seeds, and their ceilings: does the budget, not the network, limit it?
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
steps=${STEPS:-default diagnostics epochs}
epochs=${EPOCHS:-60}
objectives=${OBJECTIVES:-ae walt}
diagnostics=${DIAGNOSTICS:-p_sem0 normalized depth4 hidden256 epochs60}
logs=$home/logs/round_trip
results=${RESULTS:-experiments/results}
declare -A change=(
  [p_sem0]="tokenizer.model.p_sem=0.0"
  [normalized]="tokenizer.rec_loss=normalized"
  [depth4]="tokenizer.model.depth=4"
  [hidden256]="tokenizer.model.hidden=256"
  [epochs60]="tokenizer.train.epochs=60"
)
ceiling() { $python experiments/diagnostics/latent_ceiling.py --walt-home "$home" --no-progress "$@"; }

if has default; then
  $train -m "hydra.sweep.dir=$logs/default" stage=tokenizer seed=$seeds experiment=ae,walt,jepa $quiet
  ceiling --experiment ae --experiment walt --experiment jepa --seeds "$seeds" --out "$results/round_trip.md"
fi

if has diagnostics; then
  args=()
  for e in $objectives; do
    args+=(--experiment "$e")
    for d in $diagnostics; do
      $train stage=tokenizer seed=0 experiment=$e ${change[$d]} $quiet "hydra.run.dir=$logs/diagnostics/$e/$d"
      args+=(--experiment "$e ${change[$d]}")
    done
  done
  ceiling "${args[@]}" --seeds 0 --out "$results/round_trip_diagnostics.md"
fi

if has epochs; then
  $train -m "hydra.sweep.dir=$logs/epochs_$epochs" stage=tokenizer seed=$seeds experiment=ae,walt,jepa \
    tokenizer.train.epochs=$epochs $quiet
  ceiling --experiment "ae tokenizer.train.epochs=$epochs" --experiment "walt tokenizer.train.epochs=$epochs" \
    --experiment "jepa tokenizer.train.epochs=$epochs" --seeds "$seeds" --out "$results/round_trip_epochs_$epochs.md"
fi
