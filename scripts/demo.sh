#!/usr/bin/env bash
# Install into .venv, then a short ContrastiveTD3 run on reacher that writes a model, CSV logs and an image strip.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e .
.venv/bin/sb3-pixgoal train --env PixelGoalReacher-v0 --timesteps 2000 --learning-starts 500 --eval-freq 1000 --n-eval 4 --output runs/demo --overwrite "$@"
