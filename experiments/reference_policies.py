"""
What do policies that learned nothing score on an env's evaluation set? A policy that never acts (zero action) and a
uniformly random one, rolled out on the same pairs as ``sb3-pixgoal eval``, give the floor a trained policy must
clear; ``start_distance`` is the true-state distance of the pairs before the first step.

Usage: ``python experiments/reference_policies.py ENV_ID [--protocol benchmark] [--eval-set test] [--n-starts 10]
[--n-goals 10] [--output FILE]``. Last line: one JSON object.
"""

import argparse
import json
import os
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal.cli.common import eval_set_argument
from sb3_pixgoal.training.callbacks import evaluate_goal_success
from sb3_pixgoal.training.eval_sets import make_eval_pairs, pairs_digest


class ConstantPolicy:
    """SB3's ``predict`` for a policy that always outputs ``action`` (zero: never acts)."""

    def __init__(self, action: np.ndarray) -> None:
        """
        :param action: The action of every step.
        """
        self.action = action

    def predict(self, observation: dict[str, np.ndarray], deterministic: bool = True) -> tuple[np.ndarray, None]:
        """
        :param observation: A batch of observations.
        :param deterministic: Unused: the policy has one action.
        :return: The action for each observation of the batch, and no state.
        """
        return np.repeat(self.action[None], len(observation["observation"]), axis=0), None


class UniformPolicy:
    """SB3's ``predict`` for a policy that draws each action uniformly from the action space, seeded."""

    def __init__(self, action_space: gym.spaces.Box, seed: int = 0) -> None:
        """
        :param action_space: The env's actions.
        :param seed: Seed of the draws.
        """
        self.action_space = action_space
        self.random = np.random.default_rng(seed)

    def predict(self, observation: dict[str, np.ndarray], deterministic: bool = True) -> tuple[np.ndarray, None]:
        """
        :param observation: A batch of observations.
        :param deterministic: Unused: every action is drawn.
        :return: A uniform action for each observation of the batch, and no state.
        """
        low, high = self.action_space.low, self.action_space.high
        shape = (len(observation["observation"]), *self.action_space.shape)
        return self.random.uniform(low, high, shape).astype(self.action_space.dtype), None


def reference_scores(
    env_id: str,
    eval_set: str | int,
    protocol: str,
    n_starts: int,
    n_pairs: int,
    n_parallel: int,
    n_goals: int = 10,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """
    :param env_id: Registered pixel goal env.
    :param eval_set: ``dev``, ``test`` or the seed of a custom set.
    :param protocol: ``pairs``, ``paper`` or ``benchmark``.
    :param n_starts: Starts of the paper and benchmark protocols.
    :param n_pairs: Pairs of the pairs protocol.
    :param n_parallel: Episodes run in lockstep.
    :param n_goals: Goals of the paper protocol.
    :param env_kwargs: Keyword arguments of ``gym.make`` (the env's defaults if None).
    :return: The set (``eval_pairs``: the hash that ``eval`` records), ``start_distance`` and, for ``zero`` and
        ``random``, the metrics of :func:`evaluate_goal_success`.
    """
    envs = [gym.make(env_id, **(env_kwargs or {})) for _ in range(n_parallel)]
    pairs = make_eval_pairs(envs[0], eval_set, protocol, n_pairs, n_starts, n_goals)
    starts = [envs[0].reset(options={"start_state": start, "goal_state": goal})[1]["distance"] for start, goal in pairs]
    space = envs[0].action_space
    policies = {"zero": ConstantPolicy(np.zeros(space.shape, space.dtype)), "random": UniformPolicy(space)}
    result: dict[str, Any] = dict(env=env_id, eval_set=eval_set, protocol=protocol, eval_pairs=pairs_digest(pairs))
    result["start_distance"] = float(np.mean(starts))
    for name, policy in policies.items():
        result[name] = evaluate_goal_success(policy, envs, pairs)
    for env in envs:
        env.close()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].strip())
    parser.add_argument("env", help="Registered env id, e.g. PixelGoalWalkerPose-v0.")
    parser.add_argument("--protocol", default="benchmark", choices=("pairs", "paper", "benchmark"))
    parser.add_argument(
        "--eval-set", default="test", type=eval_set_argument, help="dev, test or the first seed of a custom set."
    )
    parser.add_argument("--n-starts", type=int, default=10, help="Starts of the paper and benchmark protocols.")
    parser.add_argument("--n-goals", type=int, default=10, help="Goals of the paper protocol.")
    parser.add_argument("--n-pairs", type=int, default=300, help="Pairs of the pairs protocol.")
    parser.add_argument("--n-parallel", type=int, default=10, help="Episodes run in lockstep.")
    parser.add_argument("--output", default="", help="Also write the JSON to this file.")
    args = parser.parse_args()
    result = reference_scores(
        args.env, args.eval_set, args.protocol, args.n_starts, args.n_pairs, args.n_parallel, args.n_goals
    )
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(json.dumps(result, indent=2))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
