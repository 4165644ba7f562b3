#!/usr/bin/env bash
# Install into .venv (CPU torch pinned: an unpinned torch pulls a multi-GB CUDA build), then lint, test, build docs,
# build the wheel and train from it in a fresh venv; then the tests again in .venv-lowest, made afresh, on the lowest
# versions of setup.cfg's tested range.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"
versions() {
    "$1" -c 'from importlib.metadata import version as v
print("testing with", *(f"{p} {v(p)}" for p in ("mujoco", "dm-control", "gymnasium-robotics")))'
}
# The PostgreSQL sweep test (tests/test_zoo.py) starts a throwaway server of its own; install the server only where
# the image lacks it (without root or apt-get, that test skips and says why).
if ! command -v initdb >/dev/null && ! compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        apt-get update -qq && apt-get install -y -qq postgresql >/dev/null
    fi
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e ".[tests,docs]"
.venv/bin/ruff check sb3_pixgoal tests benchmarks experiments
.venv/bin/ruff format --check sb3_pixgoal tests benchmarks experiments
versions .venv/bin/python
.venv/bin/python -m pytest -n 2 -q --durations=10 tests
.venv/bin/sphinx-build -W -q -b html docs docs/_build/html

# The sdist and wheel; the wheel installed (not -e) in a fresh venv trains from outside the tree, so that a file the
# package reads at run time and the wheel lacks fails here.
rm -rf dist .venv-wheel
.venv/bin/python -m build -q --outdir dist .
python3 -m venv .venv-wheel
.venv-wheel/bin/pip install -q torch==2.13.0
.venv-wheel/bin/pip install -q dist/sb3_pixgoal-*.whl
(cd "$(mktemp -d)" && "$OLDPWD/.venv-wheel/bin/python" "$OLDPWD/scripts/wheel_smoke.py")

rm -rf .venv-lowest
python3 -m venv .venv-lowest
.venv-lowest/bin/pip install -q torch==2.13.0
.venv-lowest/bin/pip install -q -c scripts/lowest-constraints.txt -e ".[tests]"
versions .venv-lowest/bin/python
.venv-lowest/bin/python -m pytest -n 2 -q --durations=10 tests
