"""experiments/previous_frame.py: the env's previous frame, rebuilt by the buffer, encoded beside the current frame."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

import sb3_pixgoal  # noqa: F401
from experiments.previous_frame import (  # experiments/ is not installed: pytest's pythonpath adds the root
    PREVIOUS_FRAME_KEY,
    PreviousFrameEncoder,
    PreviousFrameHerReplayBuffer,
    PreviousFrameTD3,
    PreviousFrameWrapper,
    takes_previous_frame,
)
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.training.callbacks import GoalSuccessEvalCallback

SHAPE = (3, 36, 36)
KEYS = ("observation", "achieved_goal", "desired_goal", PREVIOUS_FRAME_KEY)


def _env(**kwargs: int) -> gym.Env:
    return PreviousFrameWrapper(gym.make("PixelGoalPointMass-v0", image_size=36, **kwargs))


def test_env_previous_frame():
    assert PREVIOUS_FRAME_KEY not in gym.make("PixelGoalPointMass-v0", image_size=36).observation_space.spaces
    env = _env(episode_length=4)
    assert set(env.observation_space.spaces) == set(KEYS)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.ones(2, dtype=np.float32))
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[PREVIOUS_FRAME_KEY], obs["observation"])
    for _ in range(3):
        next_obs, *_ = env.step(np.ones(2, dtype=np.float32))
        np.testing.assert_array_equal(next_obs[PREVIOUS_FRAME_KEY], obs["observation"])
        assert not np.array_equal(next_obs["observation"], obs["observation"])  # the mass moved
        obs = next_obs


def _frame(value: int) -> np.ndarray:
    frame = np.zeros(SHAPE, np.uint8)
    frame[0, 0, 0], frame[0, 0, 1] = value % 256, value // 256
    return frame


def _value(frames: th.Tensor) -> np.ndarray:
    return frames[:, 0, 0, 0].numpy().astype(int) + 256 * frames[:, 0, 0, 1].numpy().astype(int)


def _obs(value: int, previous: int, goal: int) -> dict[str, np.ndarray]:
    frame = _frame(value)[None]
    return {
        "observation": frame,
        "achieved_goal": frame,
        "desired_goal": _frame(goal)[None],
        PREVIOUS_FRAME_KEY: _frame(previous)[None],
    }


def _space(keys: tuple[str, ...] = KEYS) -> spaces.Dict:
    return spaces.Dict({key: spaces.Box(0, 255, SHAPE, np.uint8) for key in keys})


def _buffer() -> PreviousFrameHerReplayBuffer:
    buffer = PreviousFrameHerReplayBuffer(64, _space(), spaces.Box(-1, 1, (2,)), None, device="cpu", reward_fn="cosine_dense")
    buffer.set_reward_latents(lambda frames: frames.flatten(1)[:, :2].float() + 1.0)
    return buffer


def test_buffer_rebuilds_previous_frames():
    buffer = _buffer()
    value = 1
    for episode in range(6):  # episodes of 5 steps; frame values are unique, previous = value - 1 within an episode
        goal = 10_000 + episode
        for t in range(5):
            previous = value if t == 0 else value - 1
            buffer.add(
                _obs(value, previous, goal),
                _obs(value + 1, value, goal),
                np.zeros((1, 2)),
                np.zeros(1),
                np.array([t == 4]),
                [{}],
            )
            value += 1
        value += 1  # the next episode starts from a new frame
    assert buffer.frames.nbytes == 64 * np.prod(SHAPE)  # no extra storage
    first_frames = {1 + 6 * episode for episode in range(6)}
    for _ in range(5):
        batch = buffer.sample(32)
        obs, previous = _value(batch.observations["observation"]), _value(batch.observations[PREVIOUS_FRAME_KEY])
        expected = np.where(np.isin(obs, list(first_frames)), obs, obs - 1)
        np.testing.assert_array_equal(previous, expected)
        np.testing.assert_array_equal(_value(batch.next_observations[PREVIOUS_FRAME_KEY]), obs)


def test_buffer_checks_previous_frames():
    buffer = _buffer()
    with pytest.raises(ValueError, match="must be the first frame itself"):
        buffer.add(_obs(1, 0, 99), _obs(2, 1, 99), np.zeros((1, 2)), np.zeros(1), np.array([False]), [{}])
    with pytest.raises(ValueError, match="one step before the next observation"):
        buffer.add(_obs(1, 1, 99), _obs(2, 2, 99), np.zeros((1, 2)), np.zeros(1), np.array([False]), [{}])
    with pytest.raises(ValueError, match="'previous_observation'\\)"):
        PreviousFrameHerReplayBuffer(64, _space((*KEYS, "depth")), spaces.Box(-1, 1, (2,)), None, device="cpu")
    with pytest.raises(ValueError, match="wrap the env in PreviousFrameWrapper"):
        PreviousFrameHerReplayBuffer(64, _space(KEYS[:3]), spaces.Box(-1, 1, (2,)), None, device="cpu")


def test_encoder_features_and_shared_translation():
    encoder = PreviousFrameEncoder(_space(), features_dim=8, n_filters=(4,), strides=(2,))
    assert encoder.features_dim == 24 and encoder.image_keys == ("observation", PREVIOUS_FRAME_KEY, "desired_goal")
    frames = th.randint(0, 256, (64, *SHAPE), dtype=th.uint8)
    images = encoder.stack_images({"observation": frames, PREVIOUS_FRAME_KEY: frames.clone(), "desired_goal": frames.clone()})
    current, previous, goal = encoder.translate(images, 2).chunk(3)
    assert th.equal(current, previous)  # one offset per (t, t-1) pair
    assert not th.equal(current, goal)  # the goal has its own offsets
    with pytest.raises(ValueError, match="wrap the env in PreviousFrameWrapper"):
        PreviousFrameEncoder(_space(KEYS[:3]), features_dim=8, n_filters=(4,), strides=(2,))


def test_contrastive_td3_refuses_the_previous_frame():
    with pytest.raises(ValueError, match="the policy would not use"):
        ContrastiveTD3("MultiInputPolicy", _env(), device="cpu")


def test_previous_frame_td3(tiny_policy_kwargs, tmp_path):
    env = _env(episode_length=5)
    model = PreviousFrameTD3(
        "MultiInputPolicy", env, policy_kwargs=tiny_policy_kwargs, buffer_size=200, learning_starts=10, batch_size=8,
        seed=0, device="cpu", replay_buffer_kwargs=dict(reward_fn="cosine_sqrt_dense"),
    )  # fmt: skip
    assert isinstance(model.replay_buffer, PreviousFrameHerReplayBuffer) and takes_previous_frame(model)
    assert isinstance(model.policy.encoder, PreviousFrameEncoder)
    assert model.critic.q_networks[0][0].in_features == 3 * 16 + 2
    model.learn(20)
    assert model._n_updates > 0 and np.isfinite(model.logger.name_to_value["train/critic_loss"])
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    from sb3_pixgoal.cli.heatmap import policy_actions  # the action field of `heatmap --actions`, mass at rest

    frames = np.stack([env.reset(seed=k)[0]["observation"] for k in range(3)])
    assert policy_actions(model, frames, obs["desired_goal"]).shape == (3, 2)
    model.save(tmp_path / "model")
    loaded = PreviousFrameTD3.load(tmp_path / "model", device="cpu")
    assert isinstance(loaded.policy.encoder, PreviousFrameEncoder)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)
    evaluation = GoalSuccessEvalCallback(
        "PixelGoalPointMass-v0", n_pairs=2, n_parallel=2, env_kwargs=dict(image_size=36, episode_length=5),
        env_wrapper=PreviousFrameWrapper, verbose=0,
    )  # fmt: skip
    evaluation.init_callback(model)
    assert 0.0 <= evaluation.evaluate()["success_rate"] <= 1.0


def test_previous_frame_td3_without_the_frame_is_contrastive_td3(tiny_policy_kwargs):
    kwargs = dict(policy_kwargs=tiny_policy_kwargs, buffer_size=200, learning_starts=10, batch_size=8, seed=0, device="cpu")
    env_kwargs = dict(image_size=36, episode_length=5)
    ours, reference = (
        algo("MultiInputPolicy", gym.make("PixelGoalPointMass-v0", **env_kwargs), **kwargs).learn(20)  # seeded in turn
        for algo in (PreviousFrameTD3, ContrastiveTD3)
    )
    for ours_param, reference_param in zip(ours.policy.parameters(), reference.policy.parameters(), strict=True):
        assert th.equal(ours_param, reference_param)
