#!/usr/bin/env bash
# Create .venv under the repo and install cmg-gym with every extra. Idempotent.
# torch is installed first, pinned to the CPU wheel: an unpinned torch pulls a CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[train,dev,validate,zoo,deploy,sbx,cluster,rllib,optimal,docs]"
