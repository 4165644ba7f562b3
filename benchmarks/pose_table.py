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
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pixgoal.cli.summary import BY_GOAL, run_success_by_goal, scored_evaluations
from sb3_pixgoal.envs.pose import QUADRUPED_GOAL_NAMES, WALKER_GOAL_NAMES
from sb3_pixgoal.training.run_logs import find_runs

GOAL_NAMES = {"PixelGoalWalkerPose-v0": WALKER_GOAL_NAMES, "PixelGoalQuadrupedPose-v0": QUADRUPED_GOAL_NAMES}
#: Column suffix -> the metric whose value per goal it shows (:data:`~sb3_pixgoal.cli.summary.BY_GOAL`).
KINDS = {"final": "success_rate", "any": "success_any"}
SCORE_RUN = "score the final policy with sb3-pixgoal eval MODEL --env ENV_ID --protocol benchmark --eval-set test"
SCORE_REFERENCE = "run experiments/reference_policies.py ENV_ID --protocol benchmark --output FILE"


def by_goal(evaluation: dict[str, Any], env_id: str, where: str, fix: str) -> dict[str, Any]:
    """
    :param evaluation: One evaluation of a policy.
    :param env_id: The env it must be of.
    :param where: What to name in an error.
    :param fix: The command that writes a usable evaluation.
    :return: Its evaluation set (``eval_pairs``), ``final`` and ``any``: its success per goal at the final step and at
        any step, and ``final_distance`` per goal where it has it.
    :raises ValueError: If it is not an evaluation of ``env_id`` on the benchmark's goals with both figures per goal.
    """
    if evaluation.get("env", env_id) != env_id:
        raise ValueError(f"{where} evaluates {evaluation['env']}, not {env_id}: give the evaluations of one env.")
    result: dict[str, Any] = {}
    for kind, metric in KINDS.items():
        scored = run_success_by_goal([evaluation], argparse.Namespace(metric=metric, last=1, eval_file=where))
        if scored is None or "eval_pairs" not in evaluation or len(scored[1]) != len(GOAL_NAMES[env_id]):
            raise ValueError(
                f"{where} is not an evaluation on the {len(GOAL_NAMES[env_id])} goals of {env_id} with eval_pairs and "
                f"{' and '.join(BY_GOAL[metric] for metric in KINDS.values())}: {fix}."
            )
        result["eval_pairs"], result[kind] = scored
    if "final_distance_by_goal" in evaluation:
        result["final_distance"] = evaluation["final_distance_by_goal"]
    return result


def mean_over_seeds(seeds: list[dict[str, Any]]) -> dict[str, Any]:
    """
    :param seeds: The :func:`by_goal` of each seed of a group.
    :return: The mean over the seeds of each per-goal figure (``final_distance`` where every seed has it), and the
        means over the goals, ``final_mean`` and ``any_mean``.
    """
    keys = [*KINDS, *(["final_distance"] if all("final_distance" in seed for seed in seeds) else [])]
    means = {key: np.mean([seed[key] for seed in seeds], axis=0).tolist() for key in keys}
    return dict(means, **{f"{kind}_mean": float(np.mean(means[kind])) for kind in KINDS})


def pose_table(args: argparse.Namespace) -> dict[str, Any]:
    """
    :param args: Parsed arguments.
    :return: Column -> ``final`` and ``any`` per goal and their means (``final_mean``, ``any_mean``), and
        ``final_distance`` per goal where the evaluations give it; the goals' names, the evaluation set
        (``eval_pairs``) and the markdown table (``markdown``).
    :raises ValueError: If an evaluation is missing, of another env or set, or not on the benchmark's goals.
    :raises FileNotFoundError: If a run folder or the reference file is missing.
    """
    names = GOAL_NAMES[args.env]
    groups = find_runs(args.runs, args.labels)
    scoring = argparse.Namespace(eval_file=args.eval_file, until=None)  # each run's --eval-file, whole
    seeds = {
        label: [by_goal(scored_evaluations(run, scoring)[0], args.env, str(run / args.eval_file), SCORE_RUN) for run in runs]
        for label, runs in groups.items()
    }
    if args.reference:
        reference = json.loads(Path(args.reference).read_text())
        for policy, label in (("zero", "never acts"), ("random", "uniformly random")):
            evaluation = dict(
                reference.get(policy, {}), **{k: reference[k] for k in ("env", "protocol", "eval_pairs") if k in reference}
            )
            seeds[label] = [by_goal(evaluation, args.env, f"{args.reference}'s {policy!r}", SCORE_REFERENCE)]
    digests = sorted({seed["eval_pairs"] for group in seeds.values() for seed in group})
    if len(digests) > 1:
        raise ValueError(
            f"The evaluations were run on {len(digests)} different sets of starts and goals (eval_pairs {digests}): "
            "score every policy with the same --eval-set and --n-starts."
        )
    columns = {
        label: dict(mean_over_seeds(group), runs=list(map(str, groups.get(label, [])))) for label, group in seeds.items()
    }
    # LEXA publishes its mean alone (Mendonca et al., 2021), so its column is empty per goal.
    lexa = [] if args.lexa is None else [f"**{args.lexa:.2f}**"]
    header = ["goal", "pose", *(f"{label}, {kind}" for label in columns for kind in KINDS), *(["LEXA, final"] * len(lexa))]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for k, name in enumerate(names):
        cells = [f"{column[kind][k]:.2f}" for column in columns.values() for kind in KINDS] + [""] * len(lexa)
        lines.append("| " + " | ".join([str(k), name, *cells]) + " |")
    means = [f"**{column[f'{kind}_mean']:.2f}**" for column in columns.values() for kind in KINDS]
    lines.append("| " + " | ".join(["mean", "", *means, *lexa]) + " |")
    return dict(env=args.env, goals=list(names), eval_pairs=digests[0] if digests else None, lexa=args.lexa,
                columns=columns, markdown="\n".join(lines))  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].strip())
    parser.add_argument("env", choices=list(GOAL_NAMES), help="The pose env.")
    parser.add_argument("runs", nargs="+", help="Run folders, or folders of runs (one group each).")
    parser.add_argument("--labels", nargs="+", default=None, help="One group label per path.")
    parser.add_argument("--eval-file", default="test.json", help="The evaluation in each run folder.")
    parser.add_argument("--reference", default="", help="experiments/reference_policies.py's output on the same set.")
    parser.add_argument("--lexa", type=float, default=None, help="LEXA's published success (walker 0.73, quadruped 0.56).")
    args = parser.parse_args(argv)
    try:
        result = pose_table(args)
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))
    print(result["markdown"])
    print(json.dumps({key: value for key, value in result.items() if key != "markdown"}))


if __name__ == "__main__":
    main()
