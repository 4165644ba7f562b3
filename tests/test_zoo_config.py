"""The zoo config reader: lin_ schedules for every learning rate, and clear errors for bad ones."""

import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.common.noise import LinearNormalActionNoise
from sb3_pixgoal.zoo.config import (
    POLICY_SCHEDULE_KEYS,
    apply_zoo_action_noise,
    linear_schedule,
    load_zoo_entry,
    load_zoo_env_wrapper,
    merge_kwargs,
    parse_env_wrapper,
    parse_policy_schedules,
    parse_schedule,
)


def test_parse_schedule() -> None:
    schedule = parse_schedule("learning_rate", "lin_1e-3")
    assert schedule(1.0) == pytest.approx(1e-3) and schedule(0.25) == pytest.approx(2.5e-4) and schedule(0.0) == 0.0
    assert parse_schedule("learning_rate", 3e-4) == 3e-4
    assert parse_schedule("learning_rate", "1e-3") == 1e-3  # how PyYAML loads 1e-3
    for bad in ("cos_1e-3", "lin_fast", "fast"):
        with pytest.raises(ValueError, match=r"learning_rate: .* lin_1e-3"):
            parse_schedule("learning_rate", bad)


def test_yaml_schedules_reach_every_optimizer(tmp_path: Path, tiny_policy_kwargs: dict) -> None:
    config = tmp_path / "config.yml"
    config.write_text(
        "BitFlip:\n  learning_rate: lin_1e-3\n  policy_kwargs: \"dict(contrastive_lr='lin_5e-4')\"\n  n_timesteps: 40\n"
    )
    entry, env_kwargs = load_zoo_entry("BitFlip", str(config))
    assert env_kwargs == {} and "n_timesteps" not in entry
    # The same repr as a row built with linear_schedule: benchmarks/reproduce.py compares configs by it on resume.
    assert repr(entry["learning_rate"]) == repr(linear_schedule(1e-3))

    env = BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)
    model = ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=100, learning_starts=20, batch_size=8, seed=0, device="cpu",
        **merge_kwargs(entry, dict(policy_kwargs=tiny_policy_kwargs)),
    )  # fmt: skip
    # The encoder follows learning_rate, the bilinear head its own schedule.
    assert model.lr_schedule(0.5) == model.encoder_lr_schedule(0.5) == pytest.approx(5e-4)
    assert model.contrastive_lr_schedule(0.5) == pytest.approx(2.5e-4)
    model.learn(40)
    # SB3 moves the progress on before each train(): the last update ran at 0 progress remaining.
    optimizers = [
        model.actor.optimizer,
        model.critic.optimizer,
        model.policy.encoder.optimizer,
        model.policy.curl_head.optimizer,
    ]
    assert all(group["lr"] == 0.0 for optimizer in optimizers for group in optimizer.param_groups)


def test_the_policy_learning_rates_take_schedules() -> None:
    policy_kwargs = {**{key: "lin_2e-3" for key in POLICY_SCHEDULE_KEYS}, "net_arch": [8]}
    parsed = parse_policy_schedules(policy_kwargs)
    assert all(parsed[key](0.5) == pytest.approx(1e-3) for key in POLICY_SCHEDULE_KEYS) and parsed["net_arch"] == [8]
    with pytest.raises(ValueError, match="encoder_lr"):
        parse_policy_schedules({"encoder_lr": "fast"})


@pytest.mark.parametrize("key", ["augmentation_pad", "contrastive_learning_rate", "predict_with_target_actor"])
def test_an_entry_sets_policy_options_in_policy_kwargs(tmp_path: Path, key: str) -> None:
    config = tmp_path / "config.yml"
    config.write_text(f"BitFlip:\n  {key}: 1\n")
    with pytest.raises(ValueError, match=rf"sets {key}, a policy option: write policy_kwargs: \"dict\(") as error:
        load_zoo_entry("BitFlip", str(config))
    assert "\n" not in str(error.value)


def test_env_wrapper_reads_rl_zoo3s_three_forms() -> None:
    from gymnasium.wrappers import ClipAction, TimeLimit

    env = BitFlippingEnv(n_bits=4, continuous=True)
    assert parse_env_wrapper(None) is None
    assert isinstance(parse_env_wrapper("gymnasium.wrappers.ClipAction")(env), ClipAction)
    limited = parse_env_wrapper({"gymnasium.wrappers.TimeLimit": {"max_episode_steps": 7}})(env)
    assert isinstance(limited, TimeLimit) and limited._max_episode_steps == 7
    # A list is applied in order, the first innermost.
    both = parse_env_wrapper(["gymnasium.wrappers.ClipAction", {"gymnasium.wrappers.TimeLimit": {"max_episode_steps": 3}}])
    wrapped = both(env)
    assert isinstance(wrapped, TimeLimit) and isinstance(wrapped.env, ClipAction) and wrapped.env.env is env
    for bad, match in [
        (3, "neither 'module.Class'"),
        ({"a.B": {}, "c.D": {}}, "neither 'module.Class'"),
        ("gymnasium.wrappers.NoSuchWrapper", "cannot import 'gymnasium.wrappers.NoSuchWrapper'"),
        ("no_such_module.Wrapper", "cannot import 'no_such_module.Wrapper'"),
        ("ClipAction", "full module.Class path"),
    ]:
        with pytest.raises(ValueError, match=match):
            parse_env_wrapper(bad)


def test_the_entry_wrapper_and_the_keys_only_rl_zoo3_applies(tmp_path: Path) -> None:
    config = tmp_path / "config.yml"
    config.write_text(
        "Plain:\n  normalize: False\n  gamma: 0.9\n"
        "Wrapped:\n  env_wrapper:\n    - gymnasium.wrappers.ClipAction\n  gamma: 0.9\n"
        "Normalized:\n  normalize: True\n"
        "Stacked:\n  frame_stack: 2\n"
        "VecWrapped:\n  vec_env_wrapper: stable_baselines3.common.vec_env.VecMonitor\n"
    )
    assert load_zoo_env_wrapper("Plain", str(config)) is None
    entry, _ = load_zoo_entry("Wrapped", str(config))
    assert entry == {"gamma": 0.9}  # the wrapper is not an algorithm argument
    assert load_zoo_env_wrapper("Wrapped", str(config)) is not None
    for env_id, key in [("Normalized", "normalize"), ("Stacked", "frame_stack"), ("VecWrapped", "vec_env_wrapper")]:
        with pytest.raises(ValueError, match=rf"{env_id} sets {key}: .* only rl-zoo3 applies"):
            load_zoo_entry(env_id, str(config))


def test_noise_type_and_std_become_the_action_noise(tmp_path: Path, tiny_policy_kwargs: dict) -> None:
    config = tmp_path / "config.yml"
    config.write_text(
        "Normal:\n  noise_type: 'normal'\n  noise_std: 0.3\n"
        "OU:\n  noise_type: 'ornstein-uhlenbeck'\n  noise_std: 0.2\n"
        "StdOnly:\n  noise_std: 0.3\n"
        "TypeOnly:\n  noise_type: 'normal'\n"
        "Unknown:\n  noise_type: 'uniform'\n  noise_std: 0.3\n"
        "Decaying:\n  noise_type: 'normal'\n  noise_std: 'linear(0.5, 0.1, 1e3)'\n"
        "DecayingOU:\n  noise_type: 'ornstein-uhlenbeck'\n  noise_std: 'linear(0.5,0.1,1000)'\n"
        "BadSchedule:\n  noise_type: 'normal'\n  noise_std: 'linear(0.5,0.1,10.5)'\n"
        "BadStd:\n  noise_type: 'normal'\n  noise_std: 'lin_0.5'\n"
    )
    env = BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)
    entry, _ = load_zoo_entry("Normal", str(config))
    assert entry == {"noise_type": "normal", "noise_std": 0.3}  # left for the action space to size
    hyperparams = apply_zoo_action_noise(entry, env.action_space)
    assert "noise_type" in entry and set(hyperparams) == {"action_noise"}  # a copy: the entry is unchanged
    model = ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=100, learning_starts=20, batch_size=8, seed=0, device="cpu",
        policy_kwargs=tiny_policy_kwargs, **hyperparams,
    )  # fmt: skip
    assert isinstance(model.action_noise, NormalActionNoise)
    samples = np.stack([model.action_noise() for _ in range(4000)])
    assert samples.shape == (4000, 4) and samples.std(axis=0) == pytest.approx(0.3 * np.ones(4), rel=0.1)

    entry, _ = load_zoo_entry("OU", str(config))
    noise = apply_zoo_action_noise(entry, env.action_space)["action_noise"]
    assert isinstance(noise, OrnsteinUhlenbeckActionNoise) and noise._sigma.tolist() == [0.2] * 4
    # Without either key the entry passes through: ContrastiveTD3 then builds its own default noise.
    assert apply_zoo_action_noise({"gamma": 0.9}, env.action_space) == {"gamma": 0.9}
    with pytest.raises(ValueError, match=r"sets noise_std alone.*add noise_type"):
        apply_zoo_action_noise(load_zoo_entry("StdOnly", str(config))[0], env.action_space)
    with pytest.raises(ValueError, match=r"sets noise_type alone.*add noise_std"):
        apply_zoo_action_noise(load_zoo_entry("TypeOnly", str(config))[0], env.action_space)
    with pytest.raises(ValueError, match="'uniform' is not a noise rl-zoo3 knows"):
        apply_zoo_action_noise(load_zoo_entry("Unknown", str(config))[0], env.action_space)
    with pytest.raises(ValueError, match="needs a Box action space"):
        apply_zoo_action_noise(load_zoo_entry("Normal", str(config))[0], gym.spaces.Discrete(3))
    # DrQ-v2's linear(initial,final,steps): the std at each env step, and clear errors for what it cannot mean.
    noise = apply_zoo_action_noise(load_zoo_entry("Decaying", str(config))[0], env.action_space)["action_noise"]
    assert isinstance(noise, LinearNormalActionNoise) and noise.decay_steps == 1000
    stds = []
    for _ in range(1200):
        stds.append(noise.sigma.copy())
        noise()
    assert stds[0] == pytest.approx([0.5] * 4) and stds[500] == pytest.approx([0.3] * 4)
    assert stds[1000] == pytest.approx([0.1] * 4) and stds[1199] == pytest.approx([0.1] * 4)
    for env_id, message in [
        ("DecayingOU", "decays a Gaussian noise; write noise_type: 'normal'"),
        ("BadSchedule", "a whole number of steps >= 1"),
        ("BadStd", "'lin_0.5' is neither a std >= 0 nor a schedule: write e.g. noise_std: 0.1, or"),
    ]:
        with pytest.raises(ValueError, match=re.escape(message)):
            apply_zoo_action_noise(load_zoo_entry(env_id, str(config))[0], env.action_space)


def test_the_defaults_are_reachers_entry() -> None:
    """``ContrastiveTD3("MultiInputPolicy", env)`` trains the config that reacher's row of the results table measured."""
    import inspect

    entry, env_kwargs = load_zoo_entry("PixelGoalReacher-v0")
    defaults = inspect.signature(ContrastiveTD3.__init__).parameters
    scalars = {key: value for key, value in entry.items() if key in defaults and not key.endswith("_kwargs")}
    assert {"train_freq", "gradient_steps", "pre_tanh_coef", "encoder_gradients"} <= set(scalars)
    assert scalars == {key: defaults[key].default for key in scalars}
    model = ContrastiveTD3("MultiInputPolicy", gym.make("PixelGoalReacher-v0", image_size=36), buffer_size=10)
    assert model.train_freq.frequency == 2 and model.gradient_steps == 1
    assert model.policy.encoder.augmentation_pad == entry["policy_kwargs"]["features_extractor_kwargs"]["augmentation_pad"]
    buffer_kwargs = entry["replay_buffer_kwargs"]
    assert model.replay_buffer.reward_fn == buffer_kwargs["reward_fn"]
    assert model.replay_buffer.n_sampled_goal == buffer_kwargs["n_sampled_goal"]
    assert env_kwargs == {"image_size": 64, "episode_length": 50, "action_repeat": 10}
