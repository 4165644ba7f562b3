"""Probes of the ways a run's data was lost: an output written over an input or a run file, ``--overwrite`` killed
midway, a lock written through a symbolic link, log rows dropped by a resume, a final score of an earlier model, a
failed start that blocks its retry, and ``benchmarks/reproduce.py`` writing into a folder a live run holds."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_checkpoints import CHILD_ENV, run_cli, train_flags

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.training.run_folder import run_files
from sb3_pixgoal.training.run_lock import LOCK_FILE, run_lock
from sb3_pixgoal.training.run_logs import read_evaluations, read_jsonl

# A child `sb3-pixgoal` that SIGKILLs itself right after it deletes the file named by argv[1] ("*": the first one) in
# the folder argv[2].
KILLED_AFTER_UNLINK = """
import os, signal, sys
target, folder, real_unlink = sys.argv.pop(1), os.path.abspath(sys.argv.pop(1)), os.unlink
def unlink(path, *args, **kwargs):
    real_unlink(path, *args, **kwargs)
    inside = os.path.abspath(path).startswith(folder + os.sep)
    if inside and target in ("*", os.path.basename(str(path))):
        os.kill(os.getpid(), signal.SIGKILL)
os.unlink = unlink
from sb3_pixgoal.cli import main
main(sys.argv[1:])
"""


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 20-step run with checkpoints every 10 steps."""
    run = tmp_path_factory.mktemp("finished") / "run"
    assert run_cli_plain("train", *train_flags(run, 20), "--checkpoint-freq", "10") == 0
    return run


def run_cli_plain(*argv: str) -> int:
    """Run ``sb3-pixgoal`` in-process, its output discarded by pytest's capture: its exit status."""
    from sb3_pixgoal.cli import main

    try:
        main(list(argv))
    except SystemExit as error:
        return int(error.code)
    return 0


@pytest.fixture
def run(finished: Path, tmp_path: Path) -> Path:
    """A copy of the finished run, to damage."""
    return Path(shutil.copytree(finished, tmp_path / "run"))


def contents(folder: Path) -> dict[str, bytes]:
    return {str(path.relative_to(folder)): path.read_bytes() for path in sorted(folder.rglob("*")) if path.is_file()}


@pytest.mark.parametrize(
    "name",
    ["model.zip", "args.json", "run.lock", "evaluations.jsonl", "progress.csv", "summary.json", "checkpoints/checkpoint.json"],
)
def test_an_output_never_replaces_a_run_file(run: Path, name: str, capsys: pytest.CaptureFixture) -> None:
    before = contents(run)
    argv = ["eval", str(run / "model.zip"), "--env", "PixelGoalPointMass-v0", "--n-pairs", "2", "--no-progress"]
    code, _, err = run_cli(capsys, *argv, "--output", str(run / name))
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    expected = "is the file this command reads" if name == "model.zip" else f"is a file of the run in {run}"
    assert expected in err and contents(run) == before


def test_an_output_never_replaces_its_input(run: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    model = Path(shutil.copy(run / "model.zip", tmp_path / "m.zip"))  # outside any run folder
    before = model.read_bytes()
    code, _, err = run_cli(capsys, "eval", str(model), "--env", "PixelGoalPointMass-v0", "--output", str(model))
    assert code == 2 and f"--output {model} is the file this command reads" in err and model.read_bytes() == before
    code, _, err = run_cli(capsys, "eval", str(model), "--env", "PixelGoalPointMass-v0", "--n-pairs", "2", "--no-progress",
                           "--output", str(run / "eval.json"))  # fmt: skip
    assert code == 0, err  # a file of its own in a run folder is fine
    assert json.loads((run / "eval.json").read_text())["model"] == str(model)


@pytest.mark.parametrize("killed_after", ["*", "args.json"])
def test_a_kill_during_overwrite_never_strands_a_run(run: Path, killed_after: str, capsys: pytest.CaptureFixture) -> None:
    command = [sys.executable, "-c", KILLED_AFTER_UNLINK, killed_after, str(run), "train", *train_flags(run, 20, seed=1)]
    process = subprocess.run([*command, "--overwrite"], env=CHILD_ENV, capture_output=True, text=True, timeout=600)
    assert process.returncode == -9, process.stderr[-3000:]
    if killed_after == "*":  # midway: the record goes last, so the folder still holds the run, and --overwrite goes on
        assert (run / "args.json").is_file() and len(run_files(run)) > 1
        code, summary, err = run_cli(capsys, "train", *train_flags(run, 20, seed=1), "--overwrite")
    else:  # after the record: nothing of the old run is left, and a new run starts without --overwrite
        assert run_files(run) == []
        code, summary, err = run_cli(capsys, "train", *train_flags(run, 20, seed=1))
    assert code == 0, err
    assert summary["num_timesteps"] == 20 and json.loads((run / "args.json").read_text())["seed"] == 1


def test_a_symlinked_lock_is_refused_and_never_written_through(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    target = tmp_path / "notes.txt"
    target.write_text("mine")
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / LOCK_FILE).symlink_to(target)
    for argv in (train_flags(folder, 12), ["--resume", str(folder)]):
        code, _, err = run_cli(capsys, "train", *argv)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert f"{folder / LOCK_FILE} is a symbolic link" in err or "holds no run" in err, err
    assert target.read_text() == "mine" and sorted(p.name for p in folder.iterdir()) == [LOCK_FILE]
    with pytest.raises(FileExistsError, match="is a symbolic link"), run_lock(folder):
        pass
    assert target.read_text() == "mine"


def test_a_resume_keeps_the_rows_of_every_log_format(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    flags = [*train_flags(run, 30), "--checkpoint-freq", "10", "--log-formats", "csv,json,log"]
    assert run_cli(capsys, "train", *flags)[0] == 0
    before = {name: (run / name).read_text() for name in ("progress.csv", "progress.json", "log.txt")}
    with open(run / "progress.json", "a") as file_handler:
        file_handler.write('{"time/total_timesteps": 3')  # a row a kill cut off mid-write
    code, summary, err = run_cli(capsys, "train", "--resume", str(run), "--timesteps", "60")
    assert code == 0 and summary["num_timesteps"] == 60, err
    for name, text in before.items():
        after = (run / name).read_text()
        assert after.startswith(text) and len(after) > len(text), name
    rows = read_jsonl(run / "progress.json")
    steps = [row["time/total_timesteps"] for row in rows if "time/total_timesteps" in row]
    assert steps == sorted(steps) and steps[0] <= 30 and steps[-1] == 60  # the torn row dropped, nothing else


def test_the_final_score_is_the_final_models(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # One round of 20 updates per 20 steps: the evaluation at step 40 runs before that step's updates.
    run = tmp_path / "run"
    flags = [*train_flags(run, 40), "--eval-freq", "40", "--train-freq", "20", "--gradient-steps", "20"]
    code, summary, err = run_cli(capsys, "train", *flags)
    assert code == 0, err
    final = read_evaluations(run)[-1]
    assert summary["n_updates"] == final["n_updates"] == 40 and final["timesteps"] == 40
    assert summary["success_rate"] == final["success_rate"] and summary["final_distance"] == final["final_distance"]
    assert [e["n_updates"] for e in read_jsonl(run / "evaluations.jsonl")] == [20, 40]  # the last one, of the final model


def test_a_failed_start_is_removed_so_that_it_can_be_retried(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    def fail(self: ContrastiveTD3, *args: object, **kwargs: object) -> None:
        raise ValueError("the first update failed")

    run, kept = tmp_path / "run", tmp_path / "kept"
    with monkeypatch.context() as patch:
        patch.setattr(ContrastiveTD3, "train", fail)
        code, _, err = run_cli(capsys, "train", *train_flags(run, 30))  # fails before its first checkpoint (20)
        assert code == 2 and "the first update failed" in err
        assert run_files(run) == []  # nothing to resume from: the start is removed, its record last
        # Once a checkpoint is written (at 10 steps, before the first update), the run is kept for --resume.
        code, _, err = run_cli(capsys, "train", *train_flags(kept, 30), "--checkpoint-freq", "10")
        assert code == 2 and (kept / "args.json").is_file()
    code, summary, err = run_cli(capsys, "train", *train_flags(run, 30))
    assert code == 0 and summary["num_timesteps"] == 30, err
    code, summary, err = run_cli(capsys, "train", "--resume", str(kept))
    assert code == 0 and summary["resumed_from"] == 10 and summary["num_timesteps"] == 30, err


def test_reproduce_refuses_a_folder_held_by_a_live_run(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from benchmarks.reproduce import main

    folder = tmp_path / "main-point_mass" / "seed0"
    with run_lock(folder):
        with pytest.raises(SystemExit) as exit_info:
            main(["main-point_mass", "--output", str(tmp_path), "--updates", "1"])
        err = capsys.readouterr().err
    assert exit_info.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"reproduce.py: error: {folder} is in use by a live run") and "Traceback" not in err
    assert sorted(path.name for path in folder.iterdir()) == [LOCK_FILE]  # nothing written
