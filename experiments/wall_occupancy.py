"""
Where does a point_mass model's own behaviour put the mass: pressed against a wall, a few centimetres off it, or
inside? HER's ``future`` goals are achieved states of the agent's episodes, so with TD3's exploration noise this is
the mix of relabelled goals that the model's late training saw near the walls.

Roll ``--episodes`` env-sampled episodes out with the model's acting actor plus Gaussian noise of std ``--noise``
(the training noise), and class every achieved state by its distance to the nearest stop line (the joint limits):
under ``--contact`` metres is pressed against the wall, under ``--band`` is off the wall, the rest is inside. The
same classes for states drawn uniformly between the stop lines give the share of each by area.

Usage: ``python experiments/wall_occupancy.py MODEL.zip [--env PixelGoalPointMass-v0] [--episodes 50]``.
Last line: one JSON object.
"""

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

# Beside this script: the env a model that takes the previous frame needs, and the distance to point_mass's walls.
from previous_frame import takes_previous_frame, with_previous_frame
from wall_goals import stop_lines, wall_distance

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.zoo.config import load_zoo_entry


def wall_classes(states: np.ndarray, low: np.ndarray, high: np.ndarray, contact: float, band: float) -> dict[str, float]:
    """
    :param states: ``(N, 2)`` positions.
    :param low: Lower stop line of each coordinate.
    :param high: Upper stop line of each coordinate.
    :param contact: Distance (m) to the nearest stop line under which a state is pressed against the wall.
    :param band: Distance (m) under which a state is off the wall (and not pressed against it).
    :return: The share of the states in each class.
    """
    to_wall = wall_distance(states, low, high)
    return dict(
        pressed=float((to_wall < contact).mean()),
        off_wall=float(((to_wall >= contact) & (to_wall < band)).mean()),
        inside=float((to_wall >= band).mean()),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("--env", default="PixelGoalPointMass-v0", help="A 2-d (x, y) env: point_mass.")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--noise", type=float, default=0.1, help="Std of the Gaussian action noise.")
    parser.add_argument("--contact", type=float, default=0.002, help="Pressed against a wall under this (m).")
    parser.add_argument("--band", type=float, default=0.03, help="Off the wall under this (m): the success radius.")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    _, env_kwargs = load_zoo_entry(args.env)
    model = ContrastiveTD3.load(args.model, device="cpu")
    env = with_previous_frame(gym.make(args.env, **env_kwargs), takes_previous_frame(model))
    if env.unwrapped.state_dim != 2:
        raise SystemExit(f"{args.env} has a {env.unwrapped.state_dim}-d state; this probe needs (x, y): point_mass.")
    low, high = stop_lines(env)
    rng = np.random.default_rng(args.seed)
    states = []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=args.seed + episode)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            action = np.clip(action + rng.normal(0.0, args.noise, size=action.shape), -1.0, 1.0)
            obs, _, terminated, truncated, info = env.step(action)
            states.append(info["state"])
            done = terminated or truncated
    achieved = np.asarray(states, dtype=np.float64)
    uniform = rng.uniform(low, high, size=(100_000, 2))
    summary = dict(
        env=args.env,
        model=args.model,
        episodes=args.episodes,
        noise=args.noise,
        contact=args.contact,
        band=args.band,
        stop_lines=[low.tolist(), high.tolist()],
        achieved=wall_classes(achieved, low, high, args.contact, args.band),
        by_area=wall_classes(uniform, low, high, args.contact, args.band),
    )
    for key, value in summary.items():
        print(f"{key}: {value}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
