"""
What goes first when an actor collapses onto its bounds? Train an env's shipped config (as ``benchmarks/reproduce.py
main-<env>`` does, same seed, same updates) and record the ``train/`` statistics of every update, then print the first
update at which each signal crossed its mark: the latents' spread, the reward's spread and its correlation with true
success, the critic's Q and loss, the actor's pre-tanh output, its saturation and its actions' spread.

Usage: ``python experiments/collapse_probe.py --seed 5151 [--env PixelGoalReacher-v0] [--updates 600] [--threads 1]
[--hyperparams JSON] [--output FILE.csv]``; ``--hyperparams`` overrides the zoo entry's constructor arguments. Last
line: one JSON object (the first crossings, and the values at the first and last update).
"""

import argparse
import csv
import json
import os
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import torch as th
from stable_baselines3.common.logger import configure

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.diagnostics.saturation import is_collapsed
from sb3_pixgoal.zoo.config import apply_zoo_action_noise, load_zoo_entry

#: The statistics recorded, by their train/ names.
SIGNALS = (
    "latent_std",
    "reward_std",
    "reward_mean",
    "reward_correlation",
    "q_mean",
    "target_q_mean",
    "critic_loss",
    "actor_pre_tanh_abs",
    "actor_saturation",
    "actor_spread",
)


def record_every_update(model: ContrastiveTD3, rows: list[dict[str, float]]) -> None:
    """
    Wrap ``model.train`` so that each call's ``train/`` values are kept (one row per call: one update per env step).

    :param model: The model to watch.
    :param rows: Filled with ``n_updates`` and :data:`SIGNALS` after each call.
    """
    train = model.train

    def train_and_record(gradient_steps: int, batch_size: int = 100) -> None:
        train(gradient_steps, batch_size)
        values = model.logger.name_to_value
        rows.append(dict(n_updates=model._n_updates, **{name: values.get(f"train/{name}", float("nan")) for name in SIGNALS}))

    model.train = train_and_record  # type: ignore[method-assign]


def first_crossings(rows: list[dict[str, float]]) -> dict[str, int | None]:
    """
    :param rows: Per-update statistics, in update order.
    :return: Per mark, the first update at which it held (None if never): the latents' and the reward's spread at a
        fifth of their first value, the actor's pre-tanh output past 2.65 (tanh 0.99), and the actor collapsed
        (:func:`~sb3_pixgoal.diagnostics.saturation.is_collapsed`: one constant action at the bounds).
    """
    first = {name: next(row[name] for row in rows if row[name] == row[name]) for name in ("latent_std", "reward_std")}
    marks = {
        "latent_std_below_fifth": lambda row: row["latent_std"] < first["latent_std"] / 5,
        "reward_std_below_fifth": lambda row: row["reward_std"] < first["reward_std"] / 5,
        "actor_pre_tanh_abs_above_2.65": lambda row: row["actor_pre_tanh_abs"] > 2.65,
        "actor_collapsed": lambda row: is_collapsed(row["actor_saturation"], row["actor_spread"]),
    }
    return {mark: next((int(row["n_updates"]) for row in rows if holds(row)), None) for mark, holds in marks.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="PixelGoalReacher-v0")
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--updates", type=int, default=600)
    parser.add_argument("--threads", type=int, default=1, help="Torch threads (a run is bitwise its own at one count).")
    parser.add_argument(
        "--hyperparams",
        default="{}",
        help='JSON object of constructor arguments over the zoo entry, e.g. \'{"encoder_gradients": "critic+contrastive"}\'.',
    )
    parser.add_argument("--output", default="", help="Also write the per-update statistics to this CSV file.")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    hyperparams, env_kwargs = load_zoo_entry(args.env)
    hyperparams.update(json.loads(args.hyperparams))
    env = gym.make(args.env, **env_kwargs)
    model = ContrastiveTD3("MultiInputPolicy", env, seed=args.seed, **apply_zoo_action_noise(hyperparams, env.action_space))
    model.set_logger(configure(None, []))
    rows: list[dict[str, Any]] = []
    record_every_update(model, rows)
    model.learn(model.learning_starts + args.updates)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        with open(args.output, "w", newline="") as file_handler:
            writer = csv.DictWriter(file_handler, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    updated = [row for row in rows if row["n_updates"] > 0]
    print(json.dumps(dict(env=args.env, seed=args.seed, first=first_crossings(updated), start=updated[0], end=updated[-1])))


if __name__ == "__main__":
    main()
