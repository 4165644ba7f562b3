"""One live run per folder: real ``sb3-pixgoal train`` processes racing for a folder, refused while one lives, and a
Ctrl-C (SIGINT) that leaves a run ``--resume`` continues."""

import json
import os
import signal
import subprocess
import time

import pytest
from test_checkpoints import CHILD_ENV, TRAIN, manifest_steps, run_cli, train_flags

from sb3_pixgoal.training.run_lock import LOCK_FILE, RunLockedError, run_lock


def test_a_folder_has_one_holder(tmp_path):
    with run_lock(tmp_path / "run"):
        assert (tmp_path / "run" / LOCK_FILE).read_text().strip() == str(os.getpid())
        with (
            pytest.raises(RunLockedError, match=rf"is in use by a live run \(pid {os.getpid()}\)"),
            run_lock(tmp_path / "run"),
        ):
            pass
    with run_lock(tmp_path / "run"):  # released with its holder
        pass


def test_two_runs_racing_for_one_folder(tmp_path):
    run = tmp_path / "run"
    processes = [
        subprocess.Popen(
            [*TRAIN, *train_flags(run, 40, seed=seed)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=CHILD_ENV,
        )
        for seed in (0, 1)
    ]
    results = [(process.pid, *process.communicate(timeout=600), process.returncode) for process in processes]
    winners = [result for result in results if result[3] == 0]
    assert len(winners) == 1, results
    winner_pid, winner_out, _, _ = winners[0]
    _, _, loser_err, loser_code = next(result for result in results if result[3] != 0)
    # Refused in one line: by the lock while the winner runs, or as a folder that holds a run once it has ended.
    assert loser_code == 2 and len(loser_err.strip().splitlines()) == 1, loser_err
    assert f"in use by a live run (pid {winner_pid})" in loser_err or "already holds a run" in loser_err, loser_err
    summary = json.loads(winner_out.strip().splitlines()[-1])
    settings = json.loads((run / "args.json").read_text())
    assert settings["run_id"] == summary["run_id"] == json.loads((run / "summary.json").read_text())["run_id"]


def test_a_live_run_refuses_others_and_ctrl_c_leaves_it_resumable(tmp_path, capsys):
    run = tmp_path / "run"
    process = subprocess.Popen(
        [*TRAIN, *train_flags(run, 4000)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=CHILD_ENV
    )
    deadline = time.monotonic() + 300
    while manifest_steps(run) < 20:
        assert process.poll() is None and time.monotonic() < deadline, process.stderr.read()
        time.sleep(0.05)
    # a new run, a resume and an overwrite: each refused by the lock first, naming the live run
    for argv in (train_flags(run, 40, seed=1), ["--resume", str(run)], [*train_flags(run, 40, seed=1), "--overwrite"]):
        code, _, err = run_cli(capsys, "train", *argv)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert f"{run} is in use by a live run (pid {process.pid})" in err
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == (
        f"sb3-pixgoal train: interrupted: continue the run with `sb3-pixgoal train --resume {run}`"
    )
    at = manifest_steps(run)
    code, summary, err = run_cli(capsys, "train", "--resume", str(run), "--timesteps", str(at + 20))
    assert code == 0, err
    assert summary["resumed_from"] == at and summary["num_timesteps"] == at + 20
