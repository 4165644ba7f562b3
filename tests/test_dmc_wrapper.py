"""PixelGoalWrapper: any dm_control task as a pixel goal env, checked on suite tasks that no id registers."""

import gymnasium as gym
import numpy as np
import pytest
import shimmy  # noqa: F401  (registers gymnasium's dm_control/* ids)
import torch as th
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.envs import PixelGoalDMCEnv, PixelGoalWrapper

TASKS = [("cartpole", "swingup"), ("finger", "spin"), ("acrobot", "swingup")]


@pytest.mark.parametrize("task", TASKS, ids=["-".join(task) for task in TASKS])
def test_suite_tasks_follow_the_pixel_goal_contract(task: tuple[str, str]) -> None:
    env = PixelGoalWrapper(task, image_size=36, episode_length=5)
    assert isinstance(env, PixelGoalDMCEnv) and env.unwrapped is env
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)
    # reset(seed) is deterministic, and another seed draws another goal
    (obs_a, info_a), (obs_b, info_b) = env.reset(seed=3), env.reset(seed=3)
    assert all(np.array_equal(obs_a[key], obs_b[key]) for key in obs_a)
    assert np.array_equal(info_a["goal_state"], info_b["goal_state"]) and np.array_equal(info_a["state"], info_b["state"])
    assert not np.array_equal(env.reset(seed=4)[1]["goal_state"], info_a["goal_state"])
    # goals differ from starts, in state and (where the task's own sampler spreads them) in pixels
    assert not np.array_equal(info_a["state"], info_a["goal_state"])
    # success is the distance below the threshold; from the goal state itself it is reached
    _, info = env.reset(seed=5, options={"start_state": info_a["goal_state"], "goal_state": info_a["goal_state"]})
    assert info["distance"] == pytest.approx(0.0, abs=1e-9) and info["is_success"]
    for _ in range(5):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert info["is_success"] == (info["distance"] < env.distance_threshold) and not terminated
    assert truncated


def test_shimmy_envs_the_generic_id_and_the_default_state() -> None:
    env = PixelGoalWrapper(gym.make("dm_control/finger-spin-v0"), image_size=36)
    assert env.unwrapped is env and env.state_dim == 3 and env.act_dim == 2
    made = gym.make("PixelGoalDMC-v0", domain="acrobot", task="swingup", image_size=36)
    assert isinstance(made, PixelGoalDMCEnv) and made.observation_space["observation"].shape == (3, 36, 36)
    quadruped = PixelGoalWrapper(("quadruped", "walk"), image_size=36)  # a free joint: its x, y, z are left out
    assert quadruped.state_dim == quadruped.physics.model.nq - 3
    np.testing.assert_array_equal(quadruped.reset(seed=0)[1]["state"], quadruped.physics.data.qpos[3:])


def test_goal_list_state_fn_and_success_fn() -> None:
    goals = [np.array([0.5, -0.5]), np.array([-1.0, 1.0])]
    env = PixelGoalWrapper(("acrobot", "swingup"), image_size=36, goal_states=goals)
    drawn = {tuple(env.reset(seed=seed)[1]["goal_state"]) for seed in range(10)}
    assert drawn == {tuple(goal) for goal in goals}

    def tip(physics) -> np.ndarray:
        return physics.named.data.site_xpos["tip", ["x", "z"]].copy()

    def near(state: np.ndarray, goal: np.ndarray) -> bool:
        return bool(np.linalg.norm(state - goal) < 0.5)

    custom = PixelGoalWrapper(("acrobot", "swingup"), image_size=36, state_fn=tip, success_fn=near)
    _, info = custom.reset(seed=0)
    assert info["state"].shape == (2,) and info["is_success"] == near(info["state"], info["goal_state"])
    with pytest.raises(ValueError, match="need a set_state_fn"):
        custom.reset(options={"goal_state": info["goal_state"]})


def test_bad_input_names_the_fix() -> None:
    with pytest.raises(ValueError, match=r"no task .*dm_control\.suite\.ALL_TASKS"):
        PixelGoalWrapper(("walkerz", "walk"))
    with pytest.raises(TypeError, match=r"not CartPoleEnv: give gym.make\('dm_control/DOMAIN-TASK-v0'\)"):
        PixelGoalWrapper(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match=r"no camera 'top'.*\['fixed', 'lookatcart'\]"):
        PixelGoalWrapper(("cartpole", "swingup"), camera="top")
    with pytest.raises(ValueError, match="no camera 7"):
        PixelGoalWrapper(("cartpole", "swingup"), camera=7)
    with pytest.raises(ValueError, match="no geom 'flag'"):
        PixelGoalWrapper(("finger", "spin"), hide_geoms=["flag"])
    env = PixelGoalWrapper(("finger", "spin"), image_size=36)
    with pytest.raises(ValueError, match=r"goal_state' must be a finite array of shape \(3,\)"):
        env.reset(options={"goal_state": np.zeros(2)})


def test_contrastive_td3_trains_on_a_wrapped_task(tiny_policy_kwargs: dict) -> None:
    env = PixelGoalWrapper(gym.make("dm_control/finger-spin-v0"), image_size=36, episode_length=5)
    model = ContrastiveTD3("MultiInputPolicy", env, buffer_size=100, learning_starts=10, batch_size=8,
                           policy_kwargs=tiny_policy_kwargs, seed=0)  # fmt: skip
    before = [p.detach().clone() for p in model.policy.encoder.parameters()]
    model.learn(30)
    assert model._n_updates == 10 and model.env_id is None  # one update per 2 agent steps (the default), steps 12-30
    # the wrapped task's frames filled the buffer, and its labelled rewards trained the shared encoder
    assert model.replay_buffer.size() == 30 and model.replay_buffer.frames.shape[-3:] == (3, 36, 36)
    rewards = model.replay_buffer.sample(8).rewards
    assert rewards.shape == (8, 1) and bool(((rewards >= -1) & (rewards <= 0)).all())
    assert any(not th.equal(p, q) for p, q in zip(model.policy.encoder.parameters(), before, strict=True))
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])
