#!/usr/bin/env bash
# Install into .venv, then train ContrastiveTD3 on FetchReach from pixels for 3,000 gradient updates: model, logs,
# a success curve on the development set (success.png), the goal frame beside the agent's frames (rollouts.png), and
# runs/demo/demo.json: the whole command's wall clock (install included) and the final model's score.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)
export MUJOCO_GL="${MUJOCO_GL:-egl}"
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e .
.venv/bin/sb3-pixgoal train --env PixelGoalFetchReach-v0 --timesteps 4000 --eval-freq 1500 --log-formats csv \
    --output runs/demo --overwrite "$@"
.venv/bin/sb3-pixgoal plot runs/demo --title demo --output runs/demo/success.png
.venv/bin/python - "$start" <<'PY'
import json, platform, sys, time
summary = json.load(open("runs/demo/summary.json"))
try:
    cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
except (OSError, StopIteration):
    cpu = platform.machine()
demo = dict(
    command_wall_clock_s=round(time.time() - int(sys.argv[1])),
    train_wall_clock_s=summary["wall_clock_s"],
    success_rate=summary["success_rate"],
    eval_pairs=summary["eval_pairs"],
    n_updates=summary["n_updates"],
    cpu=cpu,
)
open("runs/demo/demo.json", "w").write(json.dumps(demo, indent=2) + "\n")
print(json.dumps(demo))
PY
