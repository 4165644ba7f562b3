"""Extra training goals just off point_mass's walls, through the env's own goal_state reset option."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal.envs.wall_goals import WallBandGoalWrapper, stop_lines, wall_distance

ENV_KWARGS = dict(image_size=36, episode_length=5)


def distance_to_wall(env: WallBandGoalWrapper, state: np.ndarray) -> float:
    return float(np.minimum(state - env.low, env.high - state).min())


def test_every_goal_lies_in_the_band_and_its_frame_shows_it():
    env = WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), ratio=1.0, band=(0.002, 0.03))
    obs, info = env.reset(seed=0)
    goals = [info["goal_state"]]
    for _ in range(30):
        obs, info = env.reset()
        goals.append(info["goal_state"])
    distances = [distance_to_wall(env, goal) for goal in goals]
    assert min(distances) >= 0.002 and max(distances) < 0.03
    # All four walls get goals (30 draws, each side a quarter of the band).
    sides = {int(np.argmin(np.concatenate([goal - env.low, env.high - goal]))) for goal in goals}
    assert sides == {0, 1, 2, 3}
    # The goal frame is a rendering of the goal state: starting there, the current frame equals it.
    obs, _ = env.reset(options={"goal_state": info["goal_state"], "start_state": info["goal_state"]})
    assert np.array_equal(obs["achieved_goal"], obs["desired_goal"])


def test_seeded_and_mixed_with_the_envs_own_goals():
    def goals(ratio: float, seed: int) -> np.ndarray:
        env = WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), ratio=ratio)
        first = env.reset(seed=seed)[1]["goal_state"]
        return np.array([first] + [env.reset()[1]["goal_state"] for _ in range(39)])

    assert np.array_equal(goals(0.5, 3), goals(0.5, 3))
    # ratio 0 leaves the env's own goals untouched.
    unwrapped = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    own = [unwrapped.reset(seed=3)[1]["goal_state"]] + [unwrapped.reset()[1]["goal_state"] for _ in range(39)]
    assert np.array_equal(goals(0.0, 3), np.array(own))
    # Half of 40 resets from the band, plus the env's own goals that land there (18% by area).
    env = WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS))
    in_band = np.mean([distance_to_wall(env, goal) < 0.03 for goal in goals(0.5, 3)])
    assert 0.35 < in_band < 0.85


def test_explicit_goal_wins_and_bad_arguments_are_refused():
    env = WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), ratio=1.0)
    _, info = env.reset(seed=0, options={"goal_state": np.array([0.05, -0.1])})
    assert np.allclose(info["goal_state"], [0.05, -0.1])
    with pytest.raises(ValueError, match="ratio"):
        WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), ratio=1.5)
    with pytest.raises(ValueError, match="band"):
        WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), band=(0.03, 0.01))
    with pytest.raises(TypeError, match="PixelGoalPointMass-v0"):
        WallBandGoalWrapper(gym.make("PixelGoalReacher-v0", **ENV_KWARGS))


def test_stop_lines_and_wall_distance():
    low, high = stop_lines(WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)))
    assert np.allclose(low, [-0.29, -0.29]) and np.allclose(high, [0.29, 0.29])  # point_mass.xml's joint ranges
    states = np.array([[0.0, 0.0], [0.28, 0.1], [-0.1, -0.285], [0.29, 0.29]])
    assert np.allclose(wall_distance(states, low, high), [0.29, 0.01, 0.005, 0.0])
    assert np.isclose(wall_distance(states[1], low, high), 0.01)  # one state, no batch
    with pytest.raises(TypeError, match="PixelGoalPointMass-v0"):
        stop_lines(gym.make("PixelGoalReacher-v0", **ENV_KWARGS))
