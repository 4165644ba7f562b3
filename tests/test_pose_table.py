"""``benchmarks/pose_table.py``: the per-goal table of the pose envs, on evaluations whose answers are known."""

import json
from pathlib import Path

import pytest

from benchmarks.pose_table import main

GOALS = 12


def evaluation(final: list[float], any_step: list[float], pairs: str = "test-starts") -> dict:
    return dict(protocol="benchmark", eval_pairs=pairs, success_by_goal=final, success_any_by_goal=any_step)


def write(path: Path, content: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(content))
    if path.name == "test.json":
        (path.parent / "evaluations.jsonl").write_text("{}\n")  # a run folder


def table(capsys: pytest.CaptureFixture, *argv: str) -> tuple[list[str], dict]:
    main(["PixelGoalWalkerPose-v0", *argv])
    lines = capsys.readouterr().out.strip().splitlines()
    return lines[:-1], json.loads(lines[-1])


def test_goals_seeds_references_and_lexa(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # Seed 0 copies goal 1 from every start, seed 1 from half; both pass through goal 0 without ending there.
    write(tmp_path / "runs" / "encoder" / "seed0" / "test.json", evaluation([0, 1] + [0] * 10, [1, 1] + [0] * 10))
    write(tmp_path / "runs" / "encoder" / "seed1" / "test.json", evaluation([0, 0.5] + [0] * 10, [1, 0.5] + [0] * 10))
    for seed, distance in enumerate((1.0, 2.0)):  # where the episodes end, where the evaluations say
        path = tmp_path / "runs" / "encoder" / f"seed{seed}" / "test.json"
        path.write_text(json.dumps(dict(json.loads(path.read_text()), final_distance_by_goal=[distance] * GOALS)))
    reference = dict(protocol="benchmark", eval_pairs="test-starts")
    reference.update(zero=evaluation([0, 0.2] + [0] * 10, [0, 0.3] + [0] * 10), random=evaluation([0] * 12, [0.1] * 12))
    write(tmp_path / "walker.json", reference)
    lines, result = table(capsys, str(tmp_path / "runs" / "encoder"), "--reference", str(tmp_path / "walker.json"),
                          "--lexa", "0.73")  # fmt: skip
    encoder = result["columns"]["encoder"]
    assert encoder["final"][:2] == [0, 0.75] and encoder["any"][:2] == [1, 0.75]
    assert encoder["final_mean"] == pytest.approx(0.75 / GOALS) and len(encoder["runs"]) == 2
    assert encoder["final_distance"] == [1.5] * GOALS and "final_distance" not in result["columns"]["never acts"]
    assert result["columns"]["never acts"]["any"][1] == 0.3
    assert result["columns"]["uniformly random"]["any_mean"] == pytest.approx(0.1)
    assert result["goals"][1] == "lie front" and result["eval_pairs"] == "test-starts" and len(result["goals"]) == GOALS
    assert lines[0].startswith("| goal | pose | encoder, final | encoder, any | never acts, final |")
    assert lines[0].endswith("| LEXA, final |") and len(lines) == 2 + GOALS + 1
    assert lines[3] == "| 1 | lie front | 0.75 | 0.75 | 0.20 | 0.30 | 0.00 | 0.10 |  |"
    assert lines[-1].startswith("| mean |  | **0.06** | **0.15** |") and lines[-1].endswith("| **0.73** |")


def test_without_references(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write(tmp_path / "runs" / "a" / "seed0" / "test.json", evaluation([1] + [0] * 11, [1] * 12))
    lines, result = table(capsys, str(tmp_path / "runs" / "a"))
    assert list(result["columns"]) == ["a"] and result["lexa"] is None
    assert lines[0] == "| goal | pose | a, final | a, any |" and lines[-1] == "| mean |  | **0.08** | **1.00** |"


def refused(capsys: pytest.CaptureFixture, *argv: str) -> str:
    """:return: The one line of the error of ``pose_table.py argv``."""
    with pytest.raises(SystemExit) as exit_info:
        main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and "Traceback" not in "".join(err)
    return err[-1]


def test_refuses_evaluations_it_cannot_compare(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    walker = "PixelGoalWalkerPose-v0"
    write(tmp_path / "a" / "seed0" / "test.json", evaluation([0] * 12, [0] * 12))
    write(tmp_path / "b" / "seed0" / "test.json", evaluation([0] * 12, [0] * 12, pairs="dev-starts"))
    assert "2 different sets of starts and goals" in refused(capsys, walker, str(tmp_path / "a"), str(tmp_path / "b"))
    write(tmp_path / "c" / "seed0" / "test.json", dict(evaluation([0] * 12, [0] * 12), protocol="pairs"))
    assert "not an evaluation on the 12 goals of" in refused(capsys, walker, str(tmp_path / "c"))
    write(tmp_path / "d" / "seed0" / "test.json", dict(evaluation([0] * 12, [0] * 12), env="PixelGoalQuadrupedPose-v0"))
    assert "evaluates PixelGoalQuadrupedPose-v0, not PixelGoalWalkerPose-v0" in refused(capsys, walker, str(tmp_path / "d"))
    write(tmp_path / "e" / "seed0" / "test.json", evaluation([0] * 11, [0] * 11))  # another env's goal count
    assert "not an evaluation on the 12 goals" in refused(capsys, walker, str(tmp_path / "e"))
    message = refused(capsys, walker, str(tmp_path / "a"), "--eval-file", "final.json")
    assert "final.json" in message and "sb3-pixgoal eval" in message
    assert "No evaluations.jsonl" in refused(capsys, walker, str(tmp_path / "nothing"))
    assert "missing.json" in refused(capsys, walker, str(tmp_path / "a"), "--reference", str(tmp_path / "missing.json"))
    write(tmp_path / "ref.json", dict(protocol="benchmark", eval_pairs="test-starts"))  # no policies in it
    assert "reference_policies.py" in refused(capsys, walker, str(tmp_path / "a"), "--reference", str(tmp_path / "ref.json"))
    assert "invalid choice" in refused(capsys, "PixelGoalReacher-v0", str(tmp_path / "a"))
