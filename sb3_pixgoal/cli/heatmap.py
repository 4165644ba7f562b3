"""``sb3-pixgoal heatmap``: the paper's Figure 1, latent distance to a goal image over the true (x, y) of point_mass."""

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch as th


def add_encoder_arguments(parser: argparse.ArgumentParser) -> None:
    """
    Add ``--model`` / ``--encoder`` (one required) and ``--device``.

    :param parser: A subcommand's parser.
    """
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", help="ContrastiveTD3 .zip: its reward encoder (policy.encode_target) is used.")
    source.add_argument("--encoder", help="PixelEncoder .pt saved by save_pixel_encoder (e.g. `pretrain-encoder`).")
    parser.add_argument("--device", default="cpu")


def encoder_from_args(args: argparse.Namespace) -> Callable[[th.Tensor], th.Tensor]:
    """
    :param args: Parsed arguments with ``model``, ``encoder`` and ``device``.
    :return: ``encode(frames) -> latents`` for uint8 ``(N, C, H, W)`` frames.
    """
    if args.model:
        from sb3_pixgoal.cli.evaluate import load_model

        return load_model(args.model, "contrastive_td3", args.device).policy.encode_target
    from sb3_pixgoal.common.encoders import load_pixel_encoder

    return load_pixel_encoder(args.encoder, device=args.device)


def latent_distances(latents: th.Tensor, goal_latent: th.Tensor) -> dict[str, np.ndarray]:
    """
    :param latents: ``(N, d)`` latents.
    :param goal_latent: ``(d,)`` latent of the goal.
    :return: ``l2`` (Euclidean) and ``cosine`` (``1 - cos``) distances to the goal, ``(N,)`` each.
    """
    l2 = th.linalg.vector_norm(latents - goal_latent, dim=1)
    cosine = 1.0 - th.nn.functional.cosine_similarity(latents, goal_latent[None], dim=1)
    return dict(l2=l2.numpy(), cosine=cosine.numpy())


def plot_heatmap(
    path: str, goal_frame: np.ndarray, goal_state: np.ndarray, states: np.ndarray, distances: dict[str, np.ndarray]
) -> None:
    """
    Goal image, then one scatter panel per distance: each rendered position coloured by its latent distance.

    :param path: Output PNG.
    :param goal_frame: ``(C, H, W)`` goal image.
    :param goal_state: ``(2,)`` goal position.
    :param states: ``(N, 2)`` rendered positions.
    :param distances: Name -> ``(N,)`` latent distances to the goal.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 1 + len(distances), figsize=(4.2 * (1 + len(distances)), 4), constrained_layout=True)
    axes[0].imshow(goal_frame.transpose(1, 2, 0))
    axes[0].set_title(f"goal ({goal_state[0]:+.2f}, {goal_state[1]:+.2f})")
    axes[0].axis("off")
    for ax, (name, values) in zip(axes[1:], distances.items(), strict=True):
        points = ax.scatter(states[:, 0], states[:, 1], c=values, cmap="viridis", s=12)
        ax.scatter(*goal_state[:2], marker="*", s=250, c="red", edgecolors="white", label="goal")
        ax.set_title(f"latent {name} distance to the goal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_aspect("equal")
        ax.legend(loc="upper right", fontsize=8)
        fig.colorbar(points, ax=ax, shrink=0.85)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def heatmap(args: argparse.Namespace) -> dict:
    """
    Render ``n_points`` random positions of point_mass, encode them and the goal image, and plot latent distance
    against the true position; report how well latent distance ranks true distance.

    :param args: Parsed command-line arguments.
    :return: Correlations of latent with true distance (Pearson and Spearman), the goal, the file.
    """
    import gymnasium as gym
    from tqdm.auto import tqdm

    import sb3_pixgoal  # noqa: F401  (registers the envs)
    from sb3_pixgoal.common.goal_selection import encode_frames

    encode = encoder_from_args(args)
    env = gym.make(args.env, image_size=args.image_size)
    if args.goal_x is not None or args.goal_y is not None:
        if args.goal_x is None or args.goal_y is None:
            raise ValueError("Give both --goal-x and --goal-y, or neither (the seeded env's first goal).")
        goal_state = np.array([args.goal_x, args.goal_y])
    else:
        goal_state = env.reset(seed=args.seed)[1]["goal_state"]
    obs, info = env.reset(seed=args.seed, options={"goal_state": goal_state})
    goal_frame, goal_state = obs["desired_goal"], info["goal_state"]
    frames, states = [], []
    for _ in tqdm(range(args.n_points), desc="render", unit="point", disable=args.no_progress):
        obs, info = env.reset(options={"goal_state": goal_state})  # a fresh random start; the RNG continues
        frames.append(obs["observation"])
        states.append(info["state"])
    states_array = np.stack(states)
    latents = encode_frames(encode, np.stack([goal_frame, *frames]), device=args.device)
    distances = latent_distances(latents[1:], latents[0])
    true_distance = np.linalg.norm(states_array - goal_state, axis=1)
    output = Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    plot_heatmap(str(output), goal_frame, goal_state, states_array, distances)
    summary: dict = dict(output=str(output), env=args.env, n_points=args.n_points, goal_state=goal_state.tolist())
    for name, values in distances.items():
        summary[f"pearson_{name}"] = _correlation(values, true_distance)
        summary[f"spearman_{name}"] = _correlation(_ranks(values), _ranks(true_distance))
    return summary


def _ranks(values: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(values)).astype(np.float64)


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    # A collapsed encoder gives constant distances: report 0 rather than NaN.
    if np.std(a) == 0 or np.std(b) == 0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``heatmap``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    parser = commands.add_parser(
        "heatmap",
        help="Paper Figure 1: latent distance to a goal image over the true (x, y) of point_mass (PNG).",
        description="Render many random point_mass positions, colour each true (x, y) by its latent l2 and cosine "
        "distance to a goal image, and report the correlation of latent with true distance.",
    )
    add_encoder_arguments(parser)
    parser.add_argument("--env", default="PixelGoalPointMass-v0", help="A 2-d (x, y) env: point_mass.")
    parser.add_argument("--image-size", type=int, default=64, help="Must match the encoder.")
    parser.add_argument("--n-points", type=int, default=2000, help="Random positions rendered.")
    parser.add_argument("--goal-x", type=float, default=None, help="Goal x (default: the seeded env's first goal).")
    parser.add_argument("--goal-y", type=float, default=None, help="Goal y.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default="heatmap.png", help="Output PNG.")
    parser.add_argument("--no-progress", action="store_true", help="Hide the progress bar.")
    parser.set_defaults(func=heatmap)
