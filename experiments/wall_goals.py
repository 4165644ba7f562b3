"""
Extra training goals just off point_mass's walls (the ``wall_goals_0.5-point_mass`` row of docs/benchmarks.md), and
the distance to the walls that the probe scripts beside this one class states by.

HER's ``future`` goals are the agent's own achieved states, and a policy that saturates its actions spends 32-51% of
its near-wall states pressed against a wall (7% by area) and visits the band a few centimetres off it 2-3x less than
by area. :class:`WallBandGoalWrapper` draws a share of the env's training goals uniformly from that band, so that
resting just off a wall is rewarded more often. Wrap only the training env: the evaluation set comes from the env's
own samplers. At ``ratio=0.5`` it measured no gain (docs/ablations.md, "Changes without a measured gain").
"""

from typing import Any

import gymnasium as gym
import numpy as np

#: Candidates drawn per rejection-sampling round (the default band is 18% of the arena).
_CANDIDATES = 64


def stop_lines(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """
    :param env: A ``PixelGoalPointMass-v0`` env, wrapped or not.
    :return: The lower and upper stop lines (joint limits, m) of ``x`` and ``y``, where the walls stop the mass.
    """
    from sb3_pixgoal.envs.dmc import PixelGoalPointMassEnv

    if not isinstance(env.unwrapped, PixelGoalPointMassEnv):
        raise TypeError(
            f"Stop lines need PixelGoalPointMass-v0, whose state is the (x, y) joint position; got "
            f"{type(env.unwrapped).__name__}. Other envs' states are not bounded by joint limits."
        )
    low, high = env.unwrapped.model.jnt_range[:2].T.astype(np.float64)
    return low, high


def wall_distance(states: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """
    :param states: ``(..., 2)`` positions.
    :param low: Lower stop line of each coordinate, from :func:`stop_lines`.
    :param high: Upper stop line of each coordinate.
    :return: Each state's distance (m) to the nearest stop line, shape ``(...)``.
    """
    return np.minimum(states - low, high - states).min(axis=-1)


class WallBandGoalWrapper(gym.Wrapper):
    """
    Resets with a goal drawn uniformly from the states ``band[0]`` to ``band[1]`` metres inside the nearest stop line
    (joint limit) of a point_mass env, with probability ``ratio``; otherwise the env samples its own goal. Explicit
    ``goal_state`` options always win.

    :param env: A ``PixelGoalPointMass-v0`` env (its state is the joint position ``(x, y)``).
    :param ratio: Share of resets whose goal comes from the band.
    :param band: ``(inner, outer)`` distances (m) to the nearest stop line; the default ends at the success radius.
    """

    def __init__(self, env: gym.Env, ratio: float = 0.5, band: tuple[float, float] = (0.002, 0.03)) -> None:
        super().__init__(env)
        self.low, self.high = stop_lines(env)
        if not 0.0 <= ratio <= 1.0:
            raise ValueError(f"ratio must lie in [0, 1], got {ratio}.")
        inner, outer = band
        if not 0.0 <= inner < outer <= float(np.min(self.high - self.low)) / 2:
            raise ValueError(f"band must be (inner, outer) with 0 <= inner < outer <= half the arena, got {band}.")
        self.ratio = ratio
        self.band = (float(inner), float(outer))
        self.rng = np.random.default_rng()

    def sample_goal_state(self) -> np.ndarray:
        """
        :return: One ``(x, y)`` state, uniform over the band.
        """
        while True:
            states = self.rng.uniform(self.low, self.high, size=(_CANDIDATES, 2))
            to_wall = wall_distance(states, self.low, self.high)
            inside = np.flatnonzero((to_wall >= self.band[0]) & (to_wall < self.band[1]))
            if len(inside):
                return states[inside[0]]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        options = dict(options or {})
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if "goal_state" not in options and self.rng.random() < self.ratio:
            options["goal_state"] = self.sample_goal_state()
        return self.env.reset(seed=seed, options=options or None)
