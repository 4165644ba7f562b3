"""
Markdown table of every run under ``runs/`` (one row per ``runs/<row>/``): seeds, gradient updates at the last
evaluation, final, last-3-evaluation mean and best eval success rate (mean over seeds), updates to first reach 90%
and wall-clock time (summed over resumed segments); the JSON also gives, per seed, the updates and wall-clock
seconds until the mean of the last three evaluations first reaches 0.9 (``last_3_updates_to_90``,
``last_3_wall_clock_to_90_s``), the agent steps until then (``last_3_agent_steps_to_90``), and the wall clock per
1000 gradient updates (``wall_clock_per_1k_updates_s``), which compares runs taken beside other jobs.

With ``--curves ROW [ROW ...]``, instead: each seed's success rate at every evaluation (gradient updates rounded
to the thousand; the closing evaluation one update after a periodic one is dropped), and per row the mean and
standard deviation over the seeds evaluated at that point; ``--metric online_actor_success_rate`` shows the online
actor of runs that act with their target actor.

With ``--windows ROW [ROW ...]``, instead: each seed's training diagnostics (the encoder reward's precision,
recall and correlation against true-state success, mean reward, losses, training-episode success) averaged over
windows of 2000 gradient updates.

Usage: ``python benchmarks/results_table.py [runs] [--curves ROW ... [--metric M] | --windows ROW ...]``.
Last line: one JSON object with the figures.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sb3_pixgoal.training.run_logs import (
    EVALUATION_METRICS,
    evaluation_metric,
    read_evaluations,
    wall_clock_seconds,
    window_means,
)

WINDOW_KEYS = {
    "precision": "train/reward_precision",
    "recall": "train/reward_recall",
    "correlation": "train/reward_correlation",
    "reward": "train/reward_mean",
    "critic loss": "train/critic_loss",
    "contrastive loss": "train/contrastive_loss",
    "training success": "rollout/success_rate",
}


#: Figures of :func:`run_summary` listed per seed in the JSON.
PER_SEED_KEYS = (
    "last_3_updates_to_90",
    "last_3_agent_steps_to_90",
    "last_3_wall_clock_to_90_s",
    "wall_clock_per_1k_updates_s",
)


def run_summary(folder: Path) -> dict | None:
    """Figures of one seed folder, or None if it has no evaluation yet."""
    if not (folder / "evaluations.jsonl").exists():
        return None
    evaluations = read_evaluations(folder)
    if not evaluations:
        return None
    reached = [e["n_updates"] for e in evaluations if e["success_rate"] >= 0.9]
    # The first evaluation at which the mean of the last three reaches 0.9, and the time it took to get there.
    last_3_at_90 = next(
        (
            e
            for i, e in enumerate(evaluations)
            if i >= 2 and np.mean([x["success_rate"] for x in evaluations[i - 2 : i + 1]]) >= 0.9
        ),
        None,
    )
    has_progress = (folder / "progress.csv").exists()
    wall_clock = wall_clock_seconds(folder) if has_progress else None
    return dict(
        updates=evaluations[-1]["n_updates"],
        final=evaluations[-1]["success_rate"],
        last_3=float(np.mean([e["success_rate"] for e in evaluations[-3:]])),
        best=max(e["success_rate"] for e in evaluations),
        updates_to_90=min(reached) if reached else None,
        last_3_updates_to_90=last_3_at_90 and last_3_at_90["n_updates"],
        last_3_agent_steps_to_90=last_3_at_90 and last_3_at_90["timesteps"],
        last_3_wall_clock_to_90_s=wall_clock_seconds(folder, last_3_at_90["timesteps"])
        if last_3_at_90 and has_progress
        else None,
        episodes=evaluations[-1]["n_episodes"],
        wall_clock_s=wall_clock,
        wall_clock_per_1k_updates_s=wall_clock * 1000 / evaluations[-1]["n_updates"]
        if wall_clock and evaluations[-1]["n_updates"]
        else None,
    )


def seed_curve(folder: Path, metric: str = "success_rate") -> dict[int, float]:
    """
    :param folder: A seed folder with ``evaluations.jsonl``.
    :param metric: A name of ``EVALUATION_METRICS``.
    :return: Thousands of gradient updates -> the metric, the first evaluation at each.
    """
    curve: dict[int, float] = {}
    for evaluation in read_evaluations(folder):
        curve.setdefault(round(evaluation["n_updates"] / 1000), evaluation_metric(evaluation, metric))
    return curve


def print_curves(root: Path, rows: list[str], metric: str = "success_rate") -> dict:
    """
    Print one markdown table of the seeds' curves of ``rows`` (see the module docstring).

    :param metric: What the curves show, a name of ``EVALUATION_METRICS``.
    :return: Row -> ``{"seeds": {seed: curve}, "mean": {k: mean}, "std": {k: std}}``.
    """
    curves = {
        row: {f.name: seed_curve(f, metric) for f in sorted((root / row).glob("seed*")) if (f / "evaluations.jsonl").exists()}
        for row in rows
    }
    points = sorted({k for seeds in curves.values() for curve in seeds.values() for k in curve})
    print("| row | seed | " + " | ".join(f"{k}k" for k in points) + " |")
    print("| --- | --- | " + " | ".join("---" for _ in points) + " |")
    summary = {}
    for row, seeds in curves.items():
        for seed, curve in seeds.items():
            print(f"| {row} | {seed} | " + " | ".join(f"{curve[k]:.2f}" if k in curve else "" for k in points) + " |")
        values = {k: [curve[k] for curve in seeds.values() if k in curve] for k in points}
        mean = {k: float(np.mean(v)) for k, v in values.items() if len(v) > 1}
        std = {k: float(np.std(v)) for k, v in values.items() if len(v) > 1}
        cells = [f"{mean[k]:.2f} +- {std[k]:.2f} ({len(values[k])})" if k in mean else "" for k in points]
        print(f"| {row} | mean +- std (seeds) | " + " | ".join(cells) + " |")
        summary[row] = dict(seeds=seeds, mean=mean, std=std)
    return summary


def print_windows(root: Path, rows: list[str], window: int = 2000) -> dict:
    """
    Print one markdown table of the training diagnostics of ``rows`` over windows of ``window`` updates.

    :return: Row -> seed -> window start -> column name -> mean.
    """
    print("| row | seed | updates | " + " | ".join(WINDOW_KEYS) + " |")
    print("| --- | --- | --- | " + " | ".join("---" for _ in WINDOW_KEYS) + " |")
    summary: dict = {}
    for row in rows:
        for folder in sorted((root / row).glob("seed*")):
            if not (folder / "progress.csv").exists():
                # Kept results without the training log have no diagnostics; say so rather than drop the seed quietly.
                print(f"warning: {folder} has no progress.csv; its seed is left out of the windows.", file=sys.stderr)
                continue
            means = window_means(folder, list(WINDOW_KEYS.values()), window)
            summary.setdefault(row, {})[folder.name] = {
                start: {name: values[key] for name, key in WINDOW_KEYS.items() if key in values}
                for start, values in means.items()
            }
            for start, values in means.items():
                cells = [f"{values[key]:.3f}" if key in values else "" for key in WINDOW_KEYS.values()]
                print(f"| {row} | {folder.name} | {start // 1000}-{(start + window) // 1000}k | " + " | ".join(cells) + " |")
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", nargs="?", default="runs")
    parser.add_argument("--curves", nargs="+", default=None, metavar="ROW", help="Per-seed curves of these rows.")
    parser.add_argument("--windows", nargs="+", default=None, metavar="ROW", help="Training diagnostics of these rows.")
    parser.add_argument("--metric", default="success_rate", choices=EVALUATION_METRICS, help="What --curves shows.")
    args = parser.parse_args()
    root = Path(args.root)
    missing = [row for row in (args.curves or args.windows or []) if not list((root / row).glob("seed*"))]
    if missing:
        parser.error(f"no seed folders under {', '.join(str(root / row) for row in missing)}; rows are folders of {root}.")
    if args.curves:
        print(json.dumps(print_curves(root, args.curves, args.metric)))
        return
    if args.windows:
        print(json.dumps(print_windows(root, args.windows)))
        return
    table = {}
    print(
        "| row | seeds | updates | eval episodes | final success | mean of last 3 evals | best success | updates to 90% "
        "| wall-clock (h) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for row in sorted(p for p in root.iterdir() if p.is_dir()):
        seeds = [s for s in (run_summary(f) for f in sorted(row.glob("seed*"))) if s is not None]
        if not seeds:
            continue
        mean = {key: float(np.mean([s[key] for s in seeds])) for key in ("updates", "final", "last_3", "best")}
        to_90 = [s["updates_to_90"] for s in seeds]
        clocks = [s["wall_clock_s"] for s in seeds if s["wall_clock_s"] is not None]
        table[row.name] = dict(
            seeds=len(seeds),
            **mean,
            updates_to_90=to_90,
            wall_clock_s=clocks,
            **{key: [s[key] for s in seeds] for key in PER_SEED_KEYS},
        )
        print(
            f"| {row.name} | {len(seeds)} | {mean['updates']:.0f} | {seeds[0]['episodes']} | {mean['final']:.2f} | "
            f"{mean['last_3']:.2f} | "
            f"{mean['best']:.2f} | {', '.join('-' if u is None else str(u) for u in to_90)} | "
            f"{', '.join(f'{c / 3600:.2f}' for c in clocks) or '-'} |"
        )
    print(json.dumps(table))


if __name__ == "__main__":
    main()
