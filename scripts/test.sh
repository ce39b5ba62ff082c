#!/usr/bin/env bash
# Set everything up, then run the default test suite (slow end-to-end checks excluded: see README).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export WANDB_MODE=offline OMP_NUM_THREADS=1
exec .venv/bin/python -m pytest -q "$@"
