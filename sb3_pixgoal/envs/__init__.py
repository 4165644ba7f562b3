"""Pixel goal environments, registered with gymnasium on import.

Registration only names entry points, so ``import sb3_pixgoal`` does not import mujoco or create a GL context.
"""

from typing import Any

import gymnasium as gym

#: Registered id -> entry point.
ENV_IDS = {
    "PixelGoalReacher-v0": "sb3_pixgoal.envs.dmc:PixelGoalReacherEnv",
    "PixelGoalPointMass-v0": "sb3_pixgoal.envs.dmc:PixelGoalPointMassEnv",
    "PixelGoalFetchReach-v0": "sb3_pixgoal.envs.fetch:PixelGoalFetchReachEnv",
    "PixelGoalDMC-v0": "sb3_pixgoal.envs.wrapper:make_pixel_goal_dmc",
    "PixelGoalWalkerPose-v0": "sb3_pixgoal.envs.pose:make_walker_pose",
    "PixelGoalQuadrupedPose-v0": "sb3_pixgoal.envs.pose:make_quadruped_pose",
}

for _env_id, _entry_point in ENV_IDS.items():
    if _env_id not in gym.registry:
        # gym.make returns the env itself: gymnasium 1.x wrappers do not forward compute_reward, which SB3's check_env
        # and HER call. The env truncates itself, checks its own inputs and refuses step() before reset().
        gym.register(
            id=_env_id, entry_point=_entry_point, max_episode_steps=None, order_enforce=False, disable_env_checker=True
        )

_LAZY = {
    "PixelGoalEnv": "sb3_pixgoal.envs.base",
    "PixelGoalReacherEnv": "sb3_pixgoal.envs.dmc",
    "PixelGoalPointMassEnv": "sb3_pixgoal.envs.dmc",
    "PixelGoalFetchReachEnv": "sb3_pixgoal.envs.fetch",
    "PixelGoalDMCEnv": "sb3_pixgoal.envs.wrapper",
    "PixelGoalWrapper": "sb3_pixgoal.envs.wrapper",
    "FastRenderer": "sb3_pixgoal.envs.render",
}


def __getattr__(name: str) -> Any:
    # Lazy: the env classes import mujoco, which fails at import time on a bad MUJOCO_GL.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ENV_IDS", *_LAZY]
