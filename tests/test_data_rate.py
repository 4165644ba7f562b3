"""The data rate (agent steps per update) of the pose entries, set and logged apart, and the oracle rewards in
training on a pose env."""

import json

import gymnasium as gym
import numpy as np
import pytest

from sb3_pixgoal.cli import main
from sb3_pixgoal.cli.common import PREDICT_ONLY
from sb3_pixgoal.contrastive_td3 import ContrastiveTD3
from sb3_pixgoal.envs.pose import POSE_DISTANCE_SCALE, POSE_THRESHOLD, quadruped_pose_error
from sb3_pixgoal.zoo.config import load_zoo_entry, merge_kwargs, read_zoo_entry

POSE_IDS = ["PixelGoalWalkerPose-v0", "PixelGoalQuadrupedPose-v0"]
TINY = '{"net_arch": [32, 32], "features_extractor_kwargs": {"features_dim": 16, "n_filters": [8, 8], "strides": [2, 2]}}'


@pytest.mark.parametrize("env_id", POSE_IDS)
def test_the_pose_entries_state_their_data_rate(env_id: str) -> None:
    assert read_zoo_entry(env_id)["train_freq"] == 5 and read_zoo_entry(env_id)["gradient_steps"] == 1
    hyperparams, _ = load_zoo_entry(env_id)  # what benchmarks/reproduce.py writes to config.json, row on top
    assert hyperparams["train_freq"] == 5 and hyperparams["gradient_steps"] == 1
    entry = read_zoo_entry(env_id)  # the 25k updates measured, after the warm-up steps
    assert (entry["n_timesteps"] - hyperparams["learning_starts"]) // hyperparams["train_freq"] == 25_000


def test_train_takes_the_data_rate_and_logs_steps_and_updates_apart(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    flags = "--timesteps 20 --image-size 36 --episode-length 4 --learning-starts 8 --buffer-size 200 --batch-size 8"
    flags += " --train-freq 2 --gradient-steps 1 --reward-fn oracle --eval-freq 10 --n-eval 1 --eval-episodes 1"
    flags += " --log-formats csv --no-progress"
    main(["train", "--env", "PixelGoalWalkerPose-v0", "--output", str(out), "--policy-kwargs", TINY, *flags.split()])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # one update every 2 agent steps once past learning_starts: at steps 10, 12, ..., 20
    assert summary["num_timesteps"] == 20 and summary["n_updates"] == 6
    settings = json.loads((out / "args.json").read_text())
    assert settings["train_freq"] == 2 and settings["gradient_steps"] == 1 and settings["zoo_entry"]["train_freq"] == 5
    model = ContrastiveTD3.load(out / "model.zip", device="cpu", custom_objects=PREDICT_ONLY)
    assert model.train_freq.frequency == 2 and model.gradient_steps == 1
    evaluations = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    # an evaluation runs after its agent step and before that step's update, so the final model is scored again
    assert [(e["timesteps"], e["n_updates"]) for e in evaluations] == [(10, 0), (20, 5), (20, 6)]
    header = (out / "progress.csv").read_text().splitlines()[0].split(",")
    assert "time/total_timesteps" in header and "train/n_updates" in header
    # the oracle reward is the pose success, so it agrees with the true success exactly
    rows = (out / "progress.csv").read_text().splitlines()
    correlations = [row.split(",")[header.index("train/reward_correlation")] for row in rows[1:]]
    assert all(float(value) in (0.0, 1.0) for value in correlations if value)


def test_the_oracles_read_the_pose_envs_success(tiny_policy_kwargs: dict) -> None:
    env = gym.make("PixelGoalQuadrupedPose-v0", image_size=36, episode_length=4)
    kwargs = dict(buffer_size=100, learning_starts=8, batch_size=8, seed=0, device="cpu", policy_kwargs=tiny_policy_kwargs)
    model = ContrastiveTD3("MultiInputPolicy", env, replay_buffer_kwargs=dict(reward_fn="oracle_dense"), **kwargs)
    buffer = model.replay_buffer  # read through the model's VecEnv and its Monitor wrapper
    assert buffer.distance_fn is quadruped_pose_error and buffer.distance_threshold == POSE_THRESHOLD
    assert buffer.distance_scale == POSE_DISTANCE_SCALE
    model.learn(12)
    rewards = buffer.sample(16).rewards.numpy()
    assert model._n_updates > 0 and ((rewards <= 0) & (rewards >= -1)).all() and np.unique(rewards).size > 2


@pytest.mark.parametrize("short", ["walker_pose", "quadruped_pose"])
def test_the_pose_rows_change_the_data_rate_the_penalty_and_the_reward(short: str) -> None:
    from benchmarks.reproduce import POSE_ENV_IDS, ROWS

    entry, _ = load_zoo_entry(POSE_ENV_IDS[short])
    assert entry["train_freq"] == 5 and entry["pre_tanh_coef"] == 1e-3  # LEXA's rate, with the penalty
    buffer = entry["replay_buffer_kwargs"]
    for name, changed in (
        (f"main-{short}", {}),
        (f"train_freq_10-{short}", dict(train_freq=10)),
        (f"train_freq_1-{short}", dict(train_freq=1, pre_tanh_coef=0.0)),
        (f"oracle-{short}", dict(replay_buffer_kwargs={**buffer, "reward_fn": "oracle"})),
        (f"oracle_dense-{short}", dict(replay_buffer_kwargs={**buffer, "reward_fn": "oracle_dense"})),
    ):
        row = dict(ROWS[name])
        assert row.pop("env") == POSE_ENV_IDS[short]
        assert merge_kwargs(entry, row) == {**entry, **changed}, name
