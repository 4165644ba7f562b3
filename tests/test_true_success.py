"""One distance per env: ``info["distance"]``, ``distance_threshold`` and ``is_success`` agree."""

import gymnasium as gym
import numpy as np
import pytest

from sb3_pixgoal.envs.pose import POSE_DISTANCE_SCALE, POSE_THRESHOLD
from sb3_pixgoal.envs.wrapper import PixelGoalWrapper

POSE_IDS = ["PixelGoalWalkerPose-v0", "PixelGoalQuadrupedPose-v0"]


def _rollout_infos(env: gym.Env, n_steps: int = 6) -> list[dict]:
    """Infos at a benchmark goal, next to it and along a random rollout from it."""
    infos = []
    for goal in env.unwrapped.benchmark_goals[:4]:
        infos.append(env.reset(seed=0, options={"goal_state": goal, "start_state": goal})[1])
        env.action_space.seed(0)
        infos += [env.step(env.action_space.sample())[-1] for _ in range(n_steps)]
    return infos


@pytest.mark.parametrize("env_id", POSE_IDS)
def test_pose_distance_decides_success(env_id: str) -> None:
    env = gym.make(env_id, image_size=36)
    assert env.unwrapped.distance_threshold == POSE_THRESHOLD and env.unwrapped.distance_scale == POSE_DISTANCE_SCALE
    infos = _rollout_infos(env)
    states, goals = np.array([i["state"] for i in infos]), np.array([i["goal_state"] for i in infos])
    success = np.array([i["is_success"] for i in infos])
    distance = np.array([i["distance"] for i in infos])
    assert success.any() and not success.all()
    np.testing.assert_array_equal(success, distance < env.unwrapped.distance_threshold)
    np.testing.assert_array_equal(env.unwrapped.compute_success(states, goals), success)
    np.testing.assert_allclose(env.unwrapped.compute_distance(states, goals), distance, rtol=0, atol=1e-12)
    # the distance is the benchmark's error, not the L2 norm of the states' difference
    assert not np.allclose(distance, np.linalg.norm(states - goals, axis=-1))


def test_custom_success_fn_decides_and_distance_fn_agrees() -> None:
    def near(state: np.ndarray, goal: np.ndarray) -> bool:
        return bool(np.abs(state - goal).max() < 0.5)

    env = PixelGoalWrapper(("acrobot", "swingup"), image_size=36, success_fn=near)
    for seed in range(4):
        info = env.reset(seed=seed)[1]
        assert info["is_success"] == near(info["state"], info["goal_state"])
        assert info["distance"] == pytest.approx(np.linalg.norm(info["state"] - info["goal_state"]))  # L2 without one
        states, goals = info["state"][None], info["goal_state"][None]
        assert env.compute_success(states, goals)[0] == info["is_success"]

    def largest(states: np.ndarray, goals: np.ndarray) -> np.ndarray:
        return np.abs(states - goals).max(axis=-1)

    env = PixelGoalWrapper(("acrobot", "swingup"), image_size=36, distance_fn=largest, distance_threshold=0.5)
    for seed in range(4):
        info = env.reset(seed=seed)[1]
        assert info["distance"] == largest(info["state"], info["goal_state"])
        assert info["is_success"] == (info["distance"] < 0.5)
    with pytest.raises(ValueError, match=r"distance_scale=-1\.0"):
        PixelGoalWrapper(("acrobot", "swingup"), image_size=36, distance_scale=-1.0)
