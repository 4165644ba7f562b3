"""
Markdown table of every run under ``runs/`` (one row per ``runs/<row>/``): seeds, gradient updates at the last
evaluation, final, last-3-evaluation mean and best eval success rate (mean over seeds), updates to first reach 90%
and wall-clock time (summed over resumed segments).

Usage: ``python benchmarks/results_table.py [runs]``. Last line: one JSON object with the same figures.
"""

import json
import sys
from pathlib import Path

import numpy as np

from sb3_pixgoal.common.run_logs import read_evaluations, wall_clock_seconds


def run_summary(folder: Path) -> dict | None:
    """Figures of one seed folder, or None if it has no evaluation yet."""
    if not (folder / "evaluations.jsonl").exists():
        return None
    evaluations = read_evaluations(folder)
    if not evaluations:
        return None
    reached = [e["n_updates"] for e in evaluations if e["success_rate"] >= 0.9]
    wall_clock = wall_clock_seconds(folder) if (folder / "progress.csv").exists() else None
    return dict(
        updates=evaluations[-1]["n_updates"],
        final=evaluations[-1]["success_rate"],
        last_3=float(np.mean([e["success_rate"] for e in evaluations[-3:]])),
        best=max(e["success_rate"] for e in evaluations),
        updates_to_90=min(reached) if reached else None,
        episodes=evaluations[-1]["n_episodes"],
        wall_clock_s=wall_clock,
    )


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "runs")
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
        table[row.name] = dict(seeds=len(seeds), **mean, updates_to_90=to_90, wall_clock_s=clocks)
        print(
            f"| {row.name} | {len(seeds)} | {mean['updates']:.0f} | {seeds[0]['episodes']} | {mean['final']:.2f} | "
            f"{mean['last_3']:.2f} | "
            f"{mean['best']:.2f} | {', '.join('-' if u is None else str(u) for u in to_90)} | "
            f"{', '.join(f'{c / 3600:.2f}' for c in clocks) or '-'} |"
        )
    print(json.dumps(table))


if __name__ == "__main__":
    main()
