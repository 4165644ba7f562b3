#!/usr/bin/env bash
# Install into .venv (CPU torch pinned: an unpinned torch pulls a multi-GB CUDA build), then lint, test, build docs.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e ".[tests,docs]"
.venv/bin/ruff check sb3_pixgoal tests benchmarks experiments
.venv/bin/ruff format --check sb3_pixgoal tests benchmarks experiments
.venv/bin/python -m pytest -n 2 -q --durations=10 tests
.venv/bin/sphinx-build -W -q -b html docs docs/_build/html
