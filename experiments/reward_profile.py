"""
How the latent rewards fall off with the distance to the goal, under a trained model's reward encoder, on
``PixelGoalPointMass-v0`` (whose state is the mass position, so an offset in metres is exact).

For random goals and directions, the mass is placed at each offset from the goal, rendered, and every dense reward
of :mod:`sb3_pixgoal.her.rewards` is computed between that frame and the goal frame.

Usage: ``python experiments/reward_profile.py MODEL.zip [--n-goals 20]``. Last line: one JSON object.
"""

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import torch as th

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.her.rewards import REWARD_FNS

OFFSETS = (0.0, 0.005, 0.01, 0.015, 0.02, 0.03, 0.04, 0.06, 0.1, 0.2)
DENSE = ("cosine_dense", "cosine_sqrt_dense", "exp_l2_dense")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("--n-goals", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    model = ContrastiveTD3.load(args.model, device="cpu")
    env = gym.make("PixelGoalPointMass-v0", image_size=model.observation_space["observation"].shape[-1])
    rng = np.random.default_rng(args.seed)
    rewards = {name: np.zeros((args.n_goals, len(OFFSETS))) for name in DENSE}
    for k in range(args.n_goals):
        goal, angle = rng.uniform(-0.2, 0.2, 2), rng.uniform(0, 2 * np.pi)
        direction = np.array([np.cos(angle), np.sin(angle)])
        frames = [env.reset(options={"start_state": goal + d * direction, "goal_state": goal})[0] for d in OFFSETS]
        images = th.as_tensor(np.stack([obs["observation"] for obs in frames] + [frames[0]["desired_goal"]]))
        with th.no_grad():
            latents = model.policy.reward_latents(images)
        for name in DENSE:
            rewards[name][k] = REWARD_FNS[name](latents[:-1], latents[-1:].expand(len(OFFSETS), -1)).numpy()
    print("offset (m) | " + " | ".join(DENSE))
    for i, offset in enumerate(OFFSETS):
        cells = [f"{rewards[name][:, i].mean():.3f} +- {rewards[name][:, i].std():.3f}" for name in DENSE]
        print(f"{offset:.3f} | " + " | ".join(cells))
    print(json.dumps(dict(offsets=OFFSETS, **{name: rewards[name].mean(0).round(4).tolist() for name in DENSE})))


if __name__ == "__main__":
    main()
