import json

import pytest

from sb3_pixgoal.common.run_logs import read_evaluations, wall_clock_seconds


def _write_evaluations(path, n_updates):
    path.write_text("".join(json.dumps(dict(n_updates=n, success_rate=n / 10)) + "\n" for n in n_updates))


def test_a_resumed_run_replaces_the_evaluations_it_repeats(tmp_path):
    # killed after logging 3 (checkpoint at 2), resumed: 3 and 4 follow; the final evaluation is one update later
    _write_evaluations(tmp_path / "evaluations.jsonl", [1, 2, 3, 3, 4, 5])
    assert [e["n_updates"] for e in read_evaluations(tmp_path)] == [1, 2, 3, 4, 5]
    _write_evaluations(tmp_path / "evaluations.jsonl", [1, 2, 3, 2, 3])  # resumed from before its last checkpoint
    evaluations = read_evaluations(tmp_path / "evaluations.jsonl")
    assert [e["n_updates"] for e in evaluations] == [1, 2, 3]


def test_wall_clock_adds_up_resumed_segments(tmp_path):
    rows = ["time/time_elapsed,train/n_updates", "10,1", "20,2", "5,3", "7,4", ",5"]
    (tmp_path / "progress.csv").write_text("\n".join(rows) + "\n")
    assert wall_clock_seconds(tmp_path) == pytest.approx(27.0)
    (tmp_path / "progress.csv").write_text("train/n_updates\n1\n")
    assert wall_clock_seconds(tmp_path / "progress.csv") is None
