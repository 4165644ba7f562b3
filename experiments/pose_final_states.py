"""
Where does a policy end on the pose goals it misses? Roll a saved model or policy out from the benchmark protocol's
starts to each of the env's ``benchmark_goals``, then measure each episode's final state with the env's distance (the
benchmark's joint error) against all the goals, not only its own.

A policy that follows its goal ends nearer its own goal than the others (``own_goal_rank`` near 1, of 12); one that
ignores it ends in the same poses whatever the goal: since the benchmark protocol crosses every start with all 12
goals, its ranks average 6.5 (ties share their mean rank). The goals nearest each missed episode's end are named
with their distance (goals the metric cannot tell apart there are named together, ``a = b``). ``moved_towards`` is
the start's distance to the goal minus the final one: above 0 where the episode ends closer to its goal than it
started.

Usage: ``python experiments/pose_final_states.py MODEL.zip ENV_ID [--eval-set test] [--n-starts 10]
[--n-parallel 10] [--env-kwargs JSON]``. Last line: one JSON object.
"""

import argparse
import json
import os
from collections import Counter
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch as th
from scipy.stats import rankdata

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal.cli.common import load_model, make_env
from sb3_pixgoal.training.callbacks import evaluate_goal_success
from sb3_pixgoal.training.eval_sets import make_eval_pairs


def distances_to_goals(env: Any, states: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """
    :param env: The pixel goal env (its ``compute_distance``).
    :param states: ``(N, state_dim)`` states.
    :param goals: ``(K, state_dim)`` goals.
    :return: ``(N, K)``: the env's distance of every state to every goal.
    """
    pairs_states = np.repeat(states, len(goals), axis=0)
    pairs_goals = np.tile(goals, (len(states), 1))
    return env.unwrapped.compute_distance(pairs_states, pairs_goals).reshape(len(states), len(goals))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("env")
    parser.add_argument("--eval-set", default="test")
    parser.add_argument("--n-starts", type=int, default=10)
    parser.add_argument("--n-parallel", type=int, default=10, help="Episodes in lockstep.")
    parser.add_argument("--env-kwargs", default="{}", help="JSON keyword arguments of the env (a run's env_kwargs).")
    args = parser.parse_args()

    env_kwargs = json.loads(args.env_kwargs)
    envs = [make_env(args.env, **env_kwargs) for _ in range(args.n_parallel)]
    env = envs[0]
    goals = getattr(env.unwrapped, "benchmark_goals", None)
    if goals is None:
        raise SystemExit(f"{args.env} has no benchmark_goals: this probe is for the pose envs.")
    names = list(env.unwrapped.benchmark_goal_names)
    th.set_num_threads(1)
    model = load_model(args.model)
    pairs = make_eval_pairs(env, args.eval_set, "benchmark", n_starts=args.n_starts)
    starts, own = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
    own_index = np.array([int(np.flatnonzero(np.isclose(goals, goal).all(axis=1))[0]) for goal in own])

    ends = evaluate_goal_success(model, envs, pairs, keep_final_states=True)["final_states"]
    to_goals = distances_to_goals(env, ends, goals)
    own_distance = to_goals[np.arange(len(ends)), own_index]
    start_distance = distances_to_goals(env, starts, goals)[np.arange(len(ends)), own_index]
    rank = rankdata(to_goals, method="average", axis=1)[np.arange(len(ends)), own_index]
    nearest_distance = to_goals.min(axis=1)
    tied = np.isclose(to_goals, nearest_distance[:, None], rtol=0.0, atol=1e-9)
    nearest = np.array([" = ".join(names[k] for k in np.flatnonzero(row)) for row in tied])
    ends_nearest_own = tied[np.arange(len(ends)), own_index] / tied.sum(axis=1)
    success = own_distance < env.unwrapped.distance_threshold

    by_goal = {}
    for index, name in enumerate(names):
        mine = own_index == index
        missed = mine & ~success
        common = Counter(nearest[missed]).most_common(1)
        by_goal[name] = dict(
            success=round(float(success[mine].mean()), 3),
            final_distance=round(float(own_distance[mine].mean()), 3),
            moved_towards=round(float((start_distance - own_distance)[mine].mean()), 3),
            own_goal_rank=round(float(rank[mine].mean()), 2),
            missed_end_nearest=f"{common[0][0]} ({common[0][1]}/{missed.sum()})" if common else None,
        )
        print(f"{name:>24}: {by_goal[name]}")
    nearest_overall = Counter(nearest[~success]).most_common(3)
    result = dict(
        model=args.model,
        env=args.env,
        eval_set=args.eval_set,
        n_episodes=len(ends),
        success=round(float(success.mean()), 3),
        own_goal_rank=round(float(rank.mean()), 2),
        ends_nearest_own_goal=round(float(ends_nearest_own.mean()), 3),
        missed_nearest_distance=round(float(nearest_distance[~success].mean()), 3) if (~success).any() else None,
        moved_towards=round(float((start_distance - own_distance).mean()), 3),
        missed_ends_nearest=[f"{name} ({count}/{int((~success).sum())})" for name, count in nearest_overall],
        by_goal=by_goal,
    )
    print({key: value for key, value in result.items() if key != "by_goal"})
    print(json.dumps(result))


if __name__ == "__main__":
    main()
