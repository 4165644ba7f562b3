"""Tests of the PixelGoal* environments: API contracts, goal rendering, hidden markers, rewards, bad input."""

import os
import subprocess
import sys

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3 import TD3, HerReplayBuffer
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.monitor import Monitor

import sb3_pixgoal  # registers the ids
from sb3_pixgoal.envs.render import FastRenderer

ENV_IDS = ["PixelGoalReacher-v0", "PixelGoalPointMass-v0", "PixelGoalFetchReach-v0"]
DMC_IDS = ENV_IDS[:2]
STATE_DIMS = {"PixelGoalReacher-v0": 4, "PixelGoalPointMass-v0": 2, "PixelGoalFetchReach-v0": 3}
EPS = {"PixelGoalReacher-v0": 0.03, "PixelGoalPointMass-v0": 0.03, "PixelGoalFetchReach-v0": 0.05}


def make(env_id: str, **kwargs) -> gym.Env:
    return gym.make(env_id, image_size=kwargs.pop("image_size", 36), **kwargs)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_spaces_info_and_checkers(env_id: str) -> None:
    env = make(env_id, image_size=40)
    space = env.observation_space
    assert set(space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    for key in space.spaces:
        assert space[key].shape == (3, 40, 40) and space[key].dtype == np.uint8
        assert np.all(space[key].low == 0) and np.all(space[key].high == 255)
    assert env.action_space.dtype == np.float32 and np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert env.unwrapped.distance_threshold == EPS[env_id]

    obs, info = env.reset(seed=0)
    assert np.array_equal(obs["observation"], obs["achieved_goal"])
    assert info["state"].shape == info["goal_state"].shape == (STATE_DIMS[env_id],)
    assert info["distance"] == pytest.approx(np.linalg.norm(info["state"] - info["goal_state"]))
    assert info["is_success"] == (info["distance"] < EPS[env_id])
    goal = obs["desired_goal"]
    obs, _, terminated, _, info = env.step(env.action_space.sample())
    assert np.array_equal(obs["desired_goal"], goal) and not terminated
    assert set(info) >= {"state", "goal_state", "distance", "is_success"}

    assert env.unwrapped is env  # gym.make adds no wrapper, so compute_reward is on the env itself
    gym_check_env(env, skip_render_check=False)
    sb3_check_env(env, warn=True)  # as users call it: on what gym.make returns
    sb3_check_env(gym.make(env_id, image_size=36), warn=True)
    with pytest.raises(gym.error.ResetNeeded):  # gymnasium's OrderEnforcing check, kept by the env itself
        gym.make(env_id, image_size=36).step(env.action_space.sample())
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seeding_and_reset_options(env_id: str) -> None:
    env = make(env_id)
    obs_a, info_a = env.reset(seed=123)
    obs_b, info_b = env.reset(seed=123)
    for key in obs_a:
        assert np.array_equal(obs_a[key], obs_b[key])
    assert np.array_equal(info_a["goal_state"], info_b["goal_state"])
    obs_c, _ = env.reset(seed=124)
    assert not np.array_equal(obs_a["desired_goal"], obs_c["desired_goal"])
    assert not np.array_equal(obs_a["desired_goal"], obs_a["observation"])

    # Reset to the goal state: success, and the frame is the goal image.
    goal_state = info_a["goal_state"]
    obs, info = env.reset(seed=5, options={"goal_state": goal_state, "start_state": goal_state})
    assert info["is_success"] and info["distance"] < 1e-6
    assert np.allclose(info["goal_state"], goal_state, atol=1e-3)
    assert np.array_equal(obs["observation"], obs["desired_goal"])
    assert env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info) == 0.0
    # A fixed goal with a random start reproduces the goal image of the first reset (Fetch: up to the mocap's
    # settling error, well under a pixel).
    obs, info = env.reset(options={"goal_state": goal_state})
    assert env.unwrapped.changed_pixel_fraction(obs["desired_goal"], obs_a["desired_goal"]) < 0.01
    assert env.unwrapped.compute_reward(obs["desired_goal"], obs_a["desired_goal"], info) == 0.0
    env.close()


#: (goal_state, start state) after reset(seed) of the hand-written reacher and point_mass classes these envs replace.
REFERENCE_STATES = {
    ("PixelGoalReacher-v0", 0): (
        [0.187556806486, 0.041484471285, 0.07824195163, 0.090984597626],
        [-0.02417287505, 0.046644384232, -0.116045262782, -0.030553182909],
    ),
    ("PixelGoalReacher-v0", 7): (
        [-0.034071517624, 0.10130828026, 0.084801900846, 0.084903696108],
        [0.098385766446, 0.141981167411, -0.019282593163, 0.118440624791],
    ),
    ("PixelGoalPointMass-v0", 0): ([0.079437778646, -0.133523706017], [-0.266235356117, -0.280413971393]),
    ("PixelGoalPointMass-v0", 7): ([0.072555370631, 0.230384004562], [0.159897700342, -0.159379829805]),
}


@pytest.mark.parametrize(("env_id", "seed"), REFERENCE_STATES)
def test_dmc_envs_keep_their_goals_and_starts(env_id: str, seed: int) -> None:
    # Both envs are PixelGoalDMCEnv configurations; a seed's goal and start must stay what it was.
    env = make(env_id)
    _, info = env.reset(seed=seed)
    goal_state, start_state = REFERENCE_STATES[env_id, seed]
    assert isinstance(env.unwrapped, sb3_pixgoal.envs.PixelGoalDMCEnv)
    assert np.allclose(info["goal_state"], goal_state, rtol=0, atol=1e-11)
    assert np.allclose(info["state"], start_state, rtol=0, atol=1e-11)
    # PixelGoalDMCEnv's own options pass through.
    _, info = make(env_id, goal_states=[start_state]).reset(seed=seed)
    assert np.allclose(info["goal_state"], start_state, rtol=0, atol=1e-11)
    env.close()


def test_randomize_joints_refuses_ball_and_free_joints() -> None:
    from dm_control import suite

    from sb3_pixgoal.envs.dmc import randomize_joints

    with pytest.raises(ValueError, match="leave sample_state_fn unset"):
        randomize_joints(suite.load("quadruped", "walk").physics, np.random.default_rng(0))


@pytest.mark.parametrize("env_id", DMC_IDS)
def test_dmc_target_is_hidden(env_id: str) -> None:
    env = make(env_id, image_size=64)
    env.reset(seed=0)
    base = env.unwrapped
    target = mujoco.mj_name2id(base.model, mujoco.mjtObj.mjOBJ_GEOM, "target")
    before = base._render_frame()
    for position in ([0.0, 0.0, 0.01], [0.1, -0.1, 0.01], [-0.15, 0.12, 0.05]):
        base.model.geom_pos[target] = position
        base.model.geom_size[target, 0] = 0.05
        mujoco.mj_forward(base.model, base.data)
        assert np.array_equal(base._render_frame(), before)
    # Sanity: the same target, made visible again, does change the frame.
    base.model.geom_group[target] = 0
    base.model.geom_rgba[target] = (1.0, 0.0, 1.0, 1.0)
    assert not np.array_equal(base._render_frame(), before)
    env.close()


def test_fetch_target_is_hidden() -> None:
    env = make("PixelGoalFetchReach-v0", image_size=64)
    env.reset(seed=0)
    base = env.unwrapped
    site = mujoco.mj_name2id(base.model, mujoco.mjtObj.mjOBJ_SITE, "target0")
    before = base._render_frame()
    for offset in ([0.0, 0.0, 0.0], [0.1, 0.1, 0.1], [-0.1, 0.05, 0.02]):
        base.model.site_pos[site] = base.unwrapped._center - base.data.site_xpos[site] + base.model.site_pos[site] + offset
        mujoco.mj_forward(base.model, base.data)
        assert np.array_equal(base._render_frame(), before)
    env.close()


def test_fetch_joint_helpers_match_gymnasium_robotics() -> None:
    # fetch.py replaces two gymnasium-robotics joint helpers that fail on mujoco >= 3.12; where the originals still
    # work, the replacements read and write exactly what they do.
    from gymnasium_robotics.utils import mujoco_utils

    from sb3_pixgoal.envs import fetch

    env = make("PixelGoalFetchReach-v0")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    model, data = env.unwrapped.model, env.unwrapped.data
    with pytest.raises(ValueError, match="not a hinge or slide joint"):
        fetch._set_joint_qpos(model, data, "no_such_joint", 0.0)
    if tuple(int(part) for part in mujoco.__version__.split(".")[:2]) >= (3, 12):
        pytest.skip("gymnasium-robotics' own joint helpers fail on this mujoco")
    names = env.unwrapped._fetch._model_names.joint_names
    ours, theirs = fetch._robot_get_obs(model, data, names), mujoco_utils.robot_get_obs(model, data, names)
    for a, b in zip(ours, theirs, strict=True):  # qpos, qvel
        assert a.dtype == b.dtype and np.array_equal(a, b)
    qpos = data.qpos.copy()
    fetch._set_joint_qpos(model, data, "robot0:slide0", 0.3)
    ours = data.qpos.copy()
    data.qpos[:] = qpos
    mujoco_utils.set_joint_qpos(model, data, "robot0:slide0", 0.3)
    assert np.array_equal(ours, data.qpos) and not np.array_equal(ours, qpos)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_compute_reward_vectorized_and_matches_step(env_id: str) -> None:
    env = make(env_id)
    obs, info = env.reset(seed=1)
    base = env.unwrapped
    achieved, desired = [], []
    for _ in range(6):
        obs, reward, terminated, _, info = env.step(env.action_space.sample())
        assert isinstance(reward, float) and -1.0 <= reward <= 0.0 and not terminated
        assert reward == base.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
    achieved_batch, desired_batch = np.stack(achieved), np.stack(desired)
    rewards = base.compute_reward(achieved_batch, desired_batch, [info] * 6)
    assert rewards.shape == (6,) and rewards.dtype == np.float32
    assert set(np.unique(rewards)) <= {-1.0, 0.0}
    # Relabelling with the achieved frames themselves is always a success; a far goal is not.
    assert np.all(base.compute_reward(achieved_batch, achieved_batch, None) == 0.0)
    far = np.where(achieved_batch > 127, 0, 255).astype(np.uint8)
    assert np.all(base.compute_reward(achieved_batch, far, None) == -1.0)
    env.close()


def test_truncation_and_monitor() -> None:
    env = Monitor(make("PixelGoalPointMass-v0", episode_length=5))
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[2:4] for _ in range(5)]
    assert [truncated for _, truncated in flags] == [False] * 4 + [True]
    assert not any(terminated for terminated, _ in flags)
    assert env.get_episode_lengths() == [5]
    assert env.unwrapped.spec.max_episode_steps is None  # no TimeLimit wrapper: the env truncates itself
    env.close()


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="image_size must be an integer >= 36"):
        gym.make("PixelGoalPointMass-v0", image_size=32)
    env = make("PixelGoalReacher-v0")
    with pytest.raises(ValueError, match=r"accepted keys are \['goal_state', 'start_state'\]"):
        env.reset(options={"goal": np.zeros(4)})
    with pytest.raises(ValueError, match="must be a finite array of shape"):
        env.reset(options={"goal_state": np.zeros(2)})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match=r"must have shape \(2,\)"):
        env.step(np.zeros(3, dtype=np.float32))
    env.close()


def test_gl_failure_is_explained(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args, **kwargs):
        raise mujoco.FatalError("gladLoadGL error")

    monkeypatch.setattr(mujoco, "Renderer", broken)
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
    with pytest.raises(RuntimeError, match="set MUJOCO_GL=egl"):
        FastRenderer(model, 64)


def test_bad_gl_backend_in_subprocess() -> None:
    # mujoco picks its backend at import; osmesa is not installed here, so making an env must explain the fix.
    child_env = {key: value for key, value in os.environ.items() if key != "PYOPENGL_PLATFORM"}  # mujoco.egl sets it
    code = "import gymnasium as gym, sb3_pixgoal; gym.make('PixelGoalPointMass-v0')"
    result = subprocess.run(
        [sys.executable, "-c", code], env={**child_env, "MUJOCO_GL": "osmesa"}, capture_output=True, text=True, timeout=600
    )
    assert result.returncode != 0
    assert "RuntimeError" in result.stderr and "set MUJOCO_GL=egl" in result.stderr


def test_td3_her_baseline_runs() -> None:
    env = make("PixelGoalPointMass-v0", episode_length=10)
    model = TD3(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 2, "goal_selection_strategy": "future"},
        buffer_size=500,
        learning_starts=15,
        batch_size=8,
        policy_kwargs={"net_arch": [16], "features_extractor_kwargs": {"cnn_output_dim": 8}},
        seed=0,
    )
    model.learn(30)
    assert model.num_timesteps == 30 and model._n_updates == 15  # one update per step after learning_starts
    assert model.replay_buffer.size() == 30
    # HER relabels with the env's own compute_reward: -1 off the goal frame, 0 on it
    samples = model.replay_buffer.sample(16, env=model.get_vec_normalize_env())
    expected = env.compute_reward(
        samples.next_observations["achieved_goal"].numpy(), samples.observations["desired_goal"].numpy(), {}
    )
    assert np.array_equal(samples.rewards.numpy().ravel(), expected) and set(np.unique(expected)) <= {-1.0, 0.0}
    env.close()
