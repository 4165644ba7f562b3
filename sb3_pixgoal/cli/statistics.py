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


def final_score(evaluations: Sequence[dict], metric: str = "success_rate", last: int = 3) -> float:
    """
    A run's result: the mean of its last ``last`` evaluations, so that one lucky or unlucky evaluation is not the result.

    :param evaluations: The run's evaluations, in order (:func:`~sb3_pixgoal.training.run_logs.read_evaluations`).
    :param metric: The metric (see :data:`~sb3_pixgoal.training.run_logs.EVALUATION_METRICS`).
    :param last: How many of the last evaluations.
    :return: Their mean.
    :raises ValueError: If the run has fewer evaluations.
    """
    if last < 1 or len(evaluations) < last:
        raise ValueError(f"A score is the mean of the last {last} evaluations, but the run has {len(evaluations)}.")
    return float(np.mean([evaluation_metric(e, metric) for e in evaluations[-last:]]))


def aggregate_with_intervals(
    scores: Sequence[float], reps: int = BOOTSTRAP_REPS, seed: int = 0, confidence: float = 0.95
) -> dict[str, float | list[float] | int]:
    """
    :param scores: One score per run (seed) of a task.
    :param reps: Bootstrap replications.
    :param seed: Seed of the bootstrap.
    :param confidence: Coverage of the intervals.
    :return: ``n_runs``, ``mean`` and ``iqm`` (the mean of the middle 50% of runs), and ``mean_ci`` and ``iqm_ci``,
        their ``[low, high]`` percentile-bootstrap intervals over runs.
    """
    from rliable import metrics

    matrix = np.asarray(scores, dtype=np.float64).reshape(-1, 1)  # runs x tasks, one task
    if len(matrix) == 0:
        raise ValueError("No scores to aggregate.")
    aggregate = lambda x: np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])  # noqa: E731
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
