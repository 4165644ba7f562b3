import json

import pytest

from sb3_pixgoal.training.run_logs import (
    TornLineWarning,
    append_jsonl,
    read_evaluations,
    wall_clock_seconds,
    window_means,
)


def _write_evaluations(path, n_updates, timesteps=None):
    """One evaluation per entry of ``n_updates``, at ``timesteps`` agent steps (by default one per update)."""
    steps = timesteps or n_updates
    lines = [dict(n_updates=n, timesteps=t, success_rate=n / 10) for n, t in zip(n_updates, steps, strict=True)]
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))


def test_a_resumed_run_replaces_the_evaluations_it_repeats(tmp_path):
    # killed after logging 3 (checkpoint at 2), resumed: 3 and 4 follow; the final evaluation is one update later
    _write_evaluations(tmp_path / "evaluations.jsonl", [1, 2, 3, 3, 4, 5])
    assert [e["n_updates"] for e in read_evaluations(tmp_path)] == [1, 2, 3, 4, 5]
    _write_evaluations(tmp_path / "evaluations.jsonl", [1, 2, 3, 2, 3])  # resumed from before its last checkpoint
    evaluations = read_evaluations(tmp_path / "evaluations.jsonl")
    assert [e["n_updates"] for e in evaluations] == [1, 2, 3]
    # Two evaluations before the first update, and at 4 agent steps per update the closing one at the last step;
    # killed after the evaluation at 12 steps (checkpoint at 8) and resumed.
    _write_evaluations(tmp_path / "evaluations.jsonl", [0, 0, 1, 0, 1, 2, 3], [4, 8, 12, 8, 12, 16, 16])
    evaluations = read_evaluations(tmp_path / "evaluations.jsonl")
    assert [(e["n_updates"], e["timesteps"]) for e in evaluations] == [(0, 4), (0, 8), (1, 12), (2, 16), (3, 16)]


def test_wall_clock_adds_up_resumed_segments(tmp_path):
    rows = ["time/time_elapsed,time/total_timesteps", "10,1", "20,2", "5,3", "7,4", ",5"]
    (tmp_path / "progress.csv").write_text("\n".join(rows) + "\n")
    assert wall_clock_seconds(tmp_path) == pytest.approx(27.0)
    assert wall_clock_seconds(tmp_path, until_timesteps=3) == pytest.approx(25.0)
    assert wall_clock_seconds(tmp_path, until_timesteps=2) == pytest.approx(20.0)
    assert wall_clock_seconds(tmp_path, until_timesteps=0) is None
    (tmp_path / "progress.csv").write_text("train/n_updates\n1\n")
    assert wall_clock_seconds(tmp_path / "progress.csv") is None


def test_window_means_keep_the_last_logged_rows_of_a_resume(tmp_path):
    # updates 1500 and 2500 are logged twice (resumed from a checkpoint at 1000): the later rows replace them
    rows = ["train/n_updates,train/reward_precision,train/contrastive_loss"]
    rows += ["500,0.5,", "1500,0.0,1.0", "2500,0.0,", "1500,0.7,", "2500,0.9,", "4100,1.0,"]
    (tmp_path / "progress.csv").write_text("\n".join(rows) + "\n")
    means = window_means(tmp_path, ["train/reward_precision", "train/contrastive_loss"])
    assert list(means) == [0, 2000, 4000]
    assert means[0] == {"train/reward_precision": pytest.approx(0.6)}
    assert means[2000] == {"train/reward_precision": pytest.approx(0.9)}
    assert means[4000]["train/reward_precision"] == pytest.approx(1.0)


def test_a_torn_last_line_is_left_out_with_a_warning_and_ended_before_the_next(tmp_path):
    path = tmp_path / "evaluations.jsonl"
    _write_evaluations(path, [1, 2])
    with open(path, "a") as file_handler:
        file_handler.write('{"n_updates": 3, "timesteps": 3, "succ')  # a kill or a full disk mid-append
    with pytest.warns(TornLineWarning, match=rf"{path}: its last line was cut off \(line 3"):
        assert [e["n_updates"] for e in read_evaluations(path)] == [1, 2]
    append_jsonl(path, dict(n_updates=3, timesteps=3, success_rate=0.3))
    assert [e["n_updates"] for e in read_evaluations(path)] == [1, 2, 3]  # no warning: the torn line went first
    assert path.read_text().count("\n") == 3


def test_a_damaged_line_elsewhere_is_an_error_naming_file_and_line(tmp_path):
    path = tmp_path / "evaluations.jsonl"
    _write_evaluations(path, [1, 2])
    path.write_text('{"n_updates": 1, "succ\n' + path.read_text())
    with pytest.raises(ValueError, match=rf"{path}, line 1, is damaged"):
        read_evaluations(path)
