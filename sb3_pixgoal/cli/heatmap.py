"""``sb3-pixgoal heatmap``: the paper's Figure 1, latent distance to a goal image over the true (x, y) of point_mass."""

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_pixgoal.cli.common import add_encoder_arguments, add_progress_argument, encoder_from_args


def latent_distances(latents: th.Tensor, goal_latent: th.Tensor) -> dict[str, np.ndarray]:
    """
    :param latents: ``(N, d)`` latents.
    :param goal_latent: ``(d,)`` latent of the goal.
    :return: ``l2`` (Euclidean) and ``cosine`` (``1 - cos``) distances to the goal, ``(N,)`` each.
    """
    l2 = th.linalg.vector_norm(latents - goal_latent, dim=1)
    cosine = 1.0 - th.nn.functional.cosine_similarity(latents, goal_latent[None], dim=1)
    return dict(l2=l2.numpy(), cosine=cosine.numpy())


def policy_actions(model: Any, frames: np.ndarray, goal_frame: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """
    :param model: A loaded model with SB3's ``predict``.
    :param frames: ``(N, C, H, W)`` current frames, the mass at rest: any image key of the model's space beyond
        the goal env's gets them too, as every frame of a scene at rest is the same.
    :param goal_frame: ``(C, H, W)`` goal image.
    :param batch_size: Frames per ``predict`` call.
    :return: ``(N, act_dim)`` deterministic actions towards ``goal_frame``.
    """
    actions = []
    for start in range(0, len(frames), batch_size):
        batch = frames[start : start + batch_size]
        goals = np.repeat(goal_frame[None], len(batch), axis=0)
        obs = {key: batch for key in model.observation_space.spaces}
        obs["desired_goal"] = goals
        actions.append(model.predict(obs, deterministic=True)[0])
    return np.concatenate(actions)


def plot_heatmap(
    path: str,
    goal_frame: np.ndarray,
    goal_state: np.ndarray,
    states: np.ndarray,
    distances: dict[str, np.ndarray],
    actions: np.ndarray | None = None,
) -> None:
    """
    Goal image, then one scatter panel per distance: each rendered position coloured by its latent distance; then,
    if ``actions`` is given, the policy's action at each position as an arrow.

    :param path: Output PNG.
    :param goal_frame: ``(C, H, W)`` goal image.
    :param goal_state: ``(2,)`` goal position.
    :param states: ``(N, 2)`` rendered positions.
    :param distances: Name -> ``(N,)`` latent distances to the goal.
    :param actions: ``(N, 2)`` actions at ``states`` (the first 300 are drawn), or None.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_panels = 1 + len(distances) + (actions is not None)
    fig, axes = plt.subplots(1, n_panels, figsize=(4.2 * n_panels, 4), constrained_layout=True)
    axes[0].imshow(goal_frame.transpose(1, 2, 0))
    axes[0].set_title(f"goal ({goal_state[0]:+.2f}, {goal_state[1]:+.2f})")
    axes[0].axis("off")

    def finish_panel(ax: Any, title: str) -> None:
        ax.scatter(*goal_state[:2], marker="*", s=250, c="red", edgecolors="white", label="goal")
        ax.set_title(title)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_aspect("equal")
        ax.legend(loc="upper right", fontsize=8)

    for ax, (name, values) in zip(axes[1 : 1 + len(distances)], distances.items(), strict=True):
        points = ax.scatter(states[:, 0], states[:, 1], c=values, cmap="viridis", s=12)
        finish_panel(ax, f"latent {name} distance to the goal")
        fig.colorbar(points, ax=ax, shrink=0.85)
    if actions is not None:
        shown = slice(0, 300)  # more arrows than that hide each other
        axes[-1].quiver(*states[shown].T, *actions[shown].T, angles="xy", scale_units="xy", scale=25.0, width=0.004)
        finish_panel(axes[-1], "policy action at rest (1.0 = 0.04 m)")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def heatmap(args: argparse.Namespace) -> dict:
    """
    Render ``n_points`` random positions of point_mass, encode them and the goal image, and plot latent distance
    against the true position; report how well latent distance ranks true distance. With ``--actions``, also plot
    the model's action at each position and report how well it points at the goal.

    :param args: Parsed command-line arguments.
    :return: Correlations of latent with true distance (Pearson and Spearman), the goal, the file; with
        ``--actions``, the mean cosine between action and goal direction (``action_to_goal_cosine``, over the
        positions outside the success radius) and the mean action norm within 0.05 m of the goal.
    """
    from tqdm.auto import tqdm

    from sb3_pixgoal.cli.common import check_model_fits_env, check_output_file, load_model, make_env
    from sb3_pixgoal.data.goal_subsets import encode_frames

    check_output_file(args.output, inputs=[path for path in (args.model, args.encoder) if path])
    if args.actions and not args.model:
        raise ValueError("--actions plots a policy: give --model (a ContrastiveTD3 .zip), not --encoder.")
    env = make_env(args.env, image_size=args.image_size)
    model = None
    if args.model:  # loaded once, for its reward encoder and its actions
        model = load_model(args.model, "contrastive_td3", args.device)
        check_model_fits_env(model, env, args.env, args.model)
    encode = model.policy.reward_latents if model is not None else encoder_from_args(args)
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
    # the env's own distance: the one its success thresholds (the benchmark's error on the pose envs)
    true_distance = env.unwrapped.compute_distance(states_array, np.broadcast_to(goal_state, states_array.shape))
    summary: dict = dict(env=args.env, n_points=args.n_points, goal_state=goal_state.tolist())
    actions = None
    if model is not None:
        actions = policy_actions(model, np.stack(frames), goal_frame)
        if actions.shape[1] != states_array.shape[1]:
            raise ValueError(f"--actions needs actions in the state's (x, y) axes; got {actions.shape[1]}-d actions.")
        to_goal = goal_state - states_array
        outside = true_distance > env.unwrapped.distance_threshold
        cosine = np.sum(actions * to_goal, axis=1) / np.maximum(
            np.linalg.norm(actions, axis=1) * np.linalg.norm(to_goal, axis=1), 1e-12
        )
        near = true_distance < 0.05
        summary["action_to_goal_cosine"] = float(cosine[outside].mean()) if outside.any() else None
        summary["action_norm_near_goal"] = float(np.linalg.norm(actions[near], axis=1).mean()) if near.any() else None
    output = Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    plot_heatmap(str(output), goal_frame, goal_state, states_array, distances, actions)
    summary["output"] = str(output)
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
    parser.add_argument("--actions", action="store_true", help="Also plot the --model's action at each position.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default="heatmap.png", help="Output PNG.")
    add_progress_argument(parser)
    parser.set_defaults(func=heatmap)
