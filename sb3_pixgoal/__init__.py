"""sb3_pixgoal: goal-reaching from pixels with contrastive encoders, for Stable-Baselines3."""

import os

# Headless rendering needs a GL backend chosen before mujoco is imported anywhere.
os.environ.setdefault("MUJOCO_GL", "egl")

from sb3_pixgoal import envs  # noqa: E402,F401  (registers the PixelGoal* environments)

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as _file_handler:
    __version__ = _file_handler.read().strip()

__all__ = ["__version__"]
