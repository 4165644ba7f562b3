"""
The pose-copying table of docs/benchmarks.md: the success on each of the benchmark's 12 goals, at the final step and
at any step of the episode, of each group of runs (its seeds' final policies as scored by ``sb3-pixgoal eval
--protocol benchmark --eval-set test`` into ``--eval-file``, averaged over the seeds), beside a policy that never acts
and a uniformly random one on the same starts (``experiments/reference_policies.py --output FILE``), and the published
average of LEXA.

Usage: ``python benchmarks/pose_table.py ENV_ID RUNS [RUNS ...] [--labels L ...] [--eval-file test.json]
[--reference FILE] [--lexa 0.73]``; runs are grouped as by ``sb3-pixgoal summary``. Last line: one JSON object.
"""

import argparse
import json
import os
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal.training.run_logs import find_runs

#: The two success figures of an evaluation, per goal: at the final step and at any step.
BY_GOAL = {"final": "success_by_goal", "any": "success_any_by_goal"}
SCORE_RUN = "score the final policy with sb3-pixgoal eval MODEL --env ENV_ID --protocol benchmark --eval-set test"
SCORE_REFERENCE = "run experiments/reference_policies.py ENV_ID --protocol benchmark --output FILE"


def checked(protocol: str | None, metrics: dict[str, Any], where: str, fix: str) -> dict[str, Any]:
    """
    :param protocol: The evaluation's protocol.
    :param metrics: Its metrics.
    :param where: What to name in the error.
    :param fix: The command that writes a usable evaluation.
    :return: ``metrics``, checked to be of the benchmark protocol with both per-goal figures.
    """
    missing = [key for key in BY_GOAL.values() if key not in metrics]
    if protocol != "benchmark" or missing:
        raise SystemExit(
            f"{where} is not an evaluation on the benchmark's goals with {' and '.join(BY_GOAL.values())} (protocol "
            f"{protocol!r}, missing {missing}): {fix}."
        )
    return metrics


def group_by_goal(evaluations: list[dict[str, Any]]) -> dict[str, list[float]]:
    """
    :param evaluations: The evaluations of a group's runs, one per seed.
    :return: ``final`` and ``any``: the mean over seeds of each goal's success at the final step and at any step, and
        ``final_distance``, of the distance to each goal at the end of its episodes, where the evaluations give it.
    """
    means = {name: np.mean([e[key] for e in evaluations], axis=0).tolist() for name, key in BY_GOAL.items()}
    if all("final_distance_by_goal" in e for e in evaluations):
        means["final_distance"] = np.mean([e["final_distance_by_goal"] for e in evaluations], axis=0).tolist()
    return means


def pose_table(args: argparse.Namespace) -> dict[str, Any]:
    """
    :param args: Parsed arguments.
    :return: Column -> ``final`` and ``any`` per goal and their means (``final_mean``, ``any_mean``), and
        ``final_distance`` per goal where the evaluations give it; the goals' names, the evaluation set
        (``eval_pairs``) and the markdown table (``markdown``).
    """
    names = gym.make(args.env).unwrapped.benchmark_goal_names
    columns: dict[str, dict[str, Any]] = {}
    digests = set()
    for label, runs in find_runs(args.runs, args.labels).items():
        missing = [str(run / args.eval_file) for run in runs if not (run / args.eval_file).is_file()]
        if missing:
            raise SystemExit(f"No {', '.join(missing)}: {SCORE_RUN} --output RUN/{args.eval_file}.")
        evaluations = [json.loads((run / args.eval_file).read_text()) for run in runs]
        for run, evaluation in zip(runs, evaluations, strict=True):
            checked(evaluation.get("protocol"), evaluation, str(run / args.eval_file), SCORE_RUN)
        digests |= {e["eval_pairs"] for e in evaluations}
        columns[label] = dict(runs=[str(run) for run in runs], **group_by_goal(evaluations))
    if args.reference:
        reference = json.loads(Path(args.reference).read_text())
        digests.add(reference["eval_pairs"])
        for policy, label in (("zero", "never acts"), ("random", "uniformly random")):
            where = f"{args.reference}'s {policy!r}"
            columns[label] = group_by_goal([checked(reference.get("protocol"), reference[policy], where, SCORE_REFERENCE)])
    if len(digests) > 1:
        raise SystemExit(
            f"The evaluations were run on {len(digests)} different sets of starts and goals (eval_pairs {sorted(digests)}):"
            " score every policy with the same --eval-set and --n-starts."
        )
    for column in columns.values():
        column.update(final_mean=float(np.mean(column["final"])), any_mean=float(np.mean(column["any"])))
    # LEXA publishes its mean alone (Mendonca et al., 2021), so its column is empty per goal.
    lexa = [] if args.lexa is None else ["LEXA, final"]
    header = ["goal", "pose"] + [f"{label}, {kind}" for label in columns for kind in BY_GOAL] + lexa
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for k, name in enumerate(names):
        cells = [f"{column[kind][k]:.2f}" for column in columns.values() for kind in BY_GOAL] + [""] * len(lexa)
        lines.append("| " + " | ".join([str(k), name, *cells]) + " |")
    means = [f"**{column[f'{kind}_mean']:.2f}**" for column in columns.values() for kind in BY_GOAL]
    means += [f"**{args.lexa:.2f}**"] * len(lexa)
    lines.append("| " + " | ".join(["mean", "", *means]) + " |")
    return dict(env=args.env, goals=list(names), eval_pairs=digests.pop() if digests else None, lexa=args.lexa,
                columns=columns, markdown="\n".join(lines))  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].strip())
    parser.add_argument("env", help="A pose env, e.g. PixelGoalWalkerPose-v0.")
    parser.add_argument("runs", nargs="+", help="Run folders, or folders of runs (one group each).")
    parser.add_argument("--labels", nargs="+", default=None, help="One group label per path.")
    parser.add_argument("--eval-file", default="test.json", help="The evaluation in each run folder.")
    parser.add_argument("--reference", default="", help="experiments/reference_policies.py's output on the same set.")
    parser.add_argument("--lexa", type=float, default=None, help="LEXA's published success (walker 0.73, quadruped 0.56).")
    args = parser.parse_args(argv)
    result = pose_table(args)
    print(result["markdown"])
    print(json.dumps({key: value for key, value in result.items() if key != "markdown"}))


if __name__ == "__main__":
    main()
