"""One distance per env: ``info["distance"]``, ``distance_threshold`` and ``is_success`` agree, and the oracle
rewards of the HER buffer are the env's own success and distance."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_pixgoal.envs.pose import (
    POSE_DISTANCE_SCALE,
    POSE_THRESHOLD,
    WALKER_GOALS,
    WALKER_LEGS_SWAPPED,
    walker_pose_error,
)
from sb3_pixgoal.envs.wrapper import PixelGoalWrapper
from sb3_pixgoal.her.buffers import IMAGE_KEYS, EncoderHerReplayBuffer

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


SHAPE = (1, 4, 4)


def _frame(ep: int, t: int, kind: int = 0) -> np.ndarray:
    frame = np.zeros(SHAPE, np.uint8)
    frame[0, 0, :3] = [ep, t, kind]
    return frame


def _walker_states(rng: np.random.Generator, goal: np.ndarray, n: int) -> list[np.ndarray]:
    """States near ``goal``: the pose with its legs swapped (a success far in L2), small and large joint errors."""
    states = [goal[WALKER_LEGS_SWAPPED], goal + 0.3, goal + np.eye(9)[3] * 0.65]
    states += [goal + rng.normal(0, 0.4, 9) for _ in range(n - len(states))]
    return states


def _filled_walker_buffer(reward_fn: str, **kwargs) -> tuple[EncoderHerReplayBuffer, dict]:
    """A buffer read from a walker pose VecEnv, filled with crafted states: ``(ep, t) -> state after step t``."""
    venv = DummyVecEnv([lambda: gym.make("PixelGoalWalkerPose-v0", image_size=36)])
    obs_space = spaces.Dict({key: spaces.Box(0, 255, SHAPE, np.uint8) for key in IMAGE_KEYS})
    action_space = spaces.Box(-1, 1, (2,), np.float32)
    buffer = EncoderHerReplayBuffer(200, obs_space, action_space, env=venv, n_envs=1, reward_fn=reward_fn, **kwargs)
    rng, states, length = np.random.default_rng(0), {}, 6
    for ep, goal in enumerate(WALKER_GOALS):
        states[ep, "goal"] = goal
        for t, state in enumerate(_walker_states(rng, goal, length)):
            states[ep, t] = state
            obs = {"observation": _frame(ep, t)[None], "achieved_goal": _frame(ep, t)[None]}
            next_obs = {"observation": _frame(ep, t + 1)[None], "achieved_goal": _frame(ep, t + 1)[None]}
            obs["desired_goal"] = next_obs["desired_goal"] = _frame(ep, 0, kind=1)[None]
            info = {"state": state, "goal_state": goal}
            buffer.add(obs, next_obs, np.zeros((1, 2)), np.zeros(1), np.array([t == length - 1]), [info])
    return buffer, states


def _batch_states(samples, states: dict) -> tuple[np.ndarray, np.ndarray]:
    """The true next state and goal state of each sampled transition, decoded from its frames."""
    next_px = samples.next_observations["observation"][:, 0, 0, :3].numpy().astype(int)
    goal_px = samples.observations["desired_goal"][:, 0, 0, :3].numpy().astype(int)
    next_states = np.array([states[ep, t - 1] for ep, t, _ in next_px])
    goals = np.array([states[ep, "goal"] if kind else states[ep, t - 1] for ep, t, kind in goal_px])
    return next_states.astype(np.float32), goals.astype(np.float32)


def test_oracle_reward_is_the_pose_success() -> None:
    buffer, states = _filled_walker_buffer("oracle")
    assert buffer.distance_threshold == POSE_THRESHOLD and buffer.distance_fn is walker_pose_error
    samples = buffer.sample(512)
    next_states, goals = _batch_states(samples, states)
    env = gym.make("PixelGoalWalkerPose-v0", image_size=36)
    success = env.unwrapped.compute_success(next_states, goals)
    np.testing.assert_array_equal(samples.rewards.numpy().ravel(), success.astype(np.float32) - 1.0)
    l2_success = np.linalg.norm(next_states - goals, axis=-1) < POSE_THRESHOLD
    assert (success != l2_success).any()  # the L2 radius would label some of these otherwise
    assert samples.reward_stats.as_dict()["reward_correlation"] == pytest.approx(1.0)
    # pickled without its env, the buffer keeps the env's success
    path = "/tmp/sb3_pixgoal_test_oracle_buffer.pkl"
    save_to_pkl(path, buffer)
    loaded = load_from_pkl(path)
    assert loaded.env is None and loaded.distance_fn is walker_pose_error
    loaded_samples = loaded.sample(64)
    next_states, goals = _batch_states(loaded_samples, states)
    expected = env.unwrapped.compute_success(next_states, goals).astype(np.float32) - 1.0
    np.testing.assert_array_equal(loaded_samples.rewards.numpy().ravel(), expected)


def test_dense_oracle_reward_is_the_scaled_pose_error() -> None:
    buffer, states = _filled_walker_buffer("oracle_dense")
    assert buffer.distance_scale == POSE_DISTANCE_SCALE
    samples = buffer.sample(512)
    next_states, goals = _batch_states(samples, states)
    rewards = samples.rewards.numpy().ravel()
    expected = -np.clip(walker_pose_error(next_states, goals) / np.pi, 0.0, 1.0)
    np.testing.assert_allclose(rewards, expected, rtol=1e-6)
    assert rewards.max() == 0.0 and rewards.min() < -0.3 and (rewards >= -1).all()
    # its agreement statistics count distance < distance_threshold as a predicted success: they agree exactly
    stats = samples.reward_stats.as_dict()
    assert stats["reward_precision"] == pytest.approx(1.0) and stats["reward_recall"] == pytest.approx(1.0)
    scaled, _ = _filled_walker_buffer("oracle_dense", distance_scale=2 * np.pi)
    assert scaled.distance_scale == 2 * np.pi


def test_oracle_dense_needs_a_scale() -> None:
    space = spaces.Dict({key: spaces.Box(0, 255, SHAPE, np.uint8) for key in IMAGE_KEYS})
    action_space = spaces.Box(-1, 1, (2,), np.float32)
    with pytest.raises(ValueError, match=r"oracle_dense' needs distance_scale: pass replay_buffer_kwargs"):
        EncoderHerReplayBuffer(10, space, action_space, env=None, reward_fn="oracle_dense", distance_threshold=0.1)
    with pytest.raises(ValueError, match="distance_scale=0"):
        EncoderHerReplayBuffer(10, space, action_space, env=None, distance_scale=0)
