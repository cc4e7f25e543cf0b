#!/usr/bin/env bash
# The GPU check (issue 34): one run, one JSON file. <= 8 minutes on one H100.
#   DEVICE=cuda benchmarks/device_check.sh        # default: cuda where torch sees one, else cpu
#   DEVICE=cpu BUDGET=ci benchmarks/device_check.sh   # what CI runs (< 2 minutes)
# Writes $OUT/device_check.json if OUT is set, else outputs/device_check.json.
# Sections and figures: benchmarks/device_check.py. Exit status 1 if a section failed.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PY:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}"
DEVICE="${DEVICE:-$("$PY" -c 'import torch; print("cuda" if torch.cuda.is_available() else "cpu")')}"
BUDGET="${BUDGET:-full}"
if [ -n "${OUT:-}" ]; then JSON="$OUT/device_check.json"; else JSON="outputs/device_check.json"; fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" WANDB_MODE=offline MUJOCO_GL="${MUJOCO_GL:-egl}"
# a hard stop a little past the budget: the JSON of what finished is still written per section
exec timeout "${DEVICE_CHECK_TIMEOUT:-540}" "$PY" benchmarks/device_check.py \
    --device "$DEVICE" --budget "$BUDGET" --out "$JSON"
