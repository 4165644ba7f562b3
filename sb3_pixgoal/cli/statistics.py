"""Aggregate results over seeds with rliable (Agarwal et al., 2021): the mean and the interquartile mean, each with a
95% stratified-bootstrap confidence interval."""

import warnings
from collections.abc import Callable, Sequence

import numpy as np

from sb3_pixgoal.training.run_logs import evaluation_metric

#: Bootstrap replications: the bounds of a 95% interval move by about 0.001 between seeds of the bootstrap at this
#: count, and rliable's 50,000 take about five times as long.
BOOTSTRAP_REPS = 10_000


def _interval_estimates(
    values: np.ndarray, aggregate: Callable[[np.ndarray], np.ndarray], reps: int, seed: int, confidence: float
) -> tuple[np.ndarray, np.ndarray]:
    """rliable's stratified bootstrap of ``aggregate`` over the runs (rows) of ``values``: point estimates, bounds."""
    from rliable import library

    with warnings.catch_warnings():
        # rliable seeds arch's bootstrap with a RandomState, which arch deprecates; the draws are unchanged.
        warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
        points, intervals = library.get_interval_estimates(
            {"runs": values},
            aggregate,
            reps=reps,
            confidence_interval_size=confidence,
            random_state=np.random.RandomState(seed),
        )
    return points["runs"], intervals["runs"]


def finite_metric(evaluation: dict, metric: str, source: str) -> float:
    """
    An evaluation's metric, for a mean or a curve: a NaN (an evaluation of no episodes, or a log edited by hand) would
    make a mean NaN and drop a point from a curve without a word, so it is an error in ``summary`` and ``plot`` alike.

    :param evaluation: One evaluation (a line of ``evaluations.jsonl``, or an ``--eval-file``).
    :param metric: The metric (see :data:`~sb3_pixgoal.training.run_logs.EVALUATION_METRICS`).
    :param source: The file it comes from, for the message.
    :return: Its value.
    :raises ValueError: If the value is not a finite number, naming the file and the evaluation.
    """
    value = evaluation_metric(evaluation, metric)
    if isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value):
        return float(value)
    which = "the evaluation"
    if "n_updates" in evaluation:
        which += f" at {evaluation['n_updates']} updates ({evaluation.get('timesteps', '?')} steps)"
    shown = "NaN" if isinstance(value, float) and np.isnan(value) else repr(value)
    raise ValueError(
        f"{source}: {which} has {metric} {shown}, which no mean or curve can hold: evaluate that model again "
        "(`sb3-pixgoal eval`), or delete that evaluation."
    )


def check_poolable(label: str, sources: Sequence[str], envs: Sequence[str | None], pairs: Sequence[str | None]) -> None:
    """
    Refuse to aggregate runs that are not seeds of one experiment: runs of different envs, or scored on different
    evaluation sets (the ``eval_pairs`` hash of their evaluations). A run that records neither is not checked.

    :param label: The group.
    :param sources: Each run's folder or scored file, for the message.
    :param envs: Each run's env id (None where unknown).
    :param pairs: Each run's ``eval_pairs`` (None where unknown).
    :raises ValueError: Naming the group and a run of each env (or evaluation set).
    """
    for what, values, shown in (
        ("of different envs", envs, "{}"),
        ("scored on different evaluation sets", pairs, "eval_pairs {}"),
    ):
        first: dict[str, str] = {}
        for source, value in zip(sources, values, strict=True):
            if value is not None:
                first.setdefault(value, source)
        if len(first) > 1:
            runs = ", ".join(f"{source} ({shown.format(value)})" for value, source in first.items())
            raise ValueError(
                f"Group {label!r} pools runs {what}: {runs}: give the runs of each one their own label with --labels."
            )


def final_score(evaluations: Sequence[dict], metric: str = "success_rate", last: int = 3, source: str = "the run") -> float:
    """
    A run's result: the mean of its last ``last`` evaluations, so that one lucky or unlucky evaluation is not the result.

    :param evaluations: The run's evaluations, in order (:func:`~sb3_pixgoal.training.run_logs.read_evaluations`).
    :param metric: The metric (see :data:`~sb3_pixgoal.training.run_logs.EVALUATION_METRICS`).
    :param last: How many of the last evaluations.
    :param source: Where they come from (the run's ``evaluations.jsonl``), for the messages.
    :return: Their mean.
    :raises ValueError: If the run has fewer evaluations, or one of them a NaN (:func:`finite_metric`).
    """
    if last < 1 or len(evaluations) < last:
        raise ValueError(f"A score is the mean of the last {last} evaluations, but the run has {len(evaluations)}.")
    return float(np.mean([finite_metric(e, metric, source) for e in evaluations[-last:]]))


#: Runs below which a percentile bootstrap over runs returns about their min and max (rliable advises 5 or more): fewer
#: runs are given their range instead of an interval.
MIN_RUNS_FOR_INTERVAL = 5


def aggregate_with_intervals(
    scores: Sequence[float], reps: int = BOOTSTRAP_REPS, seed: int = 0, confidence: float = 0.95
) -> dict[str, float | list[float] | int]:
    """
    :param scores: One score per run (seed) of a task.
    :param reps: Bootstrap replications (``--reps``), at least 1.
    :param seed: Seed of the bootstrap.
    :param confidence: Coverage of the intervals.
    :return: ``n_runs``, ``mean`` and ``iqm`` (the mean of the middle 50% of runs), and ``mean_ci`` and ``iqm_ci``,
        their ``[low, high]`` percentile-bootstrap intervals over runs; with fewer than :data:`MIN_RUNS_FOR_INTERVAL`
        runs, ``range`` (the lowest and highest run) instead of the intervals.
    """
    from rliable import metrics

    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}.")
    matrix = np.asarray(scores, dtype=np.float64).reshape(-1, 1)  # runs x tasks, one task
    if len(matrix) == 0:
        raise ValueError("No scores to aggregate.")
    aggregate = lambda x: np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])  # noqa: E731
    if len(matrix) < MIN_RUNS_FOR_INTERVAL:
        mean, iqm = aggregate(matrix)
        return dict(n_runs=len(matrix), mean=float(mean), iqm=float(iqm), range=[float(matrix.min()), float(matrix.max())])
    (mean, iqm), ((mean_low, iqm_low), (mean_high, iqm_high)) = _interval_estimates(matrix, aggregate, reps, seed, confidence)
    return dict(
        n_runs=len(matrix),
        mean=float(mean),
        mean_ci=[float(mean_low), float(mean_high)],
        iqm=float(iqm),
        iqm_ci=[float(iqm_low), float(iqm_high)],
    )


def mean_curve_interval(
    values: np.ndarray, reps: int = 2_000, seed: int = 0, confidence: float = 0.95
) -> tuple[np.ndarray, np.ndarray]:
    """
    :param values: ``(n_runs, n_points)``: each run's curve on a common grid.
    :param reps: Bootstrap replications.
    :param seed: Seed of the bootstrap.
    :param confidence: Coverage of the band.
    :return: The lower and upper bounds of the interval of the mean over runs at each point (runs resampled
        at each point, rliable's stratified bootstrap with the points as tasks).
    """
    _, (low, high) = _interval_estimates(
        np.asarray(values, dtype=np.float64), lambda x: np.mean(x, axis=0), reps, seed, confidence
    )
    return low, high
