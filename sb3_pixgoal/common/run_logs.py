"""Reading back a run folder's logs: ``evaluations.jsonl`` (one line per evaluation) and SB3's ``progress.csv``."""

import csv
import json
from itertools import pairwise
from pathlib import Path


def read_evaluations(path: str | Path) -> list[dict]:
    """
    Evaluations of a run, as the run that finished saw them.

    A run killed after its last checkpoint and resumed repeats the evaluations it had logged past that checkpoint;
    the repeat replaces them, so each number of gradient updates appears once.

    :param path: ``evaluations.jsonl``, or the run folder holding it.
    :return: The evaluations, in order of gradient updates (``n_updates``).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "evaluations.jsonl"
    evaluations: list[dict] = []
    for line in path.read_text().splitlines():
        if line.strip():
            metrics = json.loads(line)
            evaluations = [e for e in evaluations if e["n_updates"] < metrics["n_updates"]] + [metrics]
    return evaluations


def wall_clock_seconds(path: str | Path) -> float | None:
    """
    Wall-clock time a run has spent, summed over its resumed segments (SB3's ``time/time_elapsed`` restarts at
    every resume).

    :param path: ``progress.csv``, or the run folder holding it.
    :return: Seconds, or None if the file has no ``time/time_elapsed``.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "progress.csv"
    with open(path) as file_handler:
        times = [float(row["time/time_elapsed"]) for row in csv.DictReader(file_handler) if row.get("time/time_elapsed")]
    if not times:
        return None
    return sum(previous for previous, current in pairwise(times) if current < previous) + times[-1]
