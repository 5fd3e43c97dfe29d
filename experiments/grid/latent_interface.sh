#!/usr/bin/env bash
# The latent-interface study on the embedded default (experiments/results/latent_interface.md), in
# resumable pieces: every stage lands in the stage store, so rerunning this script after an
# interruption continues where it stopped (finished stages are reused). Seed 0 of every experiment
# comes first. Each step is one sweep in a folder of its own under <logs>/latent_interface/; the
# last lines report them and archive their scores (walt-report --archive) beside this study's tables.
#
#   bash experiments/grid/latent_interface.sh    # WALT_HOME selects the store (default ./walt-outputs)
#   STEPS="ablation noise" bash ...              # only some steps (ablation noise centred kinematics)
#   NOISES="log zero" bash ...                   # the plan-noise switches the noise step replans with
#   SEEDS=3,4 EXPERIMENTS=raw,walt,ae,jepa STEPS=ablation bash ...  # more seeds of some experiments
#
# The steps are independent sweeps over one store (its entries are locked while built), so two
# shells may run different steps, or the same step over different experiments, at the same time.
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
# The default steps are those the converged default's diagnostics call for (latent_interface.md §5):
# z0 = 0 recovers 17 of walt's 19 EC points to its ceiling (ec_decomposition_converged.md), one noise per
# log moves EC within its seed spread, so only `zero` replans; the teacher still barely tells scenes
# apart (§1), so the centred teacher retrains; the round trip's kinematic errors are closed (its
# ceiling's EC is within 2 points of the human's, round_trip_epochs_60.md), so the kinematic term does not.
steps=${STEPS:-ablation noise centred}
noises=${NOISES:-zero}
experiments=${EXPERIMENTS:-walt,ae,raw,jepa,repa,blind}
logs=$home/logs/latent_interface
archive=${ARCHIVE:-experiments/results/latent_interface/runs}
sweep() { local dir=$1; shift; $train -m "hydra.sweep.dir=$logs/$dir" "$@"; }

# 1. The ablation at the defaults (Stage 1 converged: warm-up + cosine, EMA 0.99, 60 epochs): six experiments x three seeds.
has ablation && sweep ablation seed=$seeds experiment=$experiments

# 2. Beyond the paper, each a switch (ours), its runs named by experiment_name (which only names them):
#    the centred teacher (walt only: the other objectives have no teacher);
has centred && sweep centred seed=$seeds experiment=walt experiment_name=walt_centred tokenizer.terms.align.centre_teacher=true
#    plans whose starting noise is shared by the scenes of a log, or zero (every variant; these replan
#    and rescore the planners of step 1; report them against raw_log_noise / raw_zero_noise);
if has noise; then
  for noise in $noises; do
    for e in raw ae jepa repa walt blind; do
      sweep noise_$noise/$e seed=$seeds experiment=$e experiment_name=${e}_${noise}_noise plan.noise=$noise
    done
  done
fi
#    the kinematic reconstruction term (every variant with a tokenizer; repa's is jepa's), at the weight
#    that makes a lone xy error at one waypoint cost as much in it as in L_rec (it costs 151x its size
#    there: EC's thresholds at dt = 0.5 s); weight 1 let it swamp L_rec (val ADE 0.89 m, walt seed 0).
if has kinematics; then
  for e in walt ae jepa; do
    sweep kinematics/$e seed=$seeds experiment=$e experiment_name=${e}_kinematics tokenizer.lambda_kinematics=0.0066
  done
fi

# 3. The tables and the scores, archived out of the store. Each switch: its effect on every variant
#    (--switch: <e><suffix> paired with <e>), and for the noise the variants against raw under it.
ablation=$logs/ablation
[[ -d $ablation ]] && $report $ablation --out $logs/report_ablation.md --archive $archive
[[ -d $logs/centred ]] && $report $ablation $logs/centred --switch _centred --out $logs/report_centred.md --archive $archive
for noise in log zero; do
  if [[ -d $logs/noise_$noise ]]; then
    $report $ablation $logs/noise_$noise --switch _${noise}_noise --out $logs/report_noise_$noise.md --archive $archive
    $report $logs/noise_$noise --baseline raw_${noise}_noise --out $logs/report_noise_${noise}_to_raw.md
  fi
done
[[ -d $logs/kinematics ]] && $report $ablation $logs/kinematics --switch _kinematics --out $logs/report_kinematics.md --archive $archive
true
