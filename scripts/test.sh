#!/usr/bin/env bash
# Set everything up, then run the default test suite (slow end-to-end checks excluded: see README).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export WANDB_MODE=offline OMP_NUM_THREADS=1
# two pytest-xdist workers, one per core (the tests use one torch thread each): about 7 minutes here
exec .venv/bin/python -m pytest -q -n 2 "$@"
