"""
The true-state control of a pixel goal env: the same task, starts, goals and success, observed as vectors.

It tells "can TD3 + HER solve this goal-conditioned problem at this budget" apart from "can it from pixels", at a
fraction of a pixel run's cost (no frames are rendered).
"""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_pixgoal.envs.base import PixelGoalEnv

#: The rewards :class:`TrueStateGoalEnv` can give: the env's success as 0 / -1, or minus its scaled distance.
STATE_REWARDS = ("sparse", "dense")


def observes_true_state(observation_space: gym.Space) -> bool:
    """
    :param observation_space: A model's observation space.
    :return: Whether it is a true-state control's (vector observations), which acts in a :class:`TrueStateGoalEnv`.
    """
    observation = getattr(observation_space, "spaces", {}).get("observation")
    return observation is not None and len(observation.shape) == 1


class TrueStateGoalEnv(gym.Wrapper):
    """
    A pixel goal env observed through its true state: ``observation`` is the env's
    :meth:`~sb3_pixgoal.envs.base.PixelGoalEnv.state_observation` (the state and, on dm_control, the joint
    velocities), ``achieved_goal`` the state success is measured on (``info["state"]``) and ``desired_goal`` the
    goal's (``info["goal_state"]``). No frame is rendered. Resets take the env's ``start_state`` / ``goal_state``
    options, so the evaluation sets of the pixel env apply unchanged, and ``info`` is the env's.

    :meth:`compute_reward` is vectorised over a batch, as SB3's ``HerReplayBuffer`` calls it: ``reward="sparse"`` is
    0 where the env's own success holds and -1 elsewhere (the buffer's ``oracle`` reward), ``"dense"`` minus the env's
    distance over its ``distance_scale``, clipped to ``[-1, 0]`` (``oracle_dense``).

    :param env: A :class:`~sb3_pixgoal.envs.base.PixelGoalEnv` (e.g. ``gym.make("PixelGoalWalkerPose-v0")``).
    :param reward: One of :data:`STATE_REWARDS`.
    """

    def __init__(self, env: gym.Env, reward: str = "sparse") -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, PixelGoalEnv):
            raise TypeError(
                f"TrueStateGoalEnv wraps a PixelGoalEnv (a registered PixelGoal*-v0 env), not {type(base).__name__}."
            )
        if reward not in STATE_REWARDS:
            raise ValueError(f"reward={reward!r}: give one of {list(STATE_REWARDS)}.")
        if reward == "dense" and base.distance_scale is None:
            raise ValueError(
                f"reward='dense' needs the env's distance_scale, and {type(base).__name__} has none: use 'sparse'."
            )
        self.pixel_env: PixelGoalEnv = base
        self.reward = reward
        base.render_frames = False
        goal = spaces.Box(-np.inf, np.inf, (base.state_dim,), np.float32)
        n_obs = int(np.asarray(base.state_observation()).size)
        self.observation_space = spaces.Dict(
            {"observation": spaces.Box(-np.inf, np.inf, (n_obs,), np.float32), "achieved_goal": goal, "desired_goal": goal}
        )

    def _observe(self, info: dict[str, Any]) -> dict[str, np.ndarray]:
        return {
            "observation": np.asarray(self.pixel_env.state_observation(), np.float32),
            "achieved_goal": np.asarray(info["state"], np.float32),
            "desired_goal": np.asarray(info["goal_state"], np.float32),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """
        :param seed: Seed of the env, as the pixel env's (the same seed gives the same start and goal).
        :param options: The pixel env's ``start_state`` / ``goal_state``.
        :return: The first observation and the env's info.
        """
        _, info = self.env.reset(seed=seed, options=options)
        return self._observe(info), info

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """
        :param action: The pixel env's action.
        :return: observation, :meth:`compute_reward` of the new state, terminated, truncated, info.
        """
        _, _, terminated, truncated, info = self.env.step(action)
        obs = self._observe(info)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, info

    def compute_success(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """
        :param achieved_goal: States ``(N, state_dim)`` or one ``(state_dim,)``.
        :param desired_goal: Goal states of the same shape.
        :return: The env's success of each pair, ``(N,)`` bool (``()`` for one).
        """
        achieved, desired = np.atleast_2d(achieved_goal), np.atleast_2d(desired_goal)
        success = self.pixel_env.compute_success(achieved, desired)
        assert success is not None
        return success.reshape(np.shape(achieved_goal)[:-1])

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """
        :param achieved_goal: States ``(N, state_dim)`` or one ``(state_dim,)``.
        :param desired_goal: Goal states of the same shape.
        :param info: Unused (the reward reads the states only, so it holds under HER relabelling).
        :return: ``float32`` rewards in ``[-1, 0]``, ``(N,)`` (``()`` for one).
        """
        if self.reward == "sparse":
            return self.compute_success(achieved_goal, desired_goal).astype(np.float32) - 1.0
        achieved, desired = np.atleast_2d(achieved_goal), np.atleast_2d(desired_goal)
        assert self.pixel_env.distance_scale is not None
        distance = self.pixel_env.compute_distance(achieved, desired) / self.pixel_env.distance_scale
        return -np.clip(distance, 0.0, 1.0).astype(np.float32).reshape(np.shape(achieved_goal)[:-1])
