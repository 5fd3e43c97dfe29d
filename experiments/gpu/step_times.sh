#!/usr/bin/env bash
# Paper-preset training steps on one CUDA GPU: fp32 vs bf16, eager vs torch.compile, for the world
# model, Stage 1 and Stage 2 (samples/s, peak memory, MFU against the card's dense bf16 peak).
# A few minutes on an H100/H200. Run from the repository root with walt installed:
#   bash experiments/gpu/step_times.sh [PEAK_TFLOPS]        # 989 for H100/H200 SXM (the default)
# Writes experiments/results/gpu_step_times.md.
set -euo pipefail
PEAK="${1:-989}"
python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name())"
python experiments/benchmarks/training_precision.py --device cuda --scale paper \
    --precision 32-true bf16-mixed --compile --repeats 3 --steps 20 --peak-tflops "$PEAK" \
    --out experiments/results/gpu_step_times.md
