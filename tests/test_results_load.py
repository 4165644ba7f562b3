"""Every policy kept in results/ loads with this version and acts (their scores: docs/benchmarks.md's eval commands)."""

from pathlib import Path

import numpy as np
import pytest

from sb3_pixgoal.contrastive_td3 import ContrastiveTD3Policy

POLICIES = sorted((Path(__file__).resolve().parents[1] / "results" / "runs").glob("*/*/final_policy.zip"))


@pytest.mark.parametrize("path", POLICIES, ids=lambda path: f"{path.parents[1].name}/{path.parent.name}")
def test_a_results_policy_loads_and_acts(path: Path) -> None:
    policy = ContrastiveTD3Policy.load(str(path), device="cpu")
    obs = {key: space.sample() for key, space in policy.observation_space.spaces.items()}
    action, _ = policy.predict(obs, deterministic=True)
    assert action.shape == policy.action_space.shape and np.all(np.abs(action) <= 1)


def test_results_hold_policies():
    assert len(POLICIES) >= 17
