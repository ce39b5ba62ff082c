#!/usr/bin/env bash
# Create .venv and install tr-forest with its dev extra. Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c "import tr_forest, torchrl, pytest, xdist, stable_baselines3, moviepy, psutil, onnxruntime, onnxscript" >/dev/null 2>&1; then
  .venv/bin/pip install --upgrade pip >/dev/null
  .venv/bin/pip install -e '.[dev]'
fi
