import csv
import json
import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import pytest

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.common import checkpoints
from sb3_pixgoal.common.checkpoints import (
    MANIFEST,
    TMP_PREFIX,
    AtomicCheckpointCallback,
    load_latest_checkpoint,
    read_manifest,
    resume_logger,
)

ENV_KWARGS = dict(image_size=36, episode_length=5)
TINY_CLI = '{"net_arch": [32, 32], "features_extractor_kwargs": {"features_dim": 16, "n_filters": [8, 8], "strides": [2, 2]}}'


def tiny_model(tiny_policy_kwargs: dict) -> ContrastiveTD3:
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    return ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=200, learning_starts=5, batch_size=8, policy_kwargs=tiny_policy_kwargs, seed=0
    )


def progress_timesteps(path) -> list[int]:
    with open(path) as file_handler:
        return [int(row["time/total_timesteps"]) for row in csv.DictReader(file_handler) if row["time/total_timesteps"]]


def test_kill_and_resume(tmp_path):
    run = tmp_path / "run"
    total = 400
    train = [sys.executable, "-m", "sb3_pixgoal", "train"]
    flags = ["--env", "PixelGoalPointMass-v0", "--output", str(run), "--timesteps", str(total), "--seed", "0"]
    flags += ["--image-size", "36", "--episode-length", "5", "--buffer-size", "300", "--learning-starts", "10"]
    flags += ["--batch-size", "16", "--checkpoint-freq", "20", "--eval-episodes", "1", "--policy-kwargs", TINY_CLI]
    env = dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL="egl")
    with open(tmp_path / "first.log", "w") as log:
        process = subprocess.Popen([*train, *flags], stdout=log, stderr=subprocess.STDOUT, env=env)
        deadline = time.monotonic() + 300  # a guard against a hang, not a speed target: slow CPUs start slowly
        while not (run / "checkpoints" / MANIFEST).exists():
            assert process.poll() is None, (tmp_path / "first.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "no checkpoint within 300 s"
            time.sleep(0.02)
        process.send_signal(signal.SIGKILL)
        assert process.wait(timeout=30) == -signal.SIGKILL
    killed_at = read_manifest(str(run / "checkpoints"))["num_timesteps"]
    assert 20 <= killed_at < total and killed_at % 20 == 0
    assert json.loads((run / "args.json").read_text())["timesteps"] == total
    before = progress_timesteps(run / "progress.csv")

    result = subprocess.run([*train, "--resume", str(run)], capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["resumed_from"] == killed_at  # lost less than one checkpoint interval
    assert summary["replay_buffer_size_at_resume"] > 0
    assert summary["num_timesteps"] == total
    assert ContrastiveTD3.load(run / "model.zip", env=gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)).num_timesteps == total
    after = progress_timesteps(run / "progress.csv")
    assert after[: len(before)] == before and len(after) > len(before) and after[-1] > killed_at  # appended
    manifest = read_manifest(str(run / "checkpoints"))
    assert manifest["num_timesteps"] == total and len(manifest["checkpoints"]) == 2
    assert sorted(os.listdir(run / "checkpoints")) == sorted(
        [MANIFEST] + [e[key] for e in manifest["checkpoints"] for key in ("model", "replay_buffer")]
    )


def test_crash_mid_write_is_never_read(tmp_path, monkeypatch, tiny_policy_kwargs):
    model = tiny_model(tiny_policy_kwargs)
    save_path = str(tmp_path / "checkpoints")
    model.learn(20, callback=AtomicCheckpointCallback(10, save_path, keep_last=3))
    manifest = read_manifest(save_path)
    assert manifest["num_timesteps"] == 20 and [e["num_timesteps"] for e in manifest["checkpoints"]] == [10, 20]

    # Crash after the new model file is complete but while the buffer is being renamed: no manifest update.
    real_replace = os.replace

    def crash_on_buffer(src: str, dst: str) -> None:
        if dst.endswith(".pkl"):
            raise KeyboardInterrupt("killed")
        real_replace(src, dst)

    monkeypatch.setattr(checkpoints.os, "replace", crash_on_buffer)
    callback = AtomicCheckpointCallback(10, save_path)
    with pytest.raises(KeyboardInterrupt):
        model.learn(10, callback=callback, reset_num_timesteps=False)
    monkeypatch.setattr(checkpoints.os, "replace", real_replace)
    files = os.listdir(save_path)
    assert any(name.startswith(TMP_PREFIX) for name in files)  # the half-written buffer
    assert "rl_model_30_steps.zip" in files  # written, but not named by the manifest
    # A truncated file with a checkpoint's name is never picked up either: only the manifest decides.
    (tmp_path / "checkpoints" / "rl_model_40_steps.zip").write_bytes(b"PK\x03\x04 half")
    assert read_manifest(save_path)["num_timesteps"] == 20

    resumed = load_latest_checkpoint(save_path, gym.make("PixelGoalPointMass-v0", **ENV_KWARGS))
    assert resumed.num_timesteps == 20 and resumed.replay_buffer.size() == 20
    resumed.learn(10, callback=AtomicCheckpointCallback(10, save_path), reset_num_timesteps=False)
    assert not any(name.startswith(TMP_PREFIX) for name in os.listdir(save_path))  # leftovers cleaned at start
    assert read_manifest(save_path)["num_timesteps"] == resumed.num_timesteps == 30


def test_resume_loses_no_update(tmp_path, tiny_policy_kwargs):
    model = tiny_model(tiny_policy_kwargs)  # learning_starts=5: steps 6, 7, ... each end with one update
    save_path = tmp_path / "checkpoints"
    model.learn(20, callback=AtomicCheckpointCallback(10, str(save_path), keep_last=2))
    assert read_manifest(str(save_path))["n_updates"] == model._n_updates == 15
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    # The 10-step checkpoint holds the weights after step 10's update, not before it.
    resumed = ContrastiveTD3.load(save_path / "rl_model_10_steps.zip", env=env)
    assert resumed.num_timesteps == 10 and resumed._n_updates == 5
    resumed.load_replay_buffer(save_path / "rl_model_replay_buffer_10_steps.pkl")
    resumed.learn(10, reset_num_timesteps=False)
    assert resumed.num_timesteps == 20 and resumed._n_updates == model._n_updates


def test_resume_logger_appends_and_drops_partial_row(tmp_path):
    (tmp_path / "progress.csv").write_text("a,b\n1,2\n3,")
    logger = resume_logger(str(tmp_path), ["csv"])
    logger.record("a", 5)
    logger.record("c", 6)
    logger.dump()
    logger.close()
    assert (tmp_path / "progress.csv").read_text().splitlines() == ["a,b,c", "1,2,", "5,,6"]
    with pytest.raises(FileNotFoundError, match="No complete checkpoint"):
        load_latest_checkpoint(str(tmp_path), None)
    with pytest.raises(ValueError, match="at least 1"):
        AtomicCheckpointCallback(0, str(tmp_path))
