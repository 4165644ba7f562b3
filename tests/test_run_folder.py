"""A run folder that cannot be lost: finished runs resume to their missing outputs, every file is whole (or its old
self) after a failed write, a torn log line is left out, and ``--overwrite`` deletes only what a run wrote."""

import json
import os
import resource
import shutil
import signal
from pathlib import Path

import pytest
from test_checkpoints import run_cli, train_flags

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.cli import build_parser, main
from sb3_pixgoal.training.checkpoints import TMP_PREFIX, atomic_write
from sb3_pixgoal.training.run_lock import LOCK_FILE
from sb3_pixgoal.training.run_logs import read_jsonl

UMASK = 0o027


def flags(run: Path, timesteps: int = 20, seed: int = 0) -> list[str]:
    return [*train_flags(run, timesteps, seed), "--checkpoint-freq", "10", "--eval-freq", "10", "--eval-episodes", "1"]


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Each file's mtime and size, but the lock's (every start writes its pid there)."""
    files = [path for path in folder.rglob("*") if path.name != LOCK_FILE]
    return {str(path.relative_to(folder)): (path.stat().st_mtime_ns, path.stat().st_size) for path in files}


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 20-step run (checkpoints and evaluations every 10 steps), written under umask 0o027."""
    run = tmp_path_factory.mktemp("finished") / "run"
    previous = os.umask(UMASK)
    try:
        main(["train", *flags(run)])
    finally:
        os.umask(previous)
    return run


@pytest.fixture
def run(finished: Path, tmp_path: Path) -> Path:
    """A copy of the finished run, to damage."""
    return Path(shutil.copytree(finished, tmp_path / "run"))


def test_files_are_written_with_the_umask(finished: Path) -> None:
    files = [path for path in finished.rglob("*") if path.is_file()]
    assert {"args.json", "model.zip", "summary.json", "rl_model_20_steps.zip", "checkpoint.json"} <= {p.name for p in files}
    assert {path.name: path.stat().st_mode & 0o777 for path in files} == {path.name: 0o666 & ~UMASK for path in files}


def test_a_run_leaves_none_of_its_files_open(tmp_path: Path) -> None:
    # Its logger's files (progress.csv, ...) are closed as the run ends, not whenever the model is collected.
    run = tmp_path / "run"
    main(["train", *flags(run, timesteps=10)])
    open_files = [os.path.realpath(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd")]
    assert [path for path in open_files if path.startswith(str(run.resolve()))] == []


def test_resuming_a_finished_run_says_so_and_writes_nothing(run: Path, capsys: pytest.CaptureFixture) -> None:
    before = snapshot(run)
    code, summary, err = run_cli(capsys, "train", "--resume", str(run))
    assert code == 0, err
    assert err.strip().splitlines() == [
        f"The run in {run} is finished (20 env steps): nothing to do; extend it with "
        f"`sb3-pixgoal train --resume {run} --timesteps N`"
    ]
    assert summary == json.loads((run / "summary.json").read_text()) and snapshot(run) == before


def test_resuming_a_finished_run_writes_the_outputs_it_lacks(run: Path, capsys: pytest.CaptureFixture) -> None:
    # What a full disk during the final save left before that save was atomic: a cut model.zip, and nothing after it.
    (run / "model.zip").write_bytes((run / "model.zip").read_bytes()[:1000])
    for name in ("best_model.zip", "rollouts.png", "summary.json"):
        (run / name).unlink()
    code, summary, err = run_cli(capsys, "train", "--resume", str(run))
    assert code == 0, err
    assert err.strip().splitlines() == [
        f"The run in {run} is finished (20 env steps): writing its missing model.zip, best_model.zip, rollouts.png, "
        f"summary.json; extend it with `sb3-pixgoal train --resume {run} --timesteps N`"
    ]
    assert ContrastiveTD3.load(run / "model.zip", device="cpu").num_timesteps == summary["num_timesteps"] == 20
    final = read_jsonl(run / "evaluations.jsonl")[-1]
    assert final["timesteps"] == 20 and summary["success_rate"] == final["success_rate"]
    assert (run / "best_model.zip").is_file() and (run / "rollouts.png").stat().st_size > 0
    assert json.loads((run / "summary.json").read_text()) == summary


def test_a_finished_run_without_checkpoints_is_finished_too(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    assert run_cli(capsys, "train", *train_flags(run, 12), "--checkpoint-freq", "0")[0] == 0
    code, summary, err = run_cli(capsys, "train", "--resume", str(run))
    assert code == 0 and f"The run in {run} is finished (12 env steps): nothing to do" in err, err
    assert summary["num_timesteps"] == 12 and summary["resumed_from"] is None  # the summary of the run itself


def test_a_torn_evaluation_line_is_left_out_when_resuming(run: Path, capsys: pytest.CaptureFixture) -> None:
    with open(run / "evaluations.jsonl", "a") as file_handler:
        file_handler.write('{"success_rate": 0.5, "timest')  # a kill mid-append
    code, summary, err = run_cli(capsys, "train", "--resume", str(run), "--timesteps", "30")
    assert code == 0, err
    path = run / "evaluations.jsonl"
    assert f"sb3-pixgoal train: warning: {path}: its last line was cut off (line 4" in err
    # Each length's last step is evaluated twice: before its update, then as the final model.
    assert [e["timesteps"] for e in read_jsonl(path)] == [10, 20, 20, 30, 30] and summary["num_timesteps"] == 30
    assert path.read_text().endswith("}\n")


def test_overwrite_deletes_only_what_the_run_wrote(run: Path, capsys: pytest.CaptureFixture) -> None:
    (run / "notes.txt").write_text("mine")
    (run / "checkpoints" / "my_model.pt").write_text("mine too")
    code, summary, err = run_cli(capsys, "train", *flags(run, 10, seed=1), "--overwrite")
    assert code == 0, err
    assert json.loads((run / "args.json").read_text())["seed"] == 1 and summary["num_timesteps"] == 10
    assert (run / "notes.txt").read_text() == "mine" and (run / "checkpoints" / "my_model.pt").read_text() == "mine too"
    assert not (run / "checkpoints" / "rl_model_20_steps.zip").exists()  # the old run's


def test_a_refused_start_leaves_the_folder_as_it_was(run: Path, capsys: pytest.CaptureFixture) -> None:
    before = snapshot(run)
    code, _, err = run_cli(capsys, "train", *flags(run, 10, seed=1), "--overwrite", "--log-formats", "csv,bogus")
    assert code == 2 and snapshot(run) == before
    assert len(err.strip().splitlines()) == 1 and "Unknown --log-formats 'bogus'" in err


def test_a_failed_write_names_the_file_and_keeps_the_old_one(run: Path) -> None:
    model, old = ContrastiveTD3.load(run / "model.zip", device="cpu"), (run / "model.zip").read_bytes()
    # A real write error from the OS: files may not grow past 64 KiB (the model is larger), as on a full disk.
    limits, handler = resource.getrlimit(resource.RLIMIT_FSIZE), signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, limits[1]))
    try:
        with pytest.raises(OSError, match=rf"Could not write {run / 'model.zip'}: File too large") as error:
            atomic_write(str(run / "model.zip"), model.save)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, limits)
        signal.signal(signal.SIGXFSZ, handler)
    assert error.value.errno is not None
    assert (run / "model.zip").read_bytes() == old and not any(name.startswith(TMP_PREFIX) for name in os.listdir(run))


def test_counts_may_be_written_with_an_exponent() -> None:
    assert build_parser().parse_args(["train", "--timesteps", "1e3"]).timesteps == 1000  # as the YAML's 2e4


def test_ctrl_c_during_a_write_stays_a_ctrl_c(tmp_path: Path) -> None:
    # torch's zip writer, interrupted mid-save, raises its own error on closing: the run must still see the Ctrl-C
    # (its one-line "continue the run with ..." message), and the file keep its old content.
    path = tmp_path / "model.zip"
    path.write_bytes(b"old")

    def interrupted_save(tmp: str) -> None:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 31666 vs 31636") from None

    with pytest.raises(KeyboardInterrupt):
        atomic_write(str(path), interrupted_save)
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["model.zip"]
