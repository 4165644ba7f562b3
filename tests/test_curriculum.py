"""Diverse-goal curriculum: goals selected from the agent's own buffer reach the env through reset options."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.training.curriculum import DiverseGoalCurriculumCallback, GoalPoolWrapper

ENV_KWARGS = dict(image_size=36, episode_length=5)


def test_goal_pool_wrapper_uses_the_pool():
    env = GoalPoolWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), pool_ratio=1.0)
    _, info = env.reset(seed=0)
    own_goal = info["goal_state"]
    pool = np.array([[0.1, -0.2], [-0.15, 0.05]])
    env.set_goal_pool(pool)
    for _ in range(6):
        _, info = env.reset()
        assert min(np.linalg.norm(info["goal_state"] - goal) for goal in pool) < 1e-6
    # An explicit goal still wins over the pool.
    _, info = env.reset(options={"goal_state": own_goal})
    assert np.allclose(info["goal_state"], own_goal)
    mixed = GoalPoolWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), pool_ratio=0.0)
    mixed.set_goal_pool(pool)
    _, info = mixed.reset(seed=1)
    assert min(np.linalg.norm(info["goal_state"] - goal) for goal in pool) > 1e-6
    with pytest.raises(ValueError, match="pool_ratio"):
        GoalPoolWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), pool_ratio=1.5)


def test_curriculum_selects_buffer_goals_and_hands_them_to_the_envs(tiny_policy_kwargs):
    env = make_vec_env(
        "PixelGoalPointMass-v0",
        n_envs=2,
        env_kwargs=ENV_KWARGS,
        wrapper_class=GoalPoolWrapper,
        wrapper_kwargs=dict(pool_ratio=1.0),
    )
    model = ContrastiveTD3(
        "MultiInputPolicy",
        env,
        buffer_size=400,
        learning_starts=20,
        batch_size=8,
        policy_kwargs=tiny_policy_kwargs,
        seed=0,
        device="cpu",
    )
    callback = DiverseGoalCurriculumCallback(n_goals=4, n_candidates=16, refresh_freq=15)
    model.learn(60, callback=callback)
    assert callback.goal_states is not None and callback.goal_states.shape == (4, 2)
    # The goals are states the agent reached (stored next states of its buffer) ...
    buffer = model.replay_buffer
    stored = buffer.next_states[: buffer.size()].reshape(-1, 2)  # size() counts steps per env
    for goal in callback.goal_states:
        assert np.min(np.linalg.norm(stored - goal, axis=1)) < 1e-6
    # ... and every training env now draws its goals from them.
    for pool in env.get_attr("goal_pool"):
        assert np.allclose(pool, callback.goal_states)
    for _, info in env.env_method("reset"):
        # The env clips goal positions to its +-0.29 m arena, so a reached state may move by up to 1 cm.
        assert min(np.linalg.norm(info["goal_state"] - goal) for goal in callback.goal_states) < 0.011


def test_curriculum_needs_the_wrapper(tiny_policy_kwargs):
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    model = ContrastiveTD3(
        "MultiInputPolicy",
        env,
        buffer_size=100,
        learning_starts=10,
        batch_size=8,
        policy_kwargs=tiny_policy_kwargs,
        device="cpu",
    )
    with pytest.raises(TypeError, match="GoalPoolWrapper"):
        model.learn(5, callback=DiverseGoalCurriculumCallback(n_goals=2, n_candidates=4))
    with pytest.raises(ValueError, match="n_goals"):
        DiverseGoalCurriculumCallback(n_goals=8, n_candidates=4)
