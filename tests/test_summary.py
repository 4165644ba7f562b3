"""``sb3-pixgoal summary`` and the rliable statistics behind it, on synthetic logs whose answers are known."""

import json
from pathlib import Path

import numpy as np
import pytest

from sb3_pixgoal.cli import main
from sb3_pixgoal.cli.statistics import aggregate_with_intervals, final_score, mean_curve_interval


def write_run(folder: Path, success: list[float], by_goal: list[list[float]] | None = None, pairs: str = "walker") -> None:
    """Evaluations of the pairs protocol, or of the benchmark protocol (set ``pairs``) with each one's ``by_goal``."""
    folder.mkdir(parents=True)
    lines = [dict(success_rate=s, success_any=s, final_distance=1 - s, timesteps=200 * (i + 1), n_updates=100 * (i + 1))
             for i, s in enumerate(success)]  # fmt: skip
    for line, goals in zip(lines, by_goal or [], strict=False):
        line.update(protocol="benchmark", success_by_goal=goals, eval_pairs=pairs)
        line.update(success_any_by_goal=[min(1.0, g + 0.5) for g in goals])  # any step: at least the final step
    (folder / "evaluations.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))


def summary(capsys: pytest.CaptureFixture, *argv: str) -> dict:
    main(["--debug", "summary", *argv])
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_scores_are_the_mean_of_the_last_evaluations() -> None:
    evaluations = [dict(success_rate=s) for s in (0.0, 0.2, 0.7, 0.8, 0.9)]
    assert final_score(evaluations) == pytest.approx(0.8)
    assert final_score(evaluations, last=1) == 0.9
    with pytest.raises(ValueError, match="last 6 evaluations, but the run has 5"):
        final_score(evaluations, last=6)


def test_mean_and_iqm_with_intervals(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # Five seeds whose last three evaluations are 0, 0.5, 0.6, 0.7 and 1 (earlier ones differ).
    for seed, score in enumerate([0.0, 0.5, 0.6, 0.7, 1.0]):
        write_run(tmp_path / "main" / f"seed{seed}", [0.3, 0.9, score, score, score])
    result = summary(capsys, str(tmp_path / "main"), "--reps", "5000")
    group = result["groups"]["main"]
    assert group["scores"] == pytest.approx([0.0, 0.5, 0.6, 0.7, 1.0]) and group["n_runs"] == 5
    assert group["mean"] == pytest.approx(0.56) and group["iqm"] == pytest.approx(0.6)  # the middle three seeds
    assert 0.0 <= group["mean_ci"][0] < 0.56 < group["mean_ci"][1] <= 1.0
    assert 0.0 <= group["iqm_ci"][0] < 0.6 < group["iqm_ci"][1] <= 1.0
    assert result["score"] == "mean of the last 3 evaluations"
    # How far each run trained: agent steps and gradient updates, apart (2 agent steps per update here).
    assert group["agent_steps"] == [1000] * 5 and group["updates"] == [500] * 5
    # Scored by a file that `eval` wrote in each run instead: three seeds at 0.9 have no spread at all.
    for seed in range(3):
        (tmp_path / "main" / f"seed{seed}" / "test.json").write_text(json.dumps(dict(success_rate=0.9)))
    runs = [str(tmp_path / "main" / f"seed{k}") for k in range(3)]
    tested = summary(capsys, *runs, "--eval-file", "test.json", "--reps", "2000")
    # Three seeds: a bootstrap over them would only return their min and max, so they get their range, named so.
    assert tested["groups"]["main"]["range"] == pytest.approx([0.9, 0.9]) and "mean_ci" not in tested["groups"]["main"]
    with pytest.raises(FileNotFoundError, match=r"test\.json"):
        summary(capsys, str(tmp_path / "main"), "--eval-file", "test.json")


def test_success_by_goal_of_the_benchmark_protocol(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # Two seeds on three fixed goals; seed 1 learns goal 2 only in its last evaluation.
    by_goal = {0: [[1, 0, 0], [1, 0.5, 0], [1, 0.5, 0], [1, 1, 0]], 1: [[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 1]]}
    for seed, evaluations in by_goal.items():
        write_run(tmp_path / "pose" / f"seed{seed}", [float(np.mean(goals)) for goals in evaluations], evaluations)
    group = summary(capsys, str(tmp_path / "pose"), "--reps", "1000")["groups"]["pose"]
    # Seed 0's last three: [1, 2/3, 0]; seed 1's: [2/3, 0, 1/3].
    assert group["success_by_goal"] == pytest.approx([5 / 6, 1 / 3, 1 / 6])
    assert group["mean"] == pytest.approx(np.mean([5 / 6, 1 / 3, 1 / 6]))
    any_step = summary(capsys, str(tmp_path / "pose"), "--metric", "success_any", "--reps", "1000")["groups"]["pose"]
    assert any_step["success_any_by_goal"] == pytest.approx([11 / 12, 3 / 4, 7 / 12]) and "success_by_goal" not in any_step
    # Goals of two sets (two envs) are not averaged.
    write_run(tmp_path / "pose" / "seed2", [0.0, 0.0, 0.0], [[0, 0, 0]] * 3, pairs="quadruped")
    with pytest.raises(ValueError, match="different evaluation sets"):
        summary(capsys, str(tmp_path / "pose"))
    # The pairs protocol has no fixed goals, so no success per goal.
    write_run(tmp_path / "pairs" / "seed0", [0.1, 0.2, 0.3])
    assert "success_by_goal" not in summary(capsys, str(tmp_path / "pairs"))["groups"]["pairs"]


def test_interval_of_the_mean_matches_the_normal_approximation() -> None:
    scores = [0.0] * 20 + [1.0] * 20  # mean 0.5, standard error sqrt(0.25 / 40)
    result = aggregate_with_intervals(scores, reps=5000)
    half_width = 1.96 * np.sqrt(0.25 / 40)
    assert result["mean"] == 0.5
    assert result["mean_ci"] == pytest.approx([0.5 - half_width, 0.5 + half_width], abs=0.02)
    low, high = mean_curve_interval(np.array([[0.0, 0.2, 1.0], [0.0, 0.6, 1.0]]), reps=2000)
    assert low.tolist() == pytest.approx([0.0, 0.2, 1.0]) and high.tolist() == pytest.approx([0.0, 0.6, 1.0])


def test_fewer_than_five_seeds_get_their_range_not_an_interval(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    for seed, score in enumerate([0.2, 0.5, 0.9]):
        write_run(tmp_path / "three" / f"seed{seed}", [score] * 3)
    group = summary(capsys, str(tmp_path / "three"), "--reps", "100")["groups"]["three"]
    assert group["range"] == pytest.approx([0.2, 0.9]) and group["mean"] == pytest.approx(1.6 / 3)
    assert "mean_ci" not in group and "iqm_ci" not in group
    assert "mean_ci" in aggregate_with_intervals([0.2, 0.5, 0.9, 0.4, 0.6], reps=100)
    from matplotlib.axes import Axes

    titles: list[str] = []
    set_title = Axes.set_title
    monkeypatch.setattr(Axes, "set_title", lambda ax, title, *a, **k: titles.append(title) or set_title(ax, title, *a, **k))
    main(["plot", str(tmp_path / "three"), "--output", str(tmp_path / "three.png")])
    write_run(tmp_path / "one" / "seed0", [0.1, 0.2, 0.3])
    main(["plot", str(tmp_path / "one"), "--output", str(tmp_path / "one.png")])
    assert titles[0] == "range (min-max) over seeds" and titles[-1] == "one run: no band"


def test_plot_draws_the_interval_band(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    for seed, curve in enumerate([[0.0, 0.4, 0.8], [0.0, 0.6, 1.0], [0.2, 0.5, 0.9]]):
        write_run(tmp_path / "runs" / f"seed{seed}", curve)
    main(["plot", str(tmp_path / "runs"), "--output", str(tmp_path / "curves.png")])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["groups"]["runs"]["final_mean"] == pytest.approx(0.9)
    assert (tmp_path / "curves.png").stat().st_size > 10_000


def test_summary_and_plot_leave_out_a_torn_last_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_run(tmp_path / "runs" / "seed0", [0.2, 0.4, 0.6])
    path = tmp_path / "runs" / "seed0" / "evaluations.jsonl"
    with open(path, "a") as file_handler:
        file_handler.write('{"success_rate": 1.0, "succ')  # a kill or a full disk mid-append
    for command in (
        ["summary", str(tmp_path / "runs"), "--reps", "50"],
        ["plot", str(path.parent), "--output", str(tmp_path / "c.png")],
    ):
        main(command)
        captured = capsys.readouterr()
        (line,) = captured.err.strip().splitlines()
        assert line.startswith(f"sb3-pixgoal {command[0]}: warning: {path}: its last line was cut off (line 4: ")
        assert line.endswith("): left out")
    assert json.loads(captured.out.strip().splitlines()[-1])["groups"]["runs"]["final_mean"] == pytest.approx(0.6)
    path.write_text('{"success_rate": 1.0, "succ\n' + path.read_text())
    with pytest.raises(SystemExit):
        main(["summary", str(tmp_path / "runs")])
    assert capsys.readouterr().err.startswith(f"sb3-pixgoal summary: error: {path}, line 1, is damaged")


def test_until_scores_runs_at_equal_updates(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_run(tmp_path / "long" / "seed0", [0.1, 0.2, 0.3, 0.4, 0.9, 1.0])  # updates 100 ... 600
    group = summary(capsys, str(tmp_path / "long"), "--until", "400", "--reps", "50")["groups"]["long"]
    assert group["scores"] == pytest.approx([0.3]) and group["updates"] == [400]
    with pytest.raises(ValueError, match="A score is the mean of the last 3 evaluations, but the run has 2"):
        summary(capsys, str(tmp_path / "long"), "--until", "250")
    with pytest.raises(ValueError, match="--until"):
        summary(capsys, str(tmp_path / "long"), "--until", "400", "--eval-file", "test.json")
