"""``sb3-pixgoal collect``: an offline dataset of rendered episodes with true states (see ``data/datasets.py``)."""

import argparse
from pathlib import Path

import numpy as np

from sb3_pixgoal.cli.common import add_progress_argument


def collect(args: argparse.Namespace) -> dict:
    """
    Roll out a random policy (or a saved model, with Gaussian action noise) and write the episodes as a dataset.

    :param args: Parsed command-line arguments.
    :return: A summary: file, shapes, env.
    """
    from sb3_pixgoal.cli.common import check_model_fits_env, check_output_file, load_model, make_env
    from sb3_pixgoal.data.datasets import collect_dataset, save_dataset

    check_output_file(args.output, inputs=[args.model] if args.model else [])
    repeat = {} if args.action_repeat is None else dict(action_repeat=args.action_repeat)
    env = make_env(args.env, image_size=args.image_size, episode_length=args.episode_length, **repeat)
    policy = None
    if args.model:
        model = load_model(args.model, args.algo, args.device)
        check_model_fits_env(model, env, args.env, args.model)
        rng = np.random.default_rng(args.seed)

        def policy(obs: dict[str, np.ndarray]) -> np.ndarray:
            action, _ = model.predict(obs, deterministic=True)
            noise = rng.normal(0.0, args.noise, size=action.shape)
            return np.clip(action + noise, env.action_space.low, env.action_space.high).astype(np.float32)

    data = collect_dataset(env, args.episodes, policy, seed=args.seed, progress_bar=not args.no_progress)
    output = Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    save_dataset(str(output), **data)
    return dict(
        output=str(output),
        env=data["env_id"],
        policy=args.model or "random",
        episodes=args.episodes,
        frames=list(data["frames"].shape),
        actions=list(data["actions"].shape),
        states=list(data["states"].shape),
    )


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``collect``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    parser = commands.add_parser(
        "collect",
        help="Collect an offline dataset (npz) of frames, actions and true states.",
        description="Roll out a random policy (default) or a saved model and write frames, actions, true states and "
        "goals of every episode to one .npz (format: sb3_pixgoal.data.datasets).",
    )
    parser.add_argument("--env", default="PixelGoalPointMass-v0", help="Registered env id.")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--episode-length", type=int, default=50, help="Agent steps per episode.")
    parser.add_argument(
        "--action-repeat", type=int, default=None, help="Control steps per action (default: the env's, 10; FetchReach 1)."
    )
    parser.add_argument("--model", default=None, help="Saved model to act with (default: uniformly random actions).")
    parser.add_argument("--algo", default="contrastive_td3", help="Class that loads --model (see `eval --help`).")
    parser.add_argument("--noise", type=float, default=0.1, help="Std of the Gaussian noise added to --model actions.")
    parser.add_argument("--seed", type=int, default=0, help="Episode e is reset with seed + e.")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--output", default="data/dataset.npz", help="Output .npz.")
    add_progress_argument(parser)
    parser.set_defaults(func=collect)
