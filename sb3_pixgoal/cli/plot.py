"""``sb3-pixgoal plot``: learning curves (mean and spread over seeds) from run folders' ``evaluations.jsonl``."""

import argparse
from pathlib import Path

import numpy as np

from sb3_pixgoal.cli.common import add_runs_arguments
from sb3_pixgoal.cli.statistics import MIN_RUNS_FOR_INTERVAL, check_poolable, finite_metric, mean_curve_interval
from sb3_pixgoal.training.run_logs import EVALUATION_METRICS, default_label, find_runs, read_evaluations, run_env

X_AXES = (("n_updates", "gradient updates"), ("timesteps", "env steps"))
#: ``--band`` choices and their titles.
BANDS = {
    "ci": "95% bootstrap interval of the mean",
    "minmax": "range (min-max) over seeds",
    "std": "mean ± std over seeds",
    "none": "one run: no band",
}


def group_metrics(paths: list[str], labels: list[str] | None, metrics: list[str]) -> dict[str, str]:
    """
    :param paths: The run paths of :func:`find_runs`.
    :param labels: Their labels, or None.
    :param metrics: One metric for every path, or one per path.
    :return: Group label -> the metric its curve shows.
    """
    if len(metrics) not in (1, len(paths)):
        raise ValueError(f"Got {len(metrics)} --metric for {len(paths)} run paths; give one, or one per path.")
    chosen: dict[str, str] = {}
    for i, path in enumerate(paths):
        label = default_label(Path(path)) if labels is None else labels[i]
        metric = metrics[0] if len(metrics) == 1 else metrics[i]
        if chosen.setdefault(label, metric) != metric:
            raise ValueError(f"Group {label!r} would mix {chosen[label]} and {metric}; give its paths one --metric.")
    return chosen


def aggregate(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, ...]:
    """
    Summarise seeds on the union of their evaluation points, each seed interpolated there. A point past a seed's last
    evaluation is summarised over the seeds that reach it, and ``count`` says how many. Seeds evaluated on the same
    schedule, or a single seed, are thus shown at their exact evaluations.

    :param curves: ``(x, y)`` per seed, ``x`` increasing.
    :return: ``grid, mean, std, min, max, count`` and ``values``, each seed's curve on the grid (NaN past its end).
    """
    start = max(x[0] for x, _ in curves)
    grid = np.unique(np.concatenate([x for x, _ in curves]))
    grid = grid[grid >= start]
    values = np.stack([np.where(grid <= x[-1], np.interp(grid, x, y), np.nan) for x, y in curves])
    count = np.isfinite(values).sum(0)
    return grid, np.nanmean(values, 0), np.nanstd(values, 0), np.nanmin(values, 0), np.nanmax(values, 0), count, values


def mean_interval(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    :param values: Each seed's curve on a common grid, ``(n_seeds, n_points)``, NaN past a seed's last evaluation.
    :return: The 95% stratified-bootstrap interval of the mean at each point, over the seeds that reach it.
    """
    low, high = np.empty(values.shape[1]), np.empty(values.shape[1])
    full = np.isfinite(values).all(axis=0)
    if full.any():  # the points every seed reaches, in one bootstrap
        low[full], high[full] = mean_curve_interval(values[:, full])
    for k in np.flatnonzero(~full):
        low[k : k + 1], high[k : k + 1] = mean_curve_interval(values[np.isfinite(values[:, k]), k : k + 1])
    return low, high


def plot(args: argparse.Namespace) -> dict:
    """
    Plot ``--metric`` against gradient updates and against env steps, one line (mean) and band per group; with one
    metric per path, the same runs can appear twice (say a target-actor run's two actors).

    :param args: Parsed command-line arguments.
    :return: Per group: runs, metric, the final and best mean of the metric over every seed (up to the shortest
        seed's last update, ``all_seeds_until_updates``); the reference lines drawn (``references``, name -> value);
        and the file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = find_runs(args.runs, args.labels)
    metrics = group_metrics(args.runs, args.labels, [args.metric] if isinstance(args.metric, str) else args.metric)
    fig, axes = plt.subplots(1, len(X_AXES), figsize=(6 * len(X_AXES), 4), constrained_layout=True)
    summary: dict = dict(output=str(args.output), groups={}, references=dict(args.reference))
    drawn: set[str] = set()  # the bands drawn: a 95% interval needs 5 seeds, and one seed has no band
    for label, runs in groups.items():
        logged = [(run, evals) for run in runs if (evals := read_evaluations(run))]
        if not logged:
            raise ValueError(f"Every evaluations.jsonl of group {label!r} is empty.")
        # Seeds of one experiment only: one env, one evaluation set (a NaN is refused below, as summary does).
        envs, pairs = [run_env(run) for run, _ in logged], [evals[-1].get("eval_pairs") for _, evals in logged]
        check_poolable(label, [str(run) for run, _ in logged], envs, pairs)
        evaluations = [evals for _, evals in logged]
        sources = [str(run / "evaluations.jsonl") for run, _ in logged]
        for ax, (x_key, x_label) in zip(axes, X_AXES, strict=True):
            curves = [
                (
                    np.array([e[x_key] for e in evals], float),
                    np.array([finite_metric(e, metrics[label], source) for e in evals], float),
                )
                for evals, source in zip(evaluations, sources, strict=True)
            ]
            grid, mean, std, low, high, count, values = aggregate(curves)
            band = args.band if args.band != "ci" or len(curves) >= MIN_RUNS_FOR_INTERVAL else "minmax"
            drawn.add(band if len(curves) > 1 else "none")
            lower, upper = {"minmax": (low, high), "std": (mean - std, mean + std)}.get(band) or mean_interval(values)
            full = count == len(curves)
            if not full.any():
                raise ValueError(
                    f"The seeds of group {label!r} share no {x_key} range (one ends before another starts); "
                    "plot them as separate groups with --labels."
                )
            last_full = int(np.flatnonzero(full)[-1])
            (line,) = ax.plot(
                grid[full], mean[full], label=f"{label} (n={len(curves)})", marker="o" if full.sum() == 1 else None
            )
            if len(curves) > 1:
                ax.fill_between(grid[full], lower[full], upper[full], color=line.get_color(), alpha=0.2)
            if not full.all():  # past the shortest seed: the longer seeds alone, dashed
                tail = slice(last_full, None)
                ax.plot(grid[tail], mean[tail], color=line.get_color(), linestyle="--", label=f"{label} (fewer seeds)")
                ax.fill_between(grid[tail], lower[tail], upper[tail], color=line.get_color(), alpha=0.08)
            ax.set_xlabel(x_label)
            if x_key == "n_updates":  # over every seed, so groups compare like with like; the dashed tail is left out
                summary["groups"][label] = dict(
                    runs=[str(run) for run in runs],
                    metric=metrics[label],
                    final_mean=float(mean[last_full]),
                    best_mean=float(mean[full].max()),
                    all_seeds_until_updates=int(grid[last_full]),
                )
            ax.set_ylabel(" / ".join(dict.fromkeys(metrics.values())).replace("_", " "))
    band = "; ".join(BANDS[name] for name in ("ci", "minmax", "std", "none") if name in drawn)
    for ax in axes:
        for name, value in args.reference:
            ax.axhline(value, color="gray", linestyle=":", label=f"{name} ({value:g})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{args.title + ': ' if args.title else ''}{band}")
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=100)
    plt.close(fig)
    return summary


def reference_argument(text: str) -> tuple[str, float]:
    """
    :param text: ``NAME=VALUE``, e.g. ``LEXA=0.73``.
    :return: The name and the value of a reference line.
    """
    name, _, value = text.rpartition("=")
    if name:
        try:
            return name, float(value)
        except ValueError:
            pass
    raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE with a number for VALUE (e.g. LEXA=0.73)")


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``plot``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    parser = commands.add_parser(
        "plot",
        help="Learning curves over seeds from run folders' evaluations.jsonl (PNG).",
        description="Plot an evaluation metric against gradient updates and env steps: mean and spread over seeds, "
        "one curve per group. Runs are grouped by --labels (one per path) or by their parent folder's name.",
    )
    add_runs_arguments(parser)
    parser.add_argument(
        "--metric",
        nargs="+",
        default=["success_rate"],
        choices=EVALUATION_METRICS,
        help="y axis, one for every path or one per path; online_actor_success_rate: the online actor of a run "
        "acting with its target actor.",
    )
    parser.add_argument(
        "--band",
        default="ci",
        choices=[name for name in BANDS if name != "none"],
        help="Band around the mean over seeds: its 95%% stratified-bootstrap interval (rliable; a group of fewer than 5 "
        "seeds gets its range instead, and one seed no band), min-max, or std.",
    )
    parser.add_argument(
        "--reference",
        nargs="+",
        default=[],
        type=reference_argument,
        metavar="NAME=VALUE",
        help="Horizontal lines at published figures, e.g. LEXA=0.73.",
    )
    parser.add_argument("--title", default="", help="Title prefix.")
    parser.add_argument("--output", default="curves.png", help="Output PNG.")
    parser.set_defaults(func=plot)
