"""sb3_pixgoal: goal-reaching from pixels with contrastive encoders, for Stable-Baselines3."""

import os

# Headless rendering needs a GL backend chosen before mujoco is imported anywhere.
os.environ.setdefault("MUJOCO_GL", "egl")

from sb3_pixgoal import envs  # noqa: F401  (registers the PixelGoal* environments)
from sb3_pixgoal.common.encoders import GoalImageEncoder, PixelEncoder, load_pixel_encoder, save_pixel_encoder
from sb3_pixgoal.contrastive_td3 import ContrastiveTD3
from sb3_pixgoal.her.buffers import EncoderHerReplayBuffer

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as _file_handler:
    __version__ = _file_handler.read().strip()

__all__ = [
    "ContrastiveTD3",
    "EncoderHerReplayBuffer",
    "GoalImageEncoder",
    "PixelEncoder",
    "__version__",
    "load_pixel_encoder",
    "save_pixel_encoder",
]
