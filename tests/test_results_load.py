"""Every policy kept in results/ loads with this version and acts (their scores: docs/benchmarks.md's eval commands)."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.td3.policies import MultiInputPolicy as TD3MultiInputPolicy

from sb3_pixgoal.contrastive_td3 import ContrastiveTD3Policy

ROOT = Path(__file__).resolve().parents[1]
RUNS, DOCS = ROOT / "results" / "runs", ROOT / "docs"
POLICIES = sorted(RUNS.glob("*/*/final_policy.zip"))


def observes_state(run: Path) -> bool:
    """:return: Whether the run is a true-state control (its policy is stock TD3's, on vectors)."""
    config = run / "config.json"
    return config.is_file() and json.loads(config.read_text()).get("observation") == "state"


@pytest.mark.parametrize("path", POLICIES, ids=lambda path: f"{path.parents[1].name}/{path.parent.name}")
def test_a_results_policy_loads_and_acts(path: Path) -> None:
    policy = (TD3MultiInputPolicy if observes_state(path.parent) else ContrastiveTD3Policy).load(str(path), device="cpu")
    obs = {key: space.sample() for key, space in policy.observation_space.spaces.items()}
    action, _ = policy.predict(obs, deterministic=True)
    assert action.shape == policy.action_space.shape and np.all(np.abs(action) <= 1)


def test_results_hold_policies():
    # Every run scored on the test set keeps the policy it was scored with (its env and image size)
    scored = sorted(RUNS.glob("*/*/test.json"))
    assert len(scored) >= 17
    for test_file in scored:
        score = json.loads(test_file.read_text())
        data = th.load(test_file.parent / "final_policy.zip", map_location="cpu", weights_only=False)["data"]
        where = test_file.parent.relative_to(RUNS)
        assert data.get("env_id", score["env"]) == score["env"], where  # policies saved before 1.0 name no env
        shape = data["observation_space"]["observation"].shape
        if observes_state(test_file.parent):  # the state and its velocities; the pixel env's size, never rendered
            assert len(shape) == 1 and score["algo"] == "td3", where
        else:
            assert shape == (3, score["image_size"], score["image_size"]), where
    # and every policy the docs tell readers to evaluate is here
    named = {
        match
        for doc in DOCS.glob("*.md")
        for match in re.findall(r"results/runs/([^/ ]+/seed\d+)/final_policy\.zip", doc.read_text())
    }
    assert named and all((RUNS / run / "final_policy.zip").is_file() for run in named), named
