# Sourced by the grid scripts of this folder: the commands they run, the seeds, the store, the quiet
# overrides of long sweeps and `has STEP` (whether STEP is among the script's $steps).
set -euo pipefail
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-PASSIVE}  # jobs that share cores: no OpenMP spin-waiting
train=${WALT_TRAIN:-walt-train}
report=${WALT_REPORT:-walt-report}
python=${PYTHON:-python}
seeds=${SEEDS:-0,1,2}
home=${WALT_HOME:-walt-outputs}
quiet="world.progress=false world_model.progress=false data.progress=false trainer.enable_progress_bar=false"
has() { [[ " $steps " == *" $1 "* ]]; }
