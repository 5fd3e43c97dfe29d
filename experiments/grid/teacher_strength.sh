#!/usr/bin/env bash
# The teacher's strength as a controlled variable (experiments/results/teacher_strength.md): WALT
# against raw waypoints on the tokens of world models that know more or less about the scene, in
# resumable pieces (every stage lands in the stage store; a rerun continues where it stopped).
#
#   bash experiments/grid/teacher_strength.sh             # WALT_HOME selects the store (default ./walt-outputs)
#   STEPS="candidates" bash ...                           # only some steps (candidates teachers report)
#   TEACHERS="default privileged" bash ...                # only some world models of step 2
#
# 1. candidates: stronger embedded world models (more epochs, a wider encoder), each trained, its
#    tokens cached and probed (experiments/world_model_probe.py). The stronger world model is chosen
#    from these by its own validation loss and probes only, never by a planner's score.
# 2. teachers: raw and walt at 3 seeds on the tokens of each world model: the default, the stronger
#    one (world_model=strong) and the privileged control (world_model=privileged, ours).
# 3. report: walt-report per world model (walt against raw, paired per seed and scene; its runs archived
#    in experiments/results/teacher_strength/runs_<world model>/) and each world model's teacher
#    discriminability, retrieval and change of walt - raw from the default's, in
#    experiments/diagnostics/teacher_strength.py (run on the archives, so it recomputes without the store).
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
steps=${STEPS:-candidates teachers report}
teachers=${TEACHERS:-default strong privileged}
logs=$home/logs/teacher_strength
declare -A candidates=(
  [epochs12]="world_model.train.epochs=12"
  [width32]="world_model.model.width=32"
)

if has candidates; then
  mkdir -p "$logs/candidates"
  for name in "${!candidates[@]}"; do
    over=${candidates[$name]}
    $train experiment=walt stage=world_model $quiet $over "hydra.run.dir=$logs/candidates/$name/world_model"
    $train experiment=walt stage=tokens $quiet $over "hydra.run.dir=$logs/candidates/$name/tokens"
    $python experiments/world_model_probe.py $over --out "$logs/candidates/probe_$name.md"
  done
  $python experiments/world_model_probe.py --out "$logs/candidates/probe_default.md"
fi

if has teachers; then
  for t in $teachers; do
    choice=(); [[ $t != default ]] && choice=("world_model=$t")
    $train -m "hydra.sweep.dir=$logs/$t" seed=$seeds experiment=raw,walt $quiet "${choice[@]}"
  done
fi

if has report; then
  items=()
  for t in $teachers; do
    [[ -d $logs/$t ]] || continue
    # each world model's runs archived (results.json, scenes.csv.gz): the table recomputes without the store
    $report "$logs/$t" --out "$logs/$t/report.md" --archive "experiments/results/teacher_strength/runs_$t"
    items+=("$t=experiments/results/teacher_strength/runs_$t")
  done
  $python experiments/diagnostics/teacher_strength.py "${items[@]}" --out experiments/results/teacher_strength.md
fi
