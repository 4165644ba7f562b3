"""``sb3-pixgoal train``: train ContrastiveTD3 and write the model, logs and a rollout image strip."""

import argparse
import json
from pathlib import Path

import numpy as np


def _image_strip(frames: list[np.ndarray], goal: np.ndarray, scale: int = 3) -> np.ndarray:
    """Goal frame, a gap, then the agent's frames; channel-first RGB in, HWC BGR out (for cv2)."""
    gap = np.full((goal.shape[1], 4, 3), 255, np.uint8)
    tiles = [goal.transpose(1, 2, 0), gap] + [frame.transpose(1, 2, 0) for frame in frames]
    strip = np.concatenate(tiles, axis=1)[:, :, ::-1]
    return np.kron(strip, np.ones((scale, scale, 1), np.uint8))


def train(args: argparse.Namespace) -> dict:
    """
    Train ContrastiveTD3 on a pixel goal env, then roll out the deterministic policy on a few seeded goals.

    :param args: Parsed command-line arguments.
    :return: A summary (also written to ``summary.json``).
    """
    import cv2
    import gymnasium as gym
    from stable_baselines3.common.logger import configure

    from sb3_pixgoal import ContrastiveTD3

    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    env_kwargs = dict(image_size=args.image_size, episode_length=args.episode_length)
    model = ContrastiveTD3(
        "MultiInputPolicy",
        gym.make(args.env, **env_kwargs),
        learning_starts=args.learning_starts,
        buffer_size=args.buffer_size,
        replay_buffer_kwargs=dict(reward_fn=args.reward_fn),
        seed=args.seed,
        verbose=1,
    )
    model.set_logger(configure(str(output), ["stdout", "csv"]))
    model.learn(args.timesteps, progress_bar=args.progress_bar)
    model.save(output / "model.zip")

    eval_env = gym.make(args.env, **env_kwargs)
    successes, distances, strips = [], [], []
    for episode in range(args.eval_episodes):
        obs, info = eval_env.reset(seed=10_000 + episode)
        frames = [obs["observation"]]
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = eval_env.step(action)
            frames.append(obs["observation"])
            done = terminated or truncated
        successes.append(bool(info["is_success"]))
        distances.append(float(info["distance"]))
        step = max(1, len(frames) // 8)
        strips.append(_image_strip(frames[::step], obs["desired_goal"]))
    width = max(strip.shape[1] for strip in strips)
    grid = np.concatenate([np.pad(s, ((0, 6), (0, width - s.shape[1]), (0, 0)), constant_values=255) for s in strips])
    cv2.imwrite(str(output / "rollouts.png"), grid)
    summary = dict(
        env=args.env,
        timesteps=args.timesteps,
        n_updates=model._n_updates,
        success_rate=float(np.mean(successes)),
        mean_final_distance=float(np.mean(distances)),
        output=str(output),
    )
    (output / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``train``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    p_train = commands.add_parser("train", help="Train ContrastiveTD3 on a pixel goal env and write model, logs, images.")
    p_train.add_argument("--env", default="PixelGoalReacher-v0", help="Registered env id.")
    p_train.add_argument("--timesteps", type=int, default=1500, help="Env steps to train for.")
    p_train.add_argument("--output", default="runs/train", help="Folder for model.zip, progress.csv, rollouts.png.")
    p_train.add_argument("--seed", type=int, default=0)
    p_train.add_argument("--image-size", type=int, default=64)
    p_train.add_argument("--episode-length", type=int, default=50, help="Agent steps per episode.")
    p_train.add_argument("--learning-starts", type=int, default=500)
    p_train.add_argument("--buffer-size", type=int, default=100_000)
    p_train.add_argument("--reward-fn", default="cosine_dense", help="Latent reward: cosine_sparse, cosine_dense, ...")
    p_train.add_argument("--eval-episodes", type=int, default=4)
    p_train.add_argument("--progress-bar", action="store_true", help="Show a progress bar (needs tqdm and rich).")
    p_train.set_defaults(func=train)
