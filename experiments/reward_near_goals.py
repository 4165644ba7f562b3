"""
How steeply does a trained model's encoder reward fall off around each evaluation goal of point_mass?

For every goal of the fixed evaluation set, render the mass at ``--n-directions`` points ``--radius`` metres from the
goal (those inside the arena; the mass stops at the joint limits) and label them with the model's own reward (its
reward encoder, ``policy.reward_latents``, and its buffer's ``reward_fn``). A goal whose ring reward is close to 0
is one the reward barely tells apart from points outside the success radius. Goals are marked by their distance to
the nearest stop line, so goals at a wall can be compared with interior ones.

Usage: ``python experiments/reward_near_goals.py MODEL.zip [--env PixelGoalPointMass-v0] [--radius 0.04]``.
Last line: one JSON object.
"""

import argparse
import json
import os
from collections.abc import Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import torch as th

# Beside this script: the distance to point_mass's walls.
from wall_goals import stop_lines, wall_distance

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.data.goal_subsets import encode_frames
from sb3_pixgoal.her.rewards import get_reward_fn
from sb3_pixgoal.training.eval_sets import make_eval_pairs
from sb3_pixgoal.zoo.config import load_zoo_entry


def load_point_mass_probe(path: str, env_id: str) -> tuple[ContrastiveTD3, str, Callable, gym.Env]:
    """
    :param path: A saved ContrastiveTD3 model whose buffer labels rewards with its encoder.
    :param env_id: A registered 2-d (x, y) env, built with its zoo entry's kwargs.
    :return: ``(model, reward_fn name, reward function of (latents, goal latents), env)``
    """
    model = ContrastiveTD3.load(path, device="cpu")
    reward_fn = model.replay_buffer_kwargs.get("reward_fn", "cosine_sparse")
    if not isinstance(reward_fn, str) or reward_fn in ("oracle", "env"):
        raise SystemExit(f"{path} labels rewards with {reward_fn!r}, not with its encoder: nothing to probe.")
    reward = get_reward_fn(reward_fn, model.replay_buffer_kwargs.get("reward_eps"))
    _, env_kwargs = load_zoo_entry(env_id)
    env = gym.make(env_id, **env_kwargs)
    if env.unwrapped.state_dim != 2:
        raise SystemExit(f"{env_id} has a {env.unwrapped.state_dim}-d state; this probe needs (x, y): point_mass.")
    return model, reward_fn, reward, env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("--env", default="PixelGoalPointMass-v0", help="A 2-d (x, y) env: point_mass.")
    parser.add_argument("--n-eval", type=int, default=10, help="Goals of the evaluation set.")
    parser.add_argument("--seed", type=int, default=1234, help="Seed of the evaluation set (reproduce.py's).")
    parser.add_argument("--radius", type=float, default=0.04, help="Distance (m) of the ring from the goal.")
    parser.add_argument("--n-directions", type=int, default=16)
    args = parser.parse_args()

    model, reward_fn, reward, env = load_point_mass_probe(args.model, args.env)
    low, high = stop_lines(env)
    angles = np.linspace(0.0, 2 * np.pi, args.n_directions, endpoint=False)
    ring = args.radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)

    goals = []
    for _, goal in make_eval_pairs(env, args.seed, "paper", n_starts=1, n_goals=args.n_eval):
        points = [p for p in goal + ring if np.all(p >= low) and np.all(p <= high)]
        frames = []
        for state in [goal, *points]:
            obs, _ = env.reset(options={"goal_state": goal, "start_state": state})
            frames.append(obs["observation"])
        latents = encode_frames(model.policy.reward_latents, np.stack(frames))
        rewards = reward(latents[1:], latents[:1].expand(len(points), -1))
        goals.append(
            dict(
                goal=goal.round(3).tolist(),
                wall_distance=round(float(wall_distance(goal, low, high)), 3),
                n_points=len(points),
                ring_reward_mean=round(float(th.mean(rewards)), 3),
                ring_reward_max=round(float(th.max(rewards)), 3),
            )
        )
    for row in goals:
        print(row)
    print(json.dumps(dict(model=args.model, env=args.env, reward_fn=reward_fn, radius=args.radius, goals=goals)))


if __name__ == "__main__":
    main()
