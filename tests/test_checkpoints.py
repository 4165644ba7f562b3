import csv
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time

import gymnasium as gym
import pytest

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.cli import main
from sb3_pixgoal.training import checkpoints
from sb3_pixgoal.training.checkpoints import (
    MANIFEST,
    TMP_PREFIX,
    AtomicCheckpointCallback,
    CheckpointError,
    CheckpointWarning,
    load_latest_checkpoint,
    read_manifest,
    record_name,
)
from sb3_pixgoal.training.run_logs import resume_logger

ENV_KWARGS = dict(image_size=36, episode_length=5)
TINY_CLI = '{"net_arch": [32, 32], "features_extractor_kwargs": {"features_dim": 16, "n_filters": [8, 8], "strides": [2, 2]}}'


def tiny_model(tiny_policy_kwargs: dict) -> ContrastiveTD3:
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    return ContrastiveTD3(  # one update per agent step (the default is one per 2): a few steps give many updates
        "MultiInputPolicy", env, buffer_size=200, learning_starts=5, batch_size=8, train_freq=1,
        policy_kwargs=tiny_policy_kwargs, seed=0,
    )  # fmt: skip


def progress_timesteps(path) -> list[int]:
    with open(path) as file_handler:
        return [int(row["time/total_timesteps"]) for row in csv.DictReader(file_handler) if row["time/total_timesteps"]]


TRAIN = [sys.executable, "-m", "sb3_pixgoal", "train"]
CHILD_ENV = dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL="egl")


def train_flags(run, timesteps: int, seed: int = 0) -> list[str]:
    flags = ["--env", "PixelGoalPointMass-v0", "--output", str(run), "--timesteps", str(timesteps), "--seed", str(seed)]
    flags += ["--image-size", "36", "--episode-length", "5", "--buffer-size", "400", "--learning-starts", "10"]
    flags += ["--batch-size", "16", "--checkpoint-freq", "20", "--eval-episodes", "0", "--n-eval", "2"]
    flags += ["--policy-kwargs", TINY_CLI]
    return [*flags, "--log-formats", "csv", "--no-progress"]


def run_cli(capsys, *argv: str) -> tuple[int, dict | None, str]:
    """Run ``sb3-pixgoal`` in-process: exit status, the JSON summary (None on error) and stderr."""
    try:
        main(list(argv))
    except SystemExit as error:
        return int(error.code), None, capsys.readouterr().err
    captured = capsys.readouterr()
    return 0, json.loads(captured.out.strip().splitlines()[-1]), captured.err


def kill_when(process: subprocess.Popen, log_path, ready) -> None:
    """SIGKILL ``process`` as soon as ``ready()`` holds (it must not exit first)."""
    deadline = time.monotonic() + 300  # a guard against a hang, not a speed target: slow CPUs start slowly
    while not ready():
        assert process.poll() is None, "the run ended before it was killed:\n" + open(log_path).read()[-3000:]
        assert time.monotonic() < deadline, "not ready within 300 s"
        time.sleep(0.002)
    process.send_signal(signal.SIGKILL)
    assert process.wait(timeout=30) == -signal.SIGKILL


def start(command: list[str], log_path) -> subprocess.Popen:
    with open(log_path, "w") as log:
        return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=CHILD_ENV)


def manifest_steps(run) -> int:
    manifest = read_manifest(str(run / "checkpoints")) if (run / "checkpoints").is_dir() else None
    return -1 if manifest is None else manifest["num_timesteps"]


class BetweenCheckpoints:
    """Ready ``fraction`` of a checkpoint interval after the run's manifest reaches ``target`` steps.

    The interval is the latest one this attempt wrote (0 before it has written two), so that the kill lands between
    two checkpoints however fast the machine steps.
    """

    def __init__(self, run, target: int, fraction: float) -> None:
        self.run, self.target, self.fraction = run, target, fraction
        self.start_steps, self.first_seen = manifest_steps(run), {}

    def __call__(self) -> bool:
        now, steps = time.monotonic(), manifest_steps(self.run)
        if steps > self.start_steps:
            self.first_seen.setdefault(steps, now)
        if steps < self.target:
            return False
        times = sorted(self.first_seen.values())
        interval = times[-1] - times[-2] if len(times) >= 2 else 0.0
        return now - self.first_seen.get(steps, now) >= self.fraction * interval


def test_an_output_folder_belongs_to_one_run(tmp_path, capsys):
    run = tmp_path / "run"
    code, first, _ = run_cli(capsys, "train", *train_flags(run, 60, seed=0))
    assert code == 0 and first["num_timesteps"] == 60

    # Another run into the same folder is refused, in one line that names both ways out.
    code, _, err = run_cli(capsys, "train", *train_flags(run, 200, seed=1))
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "already holds a run" in err and f"--resume {run}" in err and "--overwrite" in err
    assert json.loads((run / "args.json").read_text())["run_id"] == first["run_id"]  # nothing was written

    # With --overwrite it replaces the old run; killed mid-way, --resume continues it, not the old one.
    log_path = tmp_path / "second.log"
    process = start([*TRAIN, *train_flags(run, 200, seed=1), "--overwrite"], log_path)
    kill_when(process, log_path, lambda: manifest_steps(run) >= 80)
    killed_at = manifest_steps(run)
    second_id = json.loads((run / "args.json").read_text())["run_id"]
    assert second_id != first["run_id"] and 80 <= killed_at < 200
    before = progress_timesteps(run / "progress.csv")
    assert before[0] <= 20 and before[-1] >= killed_at  # the old run's log went with it

    code, summary, err = run_cli(capsys, "train", "--resume", str(run))
    assert code == 0, err
    assert summary["run_id"] == second_id and summary["resumed_from"] == killed_at
    assert summary["replay_buffer_size_at_resume"] == killed_at and summary["num_timesteps"] == 200
    model = ContrastiveTD3.load(run / "model.zip", env=gym.make("PixelGoalPointMass-v0", **ENV_KWARGS))
    assert model.num_timesteps == 200 and model.seed == 1
    after = progress_timesteps(run / "progress.csv")
    assert after[: len(before)] == before and after[-1] == 200  # appended
    manifest = read_manifest(str(run / "checkpoints"))
    assert manifest["num_timesteps"] == 200 and len(manifest["checkpoints"]) == 2
    assert sorted(os.listdir(run / "checkpoints")) == sorted(
        [MANIFEST]
        + [name for e in manifest["checkpoints"] for name in (e["model"], e["replay_buffer"], record_name(e["model"]))]
    )

    # Checkpoints of another run are never loaded, even when they sit in the run's own folder.
    other = tmp_path / "other"
    assert run_cli(capsys, "train", *train_flags(other, 20, seed=2))[0] == 0
    shutil.rmtree(other / "checkpoints")
    shutil.copytree(run / "checkpoints", other / "checkpoints")
    code, _, err = run_cli(capsys, "train", "--resume", str(other))
    assert code == 2 and "holds checkpoints of another run" in err and len(err.strip().splitlines()) == 1


def test_resume_extends_a_run_and_refuses_other_flags(tmp_path, capsys):
    run = tmp_path / "run"
    assert run_cli(capsys, "train", *train_flags(run, 40))[0] == 0
    code, summary, err = run_cli(capsys, "train", "--resume", str(run), "--timesteps", "60", "--no-progress")
    assert code == 0 and summary["resumed_from"] == 40 and summary["num_timesteps"] == summary["timesteps"] == 60
    assert f"Extending the run in {run} from 40 to 60 env steps" in err
    assert json.loads((run / "args.json").read_text())["timesteps"] == 60
    assert read_manifest(str(run / "checkpoints"))["num_timesteps"] == 60
    code, _, err = run_cli(capsys, "train", "--resume", str(run), "--timesteps", "50")
    assert code == 2 and "at 60 steps already" in err
    code, _, err = run_cli(capsys, "train", "--resume", str(run), "--seed", "3", "--batch-size", "4")
    assert code == 2 and "--seed --batch-size cannot apply" in err
    settings = json.loads((run / "args.json").read_text())
    (run / "args.json").write_text(json.dumps({**settings, "seed": 5}))
    code, _, err = run_cli(capsys, "train", "--resume", str(run))
    assert code == 2 and "does not match the run" in err


def test_kill_before_the_first_checkpoint_restarts_the_run(tmp_path, capsys):
    run = tmp_path / "run"
    log_path = tmp_path / "first.log"
    kill_when(start([*TRAIN, *train_flags(run, 40)], log_path), log_path, lambda: (run / "args.json").exists())
    assert manifest_steps(run) < 40
    code, summary, _ = run_cli(capsys, "train", "--resume", str(run))
    assert code == 0 and summary["num_timesteps"] == 40 and summary["resumed_from"] in (None, 20)


def test_chaos_kills_at_random_moments(tmp_path, capsys):
    """SIGKILL a real run at random moments (one while a checkpoint is written), resume it each time."""
    total, rng = 200, random.Random(0)
    run = tmp_path / "run"
    steps_at_kill, mid_write, resumed = [], 0, 0
    for kill in range(5):
        complete_before = manifest_steps(run)
        log_path = tmp_path / f"attempt{kill}.log"
        process = start([*TRAIN, *train_flags(run, total)] if kill == 0 else [*TRAIN, "--resume", str(run)], log_path)
        if kill == 3:  # while a checkpoint's files are being written
            kill_when(process, log_path, lambda: any(n.startswith(TMP_PREFIX) for n in os.listdir(run / "checkpoints")))
            mid_write += any(n.startswith(TMP_PREFIX) for n in os.listdir(run / "checkpoints"))
        else:  # at a random moment: after a random number of checkpoints, somewhere between two of them
            target = min(complete_before + rng.randrange(20, 41, 20), total - 40)
            kill_when(process, log_path, BetweenCheckpoints(run, target, rng.uniform(0.0, 0.9)))
        log_text = log_path.read_text()
        if "Resuming" in log_text:  # (not killed while starting) a resume starts from the newest complete checkpoint
            assert f"from its checkpoint at {complete_before} steps" in log_text, log_text[-2000:]
            resumed += 1
        steps_at_kill.append(manifest_steps(run))
    assert mid_write == 1, "the kill during a checkpoint write landed after the write"
    assert resumed >= 2, "most kills should land after the resume started"
    assert steps_at_kill == sorted(steps_at_kill) and steps_at_kill[-1] < total

    code, summary, err = run_cli(capsys, "train", "--resume", str(run))
    assert code == 0, err
    assert summary["resumed_from"] == steps_at_kill[-1] and summary["num_timesteps"] == total
    code, unkilled, err = run_cli(capsys, "train", *train_flags(tmp_path / "unkilled", total))
    assert code == 0, err
    assert summary["n_updates"] == unkilled["n_updates"] == total - 10
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    buffers = [
        load_latest_checkpoint(str(folder / "checkpoints"), env, ContrastiveTD3).replay_buffer
        for folder in (run, tmp_path / "unkilled")
    ]
    assert buffers[0].size() == buffers[1].size() == total  # as many transitions
    assert not any(name.startswith(TMP_PREFIX) for name in os.listdir(run / "checkpoints"))


def make_checkpoints(tmp_path, tiny_policy_kwargs) -> str:
    model = tiny_model(tiny_policy_kwargs)
    save_path = str(tmp_path / "checkpoints")
    model.learn(30, callback=AtomicCheckpointCallback(10, save_path, keep_last=3, run_id="run-a"))
    return save_path


@pytest.mark.parametrize("damage", ["truncated zip", "truncated buffer", "missing buffer"])
def test_resume_falls_back_past_a_damaged_checkpoint(tmp_path, tiny_policy_kwargs, damage):
    save_path = make_checkpoints(tmp_path, tiny_policy_kwargs)
    newest = read_manifest(save_path)
    path = os.path.join(save_path, newest["model" if damage == "truncated zip" else "replay_buffer"])
    if damage == "missing buffer":
        os.remove(path)
    else:
        with open(path, "r+b") as file_handler:
            file_handler.truncate(os.path.getsize(path) // 2)
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    with pytest.warns(CheckpointWarning, match=r"Damaged checkpoint.* at 30 steps.*resumed from .* at 20 steps"):
        model = load_latest_checkpoint(save_path, env, ContrastiveTD3, run_id="run-a")
    assert model.num_timesteps == 20 and model.replay_buffer.size() == 20
    if damage == "missing buffer":
        with pytest.warns(CheckpointWarning, match=r"replay_buffer_30_steps.pkl is missing"):
            load_latest_checkpoint(save_path, env, ContrastiveTD3)
    # Training on from there replaces the damaged checkpoint, and nothing of it stays named.
    callback = AtomicCheckpointCallback(10, save_path, keep_last=3, run_id="run-a")
    model.learn(10, callback=callback, reset_num_timesteps=False)
    manifest = read_manifest(save_path)
    assert [e["num_timesteps"] for e in manifest["checkpoints"]] == [10, 20, 30]
    assert load_latest_checkpoint(save_path, env, ContrastiveTD3).replay_buffer.size() == 30


def test_corrupt_manifest_is_rebuilt_from_the_records(tmp_path, tiny_policy_kwargs):
    save_path = make_checkpoints(tmp_path, tiny_policy_kwargs)
    with open(os.path.join(save_path, MANIFEST), "w") as file_handler:
        file_handler.write('{"num_timesteps": 3')
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    with pytest.warns(CheckpointWarning, match=r"checkpoint.json is corrupt .*rebuilt the list of checkpoints from the 3"):
        model = load_latest_checkpoint(save_path, env, ContrastiveTD3)
    assert model.num_timesteps == 30
    with pytest.raises(CheckpointError, match="corrupt"):
        read_manifest(save_path)
    for name in os.listdir(save_path):
        if name.endswith(".zip"):
            with open(os.path.join(save_path, name), "wb") as file_handler:
                file_handler.write(b"PK\x03\x04 half")
    with pytest.warns(CheckpointWarning), pytest.raises(CheckpointError, match=r"No checkpoint in .* loads: 30 steps"):
        load_latest_checkpoint(save_path, env, ContrastiveTD3)
    with pytest.warns(CheckpointWarning), pytest.raises(CheckpointError, match="another run"):
        load_latest_checkpoint(save_path, env, ContrastiveTD3, run_id="run-b")


def test_a_damaged_checkpoint_through_the_cli(tmp_path, capsys):
    run = tmp_path / "run"
    assert run_cli(capsys, "train", *train_flags(run, 40))[0] == 0
    newest = run / "checkpoints" / read_manifest(str(run / "checkpoints"))["model"]
    newest.write_bytes(newest.read_bytes()[:100])
    code, summary, err = run_cli(capsys, "train", "--resume", str(run), "--timesteps", "60")
    assert code == 0 and summary["resumed_from"] == 20 and summary["num_timesteps"] == 60
    assert "Damaged checkpoint" in err and "resumed from the newest complete one, at 20 steps" in err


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

    resumed = load_latest_checkpoint(save_path, gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), ContrastiveTD3)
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
        load_latest_checkpoint(str(tmp_path), None, ContrastiveTD3)
    with pytest.raises(ValueError, match="at least 1"):
        AtomicCheckpointCallback(0, str(tmp_path))
