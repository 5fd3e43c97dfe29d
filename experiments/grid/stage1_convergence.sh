#!/usr/bin/env bash
# Stage 1's convergence on the embedded default (experiments/results/stage1_convergence.md): the paper's
# constant 1e-4 against schedules that converge within the same 30 epochs, for ae and walt, 3 seeds
# each, in resumable pieces (every tokenizer lands in the stage store; a rerun continues where it
# stopped). Each step is one sweep in a folder of its own under <logs>/stage1_convergence/.
#
#   bash experiments/grid/stage1_convergence.sh        # WALT_HOME selects the store (default ./walt-outputs)
#   STEPS="peak" bash ...                              # only some steps (peak settings)
#   PEAK=1e-3 STEPS=settings bash ...                  # the settings at a peak chosen by the criterion
#   SETTINGS="cosine cosine_ema" PEAK=1e-3 STEPS=settings bash ...   # only some of step 2's settings
#   EXTRA="scale=tiny" bash ...                        # more overrides for every sweep
#
# The criterion, the same for every tokenizer and fixed before any planner trains
# (experiments/diagnostics/stage1_convergence.py): a setting converges when the band of its last 5
# epochs' val ADE lies within 1.2x of their median; among those, the lowest median val ADE wins.
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
steps=${STEPS:-peak settings}
peaks=${PEAKS:-3e-4,1e-3,3e-3}
warmup=${WARMUP:-200}      # linear warm-up steps of the cosine schedule (ours: about 7% of the 2,790 steps)
ema=${EMA:-0.999}          # the EMA's decay per step (ours; Lightning's default); EMA=0.99: folders *_ema_0.99
settings=${SETTINGS:-paper paper_ema cosine cosine_ema}
logs=$home/logs/stage1_convergence
# Every setting starts from the paper's preset (constant 1e-4, no average) and changes only what it names,
# so the default (tokenizer/optim=warmup_cosine, the criterion's choice) never leaks into a candidate.
sweep() { local dir=$1; shift; $train -m "hydra.sweep.dir=$logs/$dir" stage=tokenizer experiment=ae,walt tokenizer/optim=paper $quiet ${EXTRA:-} "$@"; }
runs() { [[ " $settings " == *" $1 "* ]]; }
cosine="tokenizer.optim.schedule=cosine tokenizer.optim.warmup_steps=$warmup tokenizer.optim.floor=0.0"

# 1. The peak of a warm-up + cosine schedule, by a small sweep at seed 0.
has peak && sweep peak seed=0 $cosine tokenizer.optim.lr=$peaks

# 2. Every setting at 3 seeds: the paper's constant, the constant with an EMA of the weights, the
#    schedule at the chosen peak, and both (PEAK: the peak step 1's criterion chose).
if has settings; then
  peak=${PEAK:?set PEAK to the peak the criterion chose from step 1 (stage1_convergence.py)}
  if runs paper; then sweep paper seed=$seeds; fi
  tag=$([[ $ema == 0.999 ]] && echo "" || echo "_$ema")   # another decay: a sweep folder of its own
  if runs paper_ema; then sweep paper_ema$tag seed=$seeds tokenizer.ema_decay=$ema; fi
  if runs cosine; then sweep cosine seed=$seeds $cosine tokenizer.optim.lr=$peak; fi
  if runs cosine_ema; then sweep cosine_ema$tag seed=$seeds $cosine tokenizer.optim.lr=$peak tokenizer.ema_decay=$ema; fi
fi
