"""The zoo config reader: lin_ schedules for every learning rate, and clear errors for bad ones."""

from pathlib import Path

import pytest
from stable_baselines3.common.envs import BitFlippingEnv

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.zoo import PixGoalExperimentManager
from sb3_pixgoal.zoo_config import SCHEDULE_KEYS, linear_schedule, load_zoo_entry, parse_schedule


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
    config.write_text("BitFlip:\n  learning_rate: lin_1e-3\n  contrastive_learning_rate: lin_5e-4\n  n_timesteps: 40\n")
    entry, env_kwargs = load_zoo_entry("BitFlip", str(config))
    assert env_kwargs == {} and "n_timesteps" not in entry
    # The same repr as a row built with linear_schedule: benchmarks/reproduce.py compares configs by it on resume.
    assert repr(entry["learning_rate"]) == repr(linear_schedule(1e-3))

    env = BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)
    model = ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=100, learning_starts=20, batch_size=8, seed=0, device="cpu",
        policy_kwargs=tiny_policy_kwargs, **entry,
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


def test_zoo_manager_parses_the_extra_learning_rates() -> None:
    hyperparams = {key: "lin_2e-3" for key in SCHEDULE_KEYS}
    processed = PixGoalExperimentManager._preprocess_schedules(hyperparams)
    assert all(processed[key](0.5) == pytest.approx(1e-3) for key in SCHEDULE_KEYS)
    with pytest.raises(ValueError, match="encoder_learning_rate"):
        PixGoalExperimentManager._preprocess_schedules({"encoder_learning_rate": "fast"})
