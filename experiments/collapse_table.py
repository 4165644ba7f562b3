"""
Per run folder: how long its latents and its actor stayed collapsed, and what it scored. Reads ``progress.csv`` (the
``train/`` statistics, one row per logging interval) and ``evaluations.jsonl`` (the development-set evaluations).

Usage: ``python experiments/collapse_table.py results/runs/pre_tanh_0-reacher-10k/seed*``. Last line: one JSON object, per
run: ``latents_collapsed_until`` (the last logged update with ``train/latent_std`` below ``LATENT_FLOOR``, None if
never), ``actor_collapsed_at`` (the evaluations whose actions show a collapsed actor), the final evaluation's
``success_rate``, ``action_saturation`` and ``action_spread``, and ``last_three`` (the mean of the last three
evaluations' success). ``--until N`` reads each run up to update N alone.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from sb3_pixgoal.diagnostics.saturation import is_collapsed
from sb3_pixgoal.training.run_logs import read_evaluations

#: Latents spread less than this over a batch count as collapsed: the shipped configs' runs that learn keep 0.6-0.8.
LATENT_FLOOR = 0.05


def collapse_row(run: Path, until: int | None = None) -> dict:
    """
    :param run: A run folder with ``progress.csv`` and ``evaluations.jsonl``.
    :param until: Read the run up to this update alone (None: all of it).
    :return: Its row (see the module docstring).
    """
    last = np.inf if until is None else until
    progress = pd.read_csv(run / "progress.csv").dropna(subset=["train/n_updates", "train/latent_std"])
    progress = progress[progress["train/n_updates"] <= last]
    collapsed_latents = progress[progress["train/latent_std"] < LATENT_FLOOR]["train/n_updates"]
    evaluations = [e for e in read_evaluations(run / "evaluations.jsonl") if e["n_updates"] <= last]
    final = evaluations[-1]
    return dict(
        latents_collapsed_until=int(collapsed_latents.max()) if len(collapsed_latents) else None,
        actor_collapsed_at=[
            int(e["n_updates"]) for e in evaluations if is_collapsed(e["action_saturation"], e["action_spread"])
        ],
        success_rate=final["success_rate"],
        action_saturation=final["action_saturation"],
        action_spread=final["action_spread"],
        last_three=float(np.mean([e["success_rate"] for e in evaluations[-3:]])),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--until", type=int, default=None, help="Read each run up to this gradient update alone.")
    args = parser.parse_args()
    rows = {str(run): collapse_row(run, args.until) for run in args.runs}
    for run, row in rows.items():
        print(run, row)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
