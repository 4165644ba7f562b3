"""A run folder's logs: ``evaluations.jsonl`` (one line per evaluation, appended so that a kill can only cut off its
last line) and SB3's logger files (``progress.csv``, ``progress.json``, ``log.txt``), appended to across the segments
of a resumed run, and reading them back."""

import csv
import json
import os
import sys
import warnings
from itertools import pairwise
from pathlib import Path
from typing import BinaryIO

from stable_baselines3.common.logger import (
    CSVOutputFormat,
    HumanOutputFormat,
    JSONOutputFormat,
    KVWriter,
    Logger,
    make_output_format,
)


def _run_file(path: str | Path, name: str) -> Path:
    """:return: ``path`` itself, or the file ``name`` inside it if ``path`` is a run folder."""
    path = Path(path)
    return path / name if path.is_dir() else path


def default_label(path: Path) -> str:
    """:return: The group of a run folder (its parent's name), or of a folder of runs (its own name)."""
    return path.resolve().parent.name if (path / "evaluations.jsonl").is_file() else path.resolve().name


def find_runs(paths: list[str], labels: list[str] | None) -> dict[str, list[Path]]:
    """
    Group run folders: by ``labels`` (one per path) if given, else by the parent folder's name. A path without
    ``evaluations.jsonl`` stands for all runs below it, grouped under its own name (``runs/cosine/seed*`` ->
    ``cosine``).

    :param paths: Run folders, or folders of runs.
    :param labels: One group label per path, or None.
    :return: Group label -> run folders, in order of first appearance.
    """
    if labels is not None and len(labels) != len(paths):
        raise ValueError(f"Got {len(labels)} --labels for {len(paths)} run paths; give one label per path.")
    groups: dict[str, list[Path]] = {}
    for i, name in enumerate(paths):
        path = Path(name)
        if (path / "evaluations.jsonl").is_file():
            runs = [path]
        else:
            runs = sorted(file.parent for file in path.rglob("evaluations.jsonl"))
        label = default_label(path)
        if not runs:
            raise FileNotFoundError(f"No evaluations.jsonl in or below {path}; pass folders written with log_path=.")
        groups.setdefault(labels[i] if labels is not None else label, []).extend(runs)
    return groups


def run_env(run: Path) -> str | None:
    """
    :param run: A run folder.
    :return: The env id its ``args.json`` records (``sb3-pixgoal train``'s ``--env``), or None where it has none.
    """
    path = run / "args.json"
    try:
        settings = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):  # another program's args.json says nothing of the env
        return None
    env = settings.get("env") if isinstance(settings, dict) else None
    return env if isinstance(env, str) else None


#: Metrics of an ``evaluations.jsonl`` line: the deployed policy's, and the online actor's of a model that predicts
#: with its target actor (``online_actor`` in the line).
EVALUATION_METRICS = ("success_rate", "success_any", "final_distance", "online_actor_success_rate")


def evaluation_metric(evaluation: dict, metric: str) -> float:
    """
    :param evaluation: One line of ``evaluations.jsonl``.
    :param metric: A name of :data:`EVALUATION_METRICS`.
    :return: Its value in that line.
    """
    if metric == "online_actor_success_rate":
        if "online_actor" not in evaluation:
            raise ValueError(
                f"The evaluation at {evaluation.get('n_updates')} updates has no online_actor: only runs of a model "
                "with predict_with_target_actor=True score their online actor too."
            )
        return evaluation["online_actor"]["success_rate"]
    return evaluation[metric]


def read_evaluations(path: str | Path) -> list[dict]:
    """
    Evaluations of a run, as the run that finished saw them.

    A run killed after its last checkpoint and resumed repeats the evaluations it had logged past that checkpoint;
    the repeat replaces them. Two evaluations may follow the same update (before the first one, or at several agent
    steps per update) and one agent step may hold two (the last periodic one, then the closing one after the
    step's update), so they are ordered by gradient updates, then agent steps.

    :param path: ``evaluations.jsonl``, or the run folder holding it.
    :return: The evaluations, in order of gradient updates (``n_updates``), then agent steps (``timesteps``).
    :raises ValueError: If a line has no ``n_updates``, naming the file and the line.
    """
    path = _run_file(path, "evaluations.jsonl")
    evaluations: list[dict] = []
    for number, metrics in numbered_jsonl(path):
        if not isinstance(metrics.get("n_updates"), int | float):  # the order of a run's evaluations
            raise ValueError(
                f"{path}, line {number}, has no n_updates (a whole number of gradient updates): restore the file, or "
                "delete that line."
            )
        order = (metrics["n_updates"], metrics.get("timesteps", 0))  # .get: a log written by hand may count updates only
        evaluations = [e for e in evaluations if (e["n_updates"], e.get("timesteps", 0)) < order] + [metrics]
    return evaluations


class TornLineWarning(UserWarning):
    """The last line of an append-only log was cut off (a kill or a full disk mid-write) and is left out."""


def read_jsonl(path: str | Path) -> list[dict]:
    """
    Read an append-only JSON-lines log. A kill or a full disk mid-append can only cut its last line short
    (:func:`append_jsonl`): that line is left out, with a :class:`TornLineWarning` that names the file.

    :param path: The log.
    :return: One dict per complete line.
    :raises ValueError: If any other line is damaged, naming the file and the line.
    """
    return [record for _, record in numbered_jsonl(path)]


def numbered_jsonl(path: str | Path) -> list[tuple[int, dict]]:
    """
    :param path: An append-only JSON-lines log.
    :return: :func:`read_jsonl`'s records, each with the number of its line in the file.
    :raises ValueError: As :func:`read_jsonl`.
    """
    text = Path(path).read_text(errors="replace")
    lines = text.split("\n")
    records = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            if number == len(lines):  # no newline after it: an append cut short
                warnings.warn(f"{path}: its last line was cut off (line {number}: {error}): left out", TornLineWarning)
                continue
            raise ValueError(f"{path}, line {number}, is damaged ({error}): restore the file, or delete that line.") from error
        if not isinstance(record, dict):
            raise ValueError(f"{path}, line {number}, is not a JSON object: restore the file, or delete that line.")
        records.append((number, record))
    return records


def _end_last_line(file_handler: BinaryIO) -> None:
    # A last line without its newline: end it if it is whole, drop it if it was cut off (as read_jsonl reads it).
    file_handler.seek(0)
    text = file_handler.read()
    if not text or text.endswith(b"\n"):
        return
    start = text.rfind(b"\n") + 1
    try:
        json.loads(text[start:])
    except ValueError:
        file_handler.truncate(start)
    else:
        file_handler.write(b"\n")


def append_jsonl(path: str | Path, record: dict) -> None:
    """
    Append one line to a JSON-lines log so that a kill or a full disk can at worst cut off that line: the line is
    written with one ``write`` to the end of the file, and fsynced. A last line left without its newline is ended
    first if it is whole, and dropped if it was cut off.

    :param path: The log (created if missing).
    :param record: JSON-serialisable dict.
    """
    with open(path, "ab+") as file_handler:  # append mode: every write goes to the end, whatever was read
        _end_last_line(file_handler)
        file_handler.write((json.dumps(record) + "\n").encode())
        file_handler.flush()
        os.fsync(file_handler.fileno())


def wall_clock_seconds(path: str | Path, until_timesteps: int | None = None) -> float | None:
    """
    Wall-clock time a run has spent, summed over its resumed segments (SB3's ``time/time_elapsed`` restarts at
    every resume).

    :param path: ``progress.csv``, or the run folder holding it.
    :param until_timesteps: Count only the rows logged at or before this many env steps (None: every row).
    :return: Seconds, or None if the file has no ``time/time_elapsed`` (up to ``until_timesteps``).
    """
    path = _run_file(path, "progress.csv")
    with open(path) as file_handler:
        times = [
            float(row["time/time_elapsed"])
            for row in csv.DictReader(file_handler)
            if row.get("time/time_elapsed")
            and (until_timesteps is None or float(row.get("time/total_timesteps") or 0) <= until_timesteps)
        ]
    if not times:
        return None
    return sum(previous for previous, current in pairwise(times) if current < previous) + times[-1]


def window_means(path: str | Path, keys: list[str], window: int = 2000) -> dict[int, dict[str, float]]:
    """
    Means of ``progress.csv`` columns over windows of gradient updates, to follow the training diagnostics
    (``train/reward_precision``, ``train/critic_loss``, ...) of a run through time.

    A resumed run logs again the updates since its checkpoint; the rows it logged last are the ones kept.

    :param path: ``progress.csv``, or the run folder holding it.
    :param keys: Columns to average; a column a window never logged is left out of that window.
    :param window: Gradient updates per window.
    :return: First update of each window -> column -> mean, in order of updates.
    """
    path = _run_file(path, "progress.csv")
    with open(path) as file_handler:
        by_update = {
            int(float(row["train/n_updates"])): row for row in csv.DictReader(file_handler) if row.get("train/n_updates")
        }
    windows: dict[int, dict[str, list[float]]] = {}
    for n_updates in sorted(by_update):
        values = windows.setdefault(n_updates // window * window, {})
        for key in keys:
            if by_update[n_updates].get(key):
                values.setdefault(key, []).append(float(by_update[n_updates][key]))
    return {start: {key: sum(v) / len(v) for key, v in values.items()} for start, values in windows.items()}


class AppendingCSVOutputFormat(CSVOutputFormat):
    """
    SB3's CSV writer that continues an existing file instead of truncating it (for resumed runs).

    :param filename: The CSV file.
    """

    def __init__(self, filename: str) -> None:
        if not os.path.exists(filename) or os.path.getsize(filename) == 0:
            super().__init__(filename)
            return
        self.file = open(filename, "r+")  # closed by close(), as upstream
        text = self.file.read()
        if not text.endswith("\n"):
            # A kill mid-row leaves a partial last line: drop it.
            text = text[: text.rfind("\n") + 1]
            self.file.seek(0)
            self.file.truncate()
            self.file.write(text)
        header = text.split("\n", 1)[0]
        self.keys = header.split(",") if header else []
        self.separator, self.quotechar = ",", '"'
        self.file.seek(0, os.SEEK_END)


class AppendingJSONOutputFormat(JSONOutputFormat):
    """
    SB3's JSON-lines writer (``progress.json``) that continues an existing file, a line cut off by a kill dropped.

    :param filename: The JSON-lines file.
    """

    def __init__(self, filename: str) -> None:
        with open(filename, "ab+") as file_handler:
            _end_last_line(file_handler)
        self.file = open(filename, "a")  # closed by close(), as upstream


class AppendingHumanOutputFormat(HumanOutputFormat):
    """
    SB3's human-readable writer (``log.txt``) that continues an existing file.

    :param filename: The text file.
    """

    def __init__(self, filename: str) -> None:
        super().__init__(open(filename, "a"))
        self.own_file = True  # close() closes it, as for a file SB3 opened itself


#: SB3 logger format -> the file it writes in the run folder and the writer that appends to it.
APPENDING_FORMATS = {
    "csv": ("progress.csv", AppendingCSVOutputFormat),
    "json": ("progress.json", AppendingJSONOutputFormat),
    "log": ("log.txt", AppendingHumanOutputFormat),
}


def resume_logger(folder: str | Path, format_strings: list[str]) -> Logger:
    """
    An SB3 logger like ``configure(folder, format_strings)`` whose files are appended to, not overwritten: the rows
    of earlier segments of a run stay in ``progress.csv``, ``progress.json`` and ``log.txt`` (TensorBoard starts an
    event file of its own).

    :param folder: Log folder.
    :param format_strings: Output formats (``stdout``, ``csv``, ``log``, ``json``, ``tensorboard``).
    :return: The logger.
    """
    os.makedirs(folder, exist_ok=True)
    outputs: list[KVWriter] = []
    for name in format_strings:
        if name in APPENDING_FORMATS:
            file_name, writer = APPENDING_FORMATS[name]
            outputs.append(writer(os.path.join(folder, file_name)))
        elif name == "stdout":
            outputs.append(HumanOutputFormat(sys.stdout))
        else:
            outputs.append(make_output_format(name, str(folder)))
    return Logger(folder=str(folder), output_formats=outputs)
