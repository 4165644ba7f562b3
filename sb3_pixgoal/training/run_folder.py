"""A run folder's files: what a run writes there, whether a folder holds a run, the checks and clean-up of a new
run's folder (``--overwrite``), and the check that keeps other outputs off a run's files."""

import contextlib
import json
import os
from pathlib import Path

from sb3_pixgoal.training.checkpoints import MANIFEST, TMP_PREFIX
from sb3_pixgoal.training.run_lock import LOCK_FILE

#: What a training run writes into its output folder (of ``checkpoints/``, ``--overwrite`` deletes the checkpoints'
#: files alone). The run lock, ``run.lock``, is not among them: it outlives every run.
RUN_FILES = (
    "args.json", "checkpoints", "model.zip", "best_model.zip", "progress.csv", "evaluations.jsonl", "summary.json",
    "rollouts.png", "log.txt", "progress.json",
)  # fmt: skip
TENSORBOARD_PREFIX = "events.out.tfevents."


def run_files(folder: Path) -> list[str]:
    """
    :param folder: An output folder.
    :return: The names in it that a training run writes (none: the folder holds no run), files that a kill left half
        written (``.tmp-*``) included.
    """
    if not folder.is_dir():
        return []
    return sorted(
        name for name in os.listdir(folder) if name in RUN_FILES or name.startswith((TENSORBOARD_PREFIX, TMP_PREFIX))
    )


def is_run_folder(folder: Path) -> bool:
    """
    :param folder: An output folder.
    :return: Whether it holds a run of ``sb3-pixgoal train``: its ``args.json`` is a run record, with a ``run_id``.
    """
    try:
        settings = json.loads((folder / "args.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(settings, dict) and isinstance(settings.get("run_id"), str)


def check_output_folder(folder: Path, overwrite: bool) -> None:
    """
    :param folder: The ``--output`` of a new run.
    :param overwrite: Whether ``--overwrite`` was given.
    :raises FileExistsError: If the folder holds a run and ``overwrite`` is False, or holds names that a run writes
        but no run (files that ``--overwrite`` must not delete).
    """
    found = run_files(folder)
    if not found:
        return
    if not is_run_folder(folder):
        raise FileExistsError(
            f"{folder} holds {', '.join(found)} but no sb3-pixgoal run (no args.json with a run_id), so even "
            "--overwrite leaves it alone: give another --output, or move those files away."
        )
    if not overwrite:
        raise FileExistsError(
            f"{folder} already holds a run ({', '.join(found)}): continue it with "
            f"`sb3-pixgoal train --resume {folder}`, or pass --overwrite to replace it."
        )


def remove_run_files(folder: Path) -> None:
    """
    Delete what a run wrote in its folder (``--overwrite``, or a start that failed), and nothing else: in
    ``checkpoints/``, only the checkpoints' files; a folder is deleted only once it is empty. ``args.json`` goes
    last, so that a kill midway leaves a folder that still holds a run, which ``--overwrite`` clears again.

    :param folder: A run folder (see :func:`is_run_folder`).
    """
    for name in sorted(run_files(folder), key=lambda name: name == "args.json"):
        path = folder / name
        if name == "checkpoints" and path.is_dir():
            for file in path.iterdir():
                if file.is_file() and (file.name == MANIFEST or file.name.startswith(("rl_model_", TMP_PREFIX))):
                    file.unlink()
            with contextlib.suppress(OSError):  # not empty: it holds files no run wrote
                path.rmdir()
        elif not path.is_dir():
            path.unlink()


def check_not_run_file(path: str | Path, flag: str = "--output") -> None:
    """
    Keep an output off the files of a run: its record, model, checkpoints, lock and logs are never replaced by
    another command's output.

    :param path: The file an output would be written to.
    :param flag: The flag that gave it.
    :raises ValueError: If ``path`` is a file that a run writes in a run folder, or lies in a run's ``checkpoints/``.
    """
    path = Path(path)
    run_folder = path.parent.parent if path.parent.name == "checkpoints" else path.parent
    name = path.name
    written = name in RUN_FILES or name == LOCK_FILE or name.startswith(("progress.", TENSORBOARD_PREFIX, TMP_PREFIX))
    holds_run = is_run_folder(run_folder) or os.path.lexists(run_folder / LOCK_FILE)  # a run of any launcher
    if holds_run and (written or run_folder != path.parent):
        raise ValueError(
            f"{flag} {path} is a file of the run in {run_folder}, which it would replace: give another path, "
            f"e.g. {run_folder / 'eval.json'}."
        )
