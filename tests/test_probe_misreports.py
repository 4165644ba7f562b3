"""Misreports and tracebacks found by probing: each test reproduces one defect, then checks its fix.

A model that takes another env's id, a ``predict`` that mixes batch sizes, ``summary`` / ``plot`` pooling runs of other
envs or other pairs or hiding a NaN, and inputs that gave a traceback instead of one line.
"""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import sb3_pixgoal  # noqa: F401  (registers the envs)
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.cli import main

ENV_KWARGS = dict(image_size=36, episode_length=5)


def make_env(env_id: str) -> gym.Env:
    return gym.make(env_id, **ENV_KWARGS)


@pytest.fixture(scope="module")
def point_mass_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A point_mass model at 36 px, trained 20 steps."""
    from tests.conftest import TINY_POLICY

    model = ContrastiveTD3(
        "MultiInputPolicy",
        make_env("PixelGoalPointMass-v0"),
        buffer_size=100,
        learning_starts=10,
        batch_size=8,
        policy_kwargs=TINY_POLICY,
        seed=0,
        device="cpu",
    )
    model.learn(20)
    path = tmp_path_factory.mktemp("models") / "pm.zip"
    model.save(path)
    return path


def test_predict_refuses_keys_of_different_batch_sizes(point_mass_zip: Path) -> None:
    model = ContrastiveTD3.load(point_mass_zip, device="cpu")
    obs, _ = make_env("PixelGoalPointMass-v0").reset(seed=0)
    mixed = {key: np.stack([value] * 3) for key, value in obs.items()}
    mixed["desired_goal"] = obs["desired_goal"]  # one goal, unbatched, beside three frames
    with pytest.raises(ValueError, match=r"observation \(3, 3, 36, 36\).*desired_goal \(3, 36, 36\)"):
        model.predict(mixed)
    mixed["desired_goal"] = np.stack([obs["desired_goal"]] * 2)  # batched, but 2 against 3
    with pytest.raises(ValueError, match="desired_goal"):
        model.predict(mixed)
    # Batched alike, or unbatched alike, predicts as before.
    assert model.predict({key: np.stack([value] * 3) for key, value in obs.items()})[0].shape == (3, 2)
    assert model.predict(obs)[0].shape == (2,)


def test_load_refuses_an_env_of_another_id_unless_adopted(point_mass_zip: Path, tmp_path: Path) -> None:
    reacher = make_env("PixelGoalReacher-v0")
    with pytest.raises(ValueError, match=r"trained on PixelGoalPointMass-v0.*PixelGoalReacher-v0.*adopt_env=True"):
        ContrastiveTD3.load(point_mass_zip, env=reacher, device="cpu")
    model = ContrastiveTD3.load(point_mass_zip, env=reacher, device="cpu", adopt_env=True)
    assert model.env_id == model.policy.env_id == "PixelGoalReacher-v0"
    model.learn(20)
    model.save(tmp_path / "reacher.zip")
    assert ContrastiveTD3.load(tmp_path / "reacher.zip", device="cpu").env_id == "PixelGoalReacher-v0"
    # The env it was trained on loads as before.
    assert ContrastiveTD3.load(point_mass_zip, env=make_env("PixelGoalPointMass-v0"), device="cpu").env_id == (
        "PixelGoalPointMass-v0"
    )


def test_set_env_checks_the_env_id_and_the_spaces(point_mass_zip: Path) -> None:
    model = ContrastiveTD3.load(point_mass_zip, env=make_env("PixelGoalPointMass-v0"), device="cpu")
    model.learn(20)  # a replay buffer of point_mass states
    with pytest.raises(ValueError, match=r"trained on PixelGoalPointMass-v0.*PixelGoalReacher-v0.*adopt_env=True"):
        model.set_env(make_env("PixelGoalReacher-v0"))
    # Adopting an env whose transitions the buffer cannot hold is refused too, before learn() would fail.
    with pytest.raises(ValueError, match=r"replay buffer holds .* of PixelGoalPointMass-v0"):
        model.set_env(make_env("PixelGoalReacher-v0"), adopt_env=True)
    with pytest.raises(ValueError, match=r"gives observations .*48, 48.*36, 36.*trained on PixelGoalPointMass-v0"):
        model.set_env(gym.make("PixelGoalPointMass-v0", image_size=48, episode_length=5))
    assert model.env_id == "PixelGoalPointMass-v0"
    fresh = ContrastiveTD3.load(point_mass_zip, device="cpu")  # no env, an empty buffer
    fresh.set_env(make_env("PixelGoalReacher-v0"), adopt_env=True)
    assert fresh.env_id == fresh.policy.env_id == "PixelGoalReacher-v0"
    fresh.learn(20)
