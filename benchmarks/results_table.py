"""
Markdown table of every run under ``runs/`` (one row per ``runs/<row>/``): seeds, gradient updates at the last
evaluation, final and best eval success rate (mean over seeds), updates to first reach 90% and wall-clock time.

Usage: ``python benchmarks/results_table.py [runs]``. Last line: one JSON object with the same figures.
"""

import csv
import json
import sys
from pathlib import Path

import numpy as np


def run_summary(folder: Path) -> dict | None:
    """Figures of one seed folder, or None if it has no evaluation yet."""
    path = folder / "evaluations.jsonl"
    if not path.exists():
        return None
    evaluations = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not evaluations:
        return None
    reached = [e["n_updates"] for e in evaluations if e["success_rate"] >= 0.9]
    wall_clock = None
    if (folder / "progress.csv").exists():
        with open(folder / "progress.csv") as file_handler:
            times = [row.get("time/time_elapsed") for row in csv.DictReader(file_handler)]
        times = [float(t) for t in times if t]
        wall_clock = max(times) if times else None
    return dict(
        updates=evaluations[-1]["n_updates"],
        final=evaluations[-1]["success_rate"],
        best=max(e["success_rate"] for e in evaluations),
        updates_to_90=min(reached) if reached else None,
        episodes=evaluations[-1]["n_episodes"],
        wall_clock_s=wall_clock,
    )


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "runs")
    table = {}
    print("| row | seeds | updates | eval episodes | final success | best success | updates to 90% | wall-clock (h) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for row in sorted(p for p in root.iterdir() if p.is_dir()):
        seeds = [s for s in (run_summary(f) for f in sorted(row.glob("seed*"))) if s is not None]
        if not seeds:
            continue
        mean = {key: float(np.mean([s[key] for s in seeds])) for key in ("updates", "final", "best")}
        to_90 = [s["updates_to_90"] for s in seeds]
        clocks = [s["wall_clock_s"] for s in seeds if s["wall_clock_s"] is not None]
        table[row.name] = dict(seeds=len(seeds), **mean, updates_to_90=to_90, wall_clock_s=clocks)
        print(
            f"| {row.name} | {len(seeds)} | {mean['updates']:.0f} | {seeds[0]['episodes']} | {mean['final']:.2f} | "
            f"{mean['best']:.2f} | {', '.join('-' if u is None else str(u) for u in to_90)} | "
            f"{', '.join(f'{c / 3600:.2f}' for c in clocks) or '-'} |"
        )
    print(json.dumps(table))


if __name__ == "__main__":
    main()
