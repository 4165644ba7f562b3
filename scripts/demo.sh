#!/usr/bin/env bash
# Install into .venv, then train ContrastiveTD3 on FetchReach from pixels for 3,000 gradient updates: model, logs,
# a success curve on the development set (success.png) and the goal frame beside the agent's frames (rollouts.png).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e .
.venv/bin/sb3-pixgoal train --env PixelGoalFetchReach-v0 --timesteps 4000 --eval-freq 1500 --log-formats csv \
    --output runs/demo --overwrite "$@"
.venv/bin/sb3-pixgoal plot runs/demo --title demo --output runs/demo/success.png
