"""Bad arguments fail where they are given, with a message that names the fix, not deep in torch or at the next add()."""

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.envs import BitFlippingEnv

from sb3_pixgoal import ContrastiveTD3, EncoderHerReplayBuffer, PixelEncoder
from sb3_pixgoal.her.rewards import get_reward_fn
from sb3_pixgoal.zoo.config import merge_kwargs


@pytest.mark.parametrize("pad", [-1, 1.5])
def test_augmentation_pad(pad: float, tiny_policy_kwargs: dict) -> None:
    with pytest.raises(ValueError, match=r"augmentation_pad=.*whole number of pixels >= 0"):
        PixelEncoder((3, 36, 36), augmentation_pad=pad)
    env = gym.make("PixelGoalPointMass-v0", image_size=36)
    with pytest.raises(ValueError, match="augmentation_pad"):
        policy_kwargs = merge_kwargs(tiny_policy_kwargs, dict(features_extractor_kwargs=dict(augmentation_pad=pad)))
        ContrastiveTD3("MultiInputPolicy", env, policy_kwargs=policy_kwargs, buffer_size=10)


def test_frames_too_small_for_the_encoder() -> None:
    # Three stride-2 3x3 convolutions need a 15 px canvas: 11 px frames with the 2 px margin.
    PixelEncoder((3, 11, 11), strides=(2, 2, 2), n_filters=(4, 4, 4))
    with pytest.raises(ValueError, match=r"10x10 frames are too small .* need at least 11x11; render larger frames"):
        PixelEncoder((3, 10, 10), strides=(2, 2, 2), n_filters=(4, 4, 4))
    with pytest.raises(ValueError, match="need at least 15x15"):
        PixelEncoder((3, 8, 8), strides=(2, 2, 2), n_filters=(4, 4, 4), augmentation_pad=0)
    with pytest.raises(ValueError, match="strides"):
        PixelEncoder((3, 36, 36), strides=(0, 2), n_filters=(4, 4))
    assert PixelEncoder((3, 11, 11), n_filters=(4, 4, 4))(th.zeros(2, 3, 11, 11, dtype=th.uint8)).shape == (2, 50)


@pytest.mark.parametrize("threshold", [0.0, -1.0, float("nan"), float("inf")])
def test_distance_threshold(threshold: float) -> None:
    with pytest.raises(ValueError, match=r"distance_threshold=.*must be > 0"):
        gym.make("PixelGoalPointMass-v0", image_size=36, distance_threshold=threshold)
    env = gym.make("PixelGoalPointMass-v0", image_size=36)
    with pytest.raises(ValueError, match=r"distance_threshold=.*must be > 0"):
        EncoderHerReplayBuffer(10, env.observation_space, env.action_space, env=None, distance_threshold=threshold)


def test_pixel_threshold_and_reward_eps() -> None:
    for value in (0.0, 1.5):
        with pytest.raises(ValueError, match=r"pixel_threshold=.*lies in \(0, 1\]"):
            gym.make("PixelGoalReacher-v0", image_size=36, pixel_threshold=value)
    with pytest.raises(ValueError, match=r"cosine similarity threshold lies in \[-1, 1\)"):
        get_reward_fn("cosine_sqrt_dense", eps=1.5)
    with pytest.raises(ValueError, match="L2 distance threshold must be > 0"):
        get_reward_fn("l2_sparse", eps=0.0)


def test_a_replay_buffer_of_other_frames_is_refused_at_load(tmp_path, tiny_policy_kwargs: dict) -> None:
    small = ContrastiveTD3(
        "MultiInputPolicy", gym.make("PixelGoalPointMass-v0", image_size=36), buffer_size=50, policy_kwargs=tiny_policy_kwargs
    )
    small.learn(6)
    small.save_replay_buffer(tmp_path / "buffer.pkl")
    large = ContrastiveTD3(
        "MultiInputPolicy", gym.make("PixelGoalPointMass-v0", image_size=40), buffer_size=50, policy_kwargs=tiny_policy_kwargs
    )
    own = large.replay_buffer
    with pytest.raises(
        ValueError, match=r"filled with observations .*36, 36.* but this model takes .*40, 40.*load the buffer"
    ):
        large.load_replay_buffer(tmp_path / "buffer.pkl")
    assert large.replay_buffer is own  # the model keeps its own buffer
    assert small.env_id == large.env_id == "PixelGoalPointMass-v0"


def test_batch_size_of_at_least_one(tiny_policy_kwargs: dict) -> None:
    env = gym.make("PixelGoalPointMass-v0", image_size=36)
    with pytest.raises(ValueError, match=r"batch_size=0: a gradient step needs a batch of at least 1 transition"):
        ContrastiveTD3("MultiInputPolicy", env, batch_size=0, policy_kwargs=tiny_policy_kwargs, buffer_size=10)


@pytest.mark.parametrize(
    "policy_kwargs",
    [
        dict(augmentation_pad=1),
        dict(shared_translation=True),
        dict(precision="float32"),
        dict(encoder_tau=0.1),
        dict(pre_tanh_coef=0.01),
        dict(encoder_gradients="critic"),
    ],
)
def test_an_option_has_one_home(policy_kwargs: dict) -> None:
    env = BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)
    fix = r"set it in policy_kwargs\['features_extractor_kwargs'\]|pass it to ContrastiveTD3, not in policy_kwargs"
    with pytest.raises(ValueError, match=fix) as error:
        ContrastiveTD3("MultiInputPolicy", env, buffer_size=10, policy_kwargs=policy_kwargs)
    assert "\n" not in str(error.value)
