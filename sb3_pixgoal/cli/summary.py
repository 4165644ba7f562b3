"""``sb3-pixgoal summary``: the result of each group of runs, the mean and the IQM over seeds with 95% intervals (with
fewer than 5 seeds, the seeds' range)."""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sb3_pixgoal.cli.common import add_runs_arguments, check_output_file
from sb3_pixgoal.cli.statistics import (
    BOOTSTRAP_REPS,
    aggregate_with_intervals,
    check_poolable,
    final_score,
    finite_metric,
)
from sb3_pixgoal.diagnostics.saturation import COLLAPSE_DOCS, is_collapsed
from sb3_pixgoal.training.run_logs import EVALUATION_METRICS, find_runs, read_evaluations, run_env


def scored_evaluations(run: Path, args: argparse.Namespace) -> list[dict]:
    """
    :param run: A run folder.
    :param args: Parsed arguments with ``eval_file`` and ``until``.
    :return: What the run is scored on, read once: its evaluations (``evaluations.jsonl``) up to ``--until`` updates,
        or the one in its ``--eval-file``.
    :raises ValueError: If ``--until`` is given with ``--eval-file`` (a file scores one model).
    """
    if args.eval_file is None:
        evaluations = read_evaluations(run)
        return evaluations if args.until is None else [e for e in evaluations if e["n_updates"] <= args.until]
    if args.until is not None:
        raise ValueError("--until cuts a run's evaluations.jsonl; an --eval-file scores one model: drop one of them.")
    path = run / args.eval_file
    if not path.is_file():
        raise FileNotFoundError(f"No file {path}: write it with `sb3-pixgoal eval MODEL --output {path}`.")
    return [json.loads(path.read_text())]


def scored_file(run: Path, args: argparse.Namespace) -> str:
    """
    :param run: A run folder.
    :param args: Parsed arguments with ``eval_file``.
    :return: The file its score comes from: its ``evaluations.jsonl``, or its ``--eval-file``.
    """
    return str(run / (args.eval_file or "evaluations.jsonl"))


def run_score(run: Path, evaluations: list[dict], args: argparse.Namespace) -> float:
    """
    :param run: A run folder.
    :param evaluations: The run's :func:`scored_evaluations`.
    :param args: Parsed arguments with ``metric``, ``last`` and ``eval_file``.
    :return: The run's score: the mean of its last ``--last`` evaluations, or the metric in its ``--eval-file``.
    :raises ValueError: If one of them holds a NaN (:func:`~sb3_pixgoal.cli.statistics.finite_metric`).
    """
    if args.eval_file is None:
        return final_score(evaluations, args.metric, args.last, scored_file(run, args))
    return finite_metric(evaluations[0], args.metric, scored_file(run, args))


def run_identity(run: Path, evaluations: list[dict], args: argparse.Namespace) -> tuple[str | None, str | None]:
    """
    :param run: A run folder.
    :param evaluations: The run's :func:`scored_evaluations`.
    :param args: Parsed arguments with ``eval_file``.
    :return: What runs pooled as seeds must share: the env (the ``--eval-file``'s, else the run's ``args.json``'s)
        and the evaluation set its score comes from (``eval_pairs``); None for what they do not record.
    """
    env = evaluations[0].get("env") if args.eval_file is not None else None
    return env or run_env(run), evaluations[-1].get("eval_pairs") if evaluations else None


#: ``--metric`` -> the key of its value per goal in an evaluation, for the metrics that have one.
BY_GOAL = {"success_rate": "success_by_goal", "success_any": "success_any_by_goal"}


def run_success_by_goal(evaluations: list[dict], args: argparse.Namespace) -> tuple[str, list[float]] | None:
    """
    :param evaluations: The run's :func:`scored_evaluations`.
    :param args: Parsed arguments with ``metric``, ``last`` and ``eval_file``.
    :return: The hash of the evaluation set (``eval_pairs``) and the run's ``--metric`` per goal of the env's fixed
        goals (the ``benchmark`` protocol): the mean of its last ``--last`` evaluations' :data:`BY_GOAL` value, or
        that of its ``--eval-file``; None for another protocol or metric, or evaluations that predate the key.
    """
    scored = evaluations[-args.last :] if args.eval_file is None else evaluations
    key = BY_GOAL.get(args.metric)
    if key is None or not all(evaluation.get("protocol") == "benchmark" and key in evaluation for evaluation in scored):
        return None
    return scored[-1]["eval_pairs"], np.mean([evaluation[key] for evaluation in scored], axis=0).tolist()


def run_actions(evaluations: list[dict], args: argparse.Namespace) -> tuple[float, float] | None:
    """
    :param evaluations: The run's :func:`scored_evaluations`.
    :param args: Parsed arguments with ``last`` and ``eval_file``.
    :return: The mean ``action_saturation`` and ``action_spread`` of the evaluations its score comes from, or None
        where they predate them.
    """
    scored = evaluations[-args.last :] if args.eval_file is None else evaluations
    keys = ("action_saturation", "action_spread")
    if not all(key in evaluation for evaluation in scored for key in keys):
        return None
    saturation, spread = (float(np.mean([evaluation[key] for evaluation in scored])) for key in keys)
    return saturation, spread


def run_experience(run: Path, evaluations: list[dict], args: argparse.Namespace) -> tuple[int | None, int | None]:
    """
    :param run: A run folder.
    :param evaluations: The run's :func:`scored_evaluations`.
    :param args: Parsed arguments with ``eval_file``.
    :return: The agent steps (env steps) and gradient updates of its last logged evaluation, as the run trained to;
        None for a count the run's evaluations do not log.
    """
    last = (evaluations if args.eval_file is None else read_evaluations(run))[-1]
    return last.get("timesteps"), last.get("n_updates")


def summary(args: argparse.Namespace) -> dict:
    """
    Score each run, then aggregate each group over its runs (seeds) with rliable: the mean and the interquartile
    mean, each with its 95% stratified-bootstrap interval; with fewer than 5 runs, which such a bootstrap only brackets
    by their lowest and highest, their ``range`` instead.

    :param args: Parsed command-line arguments.
    :return: Per group: its runs and their scores, ``n_runs``, ``mean``, ``iqm``, and ``mean_ci`` and ``iqm_ci`` (5 or
        more runs) or ``range`` (fewer); and,
        for ``success_rate`` (``success_any``) of runs scored on an env's fixed goals, ``success_by_goal``
        (``success_any_by_goal``), the mean over runs of each goal's success at the final step (at any step).
        ``collapsed_runs`` lists the runs whose actor gave one constant action at the bounds in those evaluations
        (:func:`~sb3_pixgoal.diagnostics.saturation.is_collapsed`: a dead seed), each also named in a warning on stderr.
        ``agent_steps`` and ``updates`` give, per run, how far it trained (:func:`run_experience`).
    """
    if args.last < 1:
        raise ValueError(f"--last must be >= 1, got {args.last}.")
    if args.reps < 1:
        raise ValueError(f"--reps must be >= 1, got {args.reps}.")
    if args.output:
        check_output_file(args.output)
    source = f"{args.eval_file}" if args.eval_file else f"mean of the last {args.last} evaluations"
    groups = {}
    for label, runs in find_runs(args.runs, args.labels).items():
        evaluations = [scored_evaluations(run, args) for run in runs]
        identities = [run_identity(run, e, args) for run, e in zip(runs, evaluations, strict=True)]
        named = [str(run) if args.eval_file is None else scored_file(run, args) for run in runs]
        check_poolable(label, named, *zip(*identities, strict=True))
        scores = [run_score(run, e, args) for run, e in zip(runs, evaluations, strict=True)]
        collapsed = []
        for run, run_evaluations in zip(runs, evaluations, strict=True):
            actions = run_actions(run_evaluations, args)
            if actions is not None and is_collapsed(*actions):
                collapsed.append(str(run))
                print(
                    f"sb3-pixgoal summary: warning: {run}: the actor gave one constant action (spread {actions[1]:.1%}) "
                    f"with {actions[0]:.0%} of its components at the bounds ({source}): a collapsed actor, see "
                    f"{COLLAPSE_DOCS}.",
                    file=sys.stderr,
                )
        experience = [run_experience(run, e, args) for run, e in zip(runs, evaluations, strict=True)]
        groups[label] = dict(
            runs=[str(run) for run in runs],
            scores=scores,
            agent_steps=[steps for steps, _ in experience],
            updates=[updates for _, updates in experience],
            **aggregate_with_intervals(scores, reps=args.reps, seed=args.seed),
            collapsed_runs=collapsed,
        )
        per_goal = [entry for entry in (run_success_by_goal(e, args) for e in evaluations) if entry is not None]
        if per_goal and len(per_goal) == len(runs):
            if len({digest for digest, _ in per_goal}) > 1:
                raise ValueError(
                    f"The runs of group {label!r} were scored on different evaluation sets (eval_pairs): group the "
                    "runs of one env and one set with --labels."
                )
            groups[label][BY_GOAL[args.metric]] = np.mean([goals for _, goals in per_goal], axis=0).tolist()
    result = dict(metric=args.metric, score=source, groups=groups)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(json.dumps(result, indent=2))
    return result


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``summary``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    parser = commands.add_parser(
        "summary",
        help="The mean and IQM over seeds of each group of runs, with 95%% bootstrap intervals (rliable) from 5 or "
        "more seeds, else the seeds' range.",
        description="Score each run by the mean of its last --last evaluations (or by an --eval-file that "
        "`sb3-pixgoal eval` wrote in it), then aggregate each group over its runs with rliable.",
    )
    add_runs_arguments(parser)
    parser.add_argument("--metric", default="success_rate", choices=EVALUATION_METRICS, help="The metric scored.")
    parser.add_argument("--last", type=int, default=3, help="A run's score is the mean of its last this many evaluations.")
    parser.add_argument(
        "--eval-file", default=None, help="Score each run by this JSON in its folder instead (e.g. test.json from eval)."
    )
    parser.add_argument(
        "--until",
        type=int,
        default=None,
        help="Score each run on its evaluations up to this many gradient updates, so that runs of different lengths "
        "compare at equal updates.",
    )
    parser.add_argument("--reps", type=int, default=BOOTSTRAP_REPS, help="Bootstrap replications.")
    parser.add_argument("--seed", type=int, default=0, help="Seed of the bootstrap.")
    parser.add_argument("--output", default="", help="Also write the summary to this JSON file.")
    parser.set_defaults(func=summary)
