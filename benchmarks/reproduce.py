"""
Run one row of the results tables (docs/results.md) by name, writing logs under ``runs/<row>/seed<k>/``.
Resumable: run the same command again after a crash and it continues from the last checkpoint.

Usage: ``python benchmarks/reproduce.py ROW [--seed 0] [--updates 20000] [--eval-freq 2000]``;
``python benchmarks/reproduce.py --list`` shows the rows. Hyperparameters come from ``zoo_configs/contrastive_td3.yml``
(the shipped config), with the row's overrides on top; every seed uses the same values.
"""

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
from stable_baselines3.common.logger import configure

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.common.callbacks import GoalSuccessEvalCallback
from sb3_pixgoal.common.checkpoints import AtomicCheckpointCallback, load_latest_checkpoint, read_manifest, resume_logger
from sb3_pixgoal.common.curriculum import DiverseGoalCurriculumCallback, GoalPoolWrapper
from sb3_pixgoal.zoo_config import load_zoo_entry

# Row name -> env id and overrides of the algorithm / buffer kwargs.
ROWS: dict[str, dict[str, Any]] = {
    "main-reacher": dict(env="PixelGoalReacher-v0"),
    "main-point_mass": dict(env="PixelGoalPointMass-v0"),
    "main-fetch_reach": dict(env="PixelGoalFetchReach-v0"),
    "oracle-reacher": dict(env="PixelGoalReacher-v0", replay_buffer_kwargs=dict(reward_fn="oracle")),
    "oracle-point_mass": dict(env="PixelGoalPointMass-v0", replay_buffer_kwargs=dict(reward_fn="oracle")),
}
for _eps in (0.95, 0.97, 0.99):
    ROWS[f"reward-cosine_sparse_{_eps}"] = dict(
        env="PixelGoalReacher-v0", replay_buffer_kwargs=dict(reward_fn="cosine_sparse", reward_eps=_eps)
    )
for _fn in ("cosine_dense", "l2_sparse", "exp_l2_dense"):
    ROWS[f"reward-{_fn}"] = dict(env="PixelGoalReacher-v0", replay_buffer_kwargs=dict(reward_fn=_fn))
# Diverse-goal curriculum (paper V) against env-sampled goals ("main-point_mass").
ROWS["curriculum-point_mass"] = dict(env="PixelGoalPointMass-v0", curriculum=True)
for _routing in ("critic", "critic+contrastive", "critic+contrastive+actor", "critic+actor"):
    ROWS[f"routing-{_routing}"] = dict(env="PixelGoalPointMass-v0", encoder_gradients=_routing)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("row", nargs="?")
    parser.add_argument("--list", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--updates", type=int, default=20_000, help="Gradient updates (one per env step).")
    parser.add_argument("--eval-freq", type=int, default=2000, help="Env steps between evaluations.")
    parser.add_argument("--n-eval", type=int, default=10, help="Starts and goals of the evaluation (n x n pairs).")
    parser.add_argument("--output", default="runs")
    parser.add_argument("--checkpoint-freq", type=int, default=2000, help="Env steps between resumable checkpoints.")
    parser.add_argument("--threads", type=int, default=None, help="Torch threads (1 per run when running two at once).")
    args = parser.parse_args()
    if args.threads:
        import torch as th

        th.set_num_threads(args.threads)
    if args.list or args.row is None:
        print("\n".join(ROWS))
        return
    row = dict(ROWS[args.row])
    env_id = row.pop("env")
    curriculum = row.pop("curriculum", False)
    hyperparams, env_kwargs = load_zoo_entry(env_id)
    for key, value in row.items():
        hyperparams[key] = {**hyperparams.get(key, {}), **value} if isinstance(value, dict) else value
    out = Path(args.output) / args.row / f"seed{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(dict(env=env_id, env_kwargs=env_kwargs, **hyperparams), indent=2, default=str))

    env = gym.make(env_id, **env_kwargs)
    callbacks: list = []
    if curriculum:
        env = GoalPoolWrapper(env, pool_ratio=0.5)
        callbacks.append(DiverseGoalCurriculumCallback(n_goals=32, n_candidates=1024, refresh_freq=1000))
    checkpoints = str(out / "checkpoints")
    resumed = read_manifest(checkpoints) is not None
    if resumed:  # a killed run continues from its last complete checkpoint (model + replay buffer)
        model = load_latest_checkpoint(checkpoints, env)
        model.set_logger(resume_logger(str(out), ["csv", "log"]))
    else:
        model = ContrastiveTD3("MultiInputPolicy", env, seed=args.seed, **hyperparams)
        model.set_logger(configure(str(out), ["csv", "log"]))
    callbacks.append(AtomicCheckpointCallback(args.checkpoint_freq, checkpoints, keep_last=1))
    callback = GoalSuccessEvalCallback(
        env_id,
        n_starts=args.n_eval,
        n_goals=args.n_eval,
        eval_freq=args.eval_freq,
        seed=1234,
        env_kwargs=env_kwargs,
        log_path=str(out),
        best_model_save_path=str(out),
    )
    callbacks.append(callback)
    start = time.time()
    total = model.learning_starts + args.updates
    model.learn(max(total - model.num_timesteps, 0), callback=callbacks, reset_num_timesteps=not resumed)
    metrics = callback.evaluate()
    model.save(out / "final_model")
    metrics.update(row=args.row, seed=args.seed, wall_clock_s=round(time.time() - start, 1))
    (out / "final.json").write_text(json.dumps(metrics, indent=2))
    print(json.dumps(metrics))


if __name__ == "__main__":
    main()
