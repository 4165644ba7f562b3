"""``sb3-pixgoal eval``: success rate of a saved model on the fixed, seeded evaluation set (paper III.D)."""

import argparse
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pixgoal.cli.common import ALGOS, add_progress_argument, check_env_id, check_model_fits_env, image_size_of, load_model

#: ``--actor`` choices: the model's own ``predict_with_target_actor``, or an override (see :func:`choose_actor`).
ACTORS = ("saved", "online", "target")

#: ``custom_objects`` that load an off-policy model for prediction only.
PREDICT_ONLY: dict[str, Any] = dict(replay_buffer_class=None, replay_buffer_kwargs={}, buffer_size=1)


def choose_actor(model: Any, actor: str) -> None:
    """
    Make a ContrastiveTD3 model act with its online or its target (Polyak-averaged) actor.

    :param model: A loaded model.
    :param actor: ``"saved"`` keeps the model's own setting (``predict_with_target_actor``), ``"online"`` or
        ``"target"`` override it.
    """
    if actor == "saved":
        return
    policy = getattr(model, "policy", None)
    if not hasattr(policy, "predict_with_target_actor"):
        raise ValueError(
            f"--actor {actor} needs a ContrastiveTD3 model (it has a target actor); {type(model).__name__} has none: "
            "leave --actor at 'saved'."
        )
    policy.predict_with_target_actor = actor == "target"


def pairs_digest(pairs: list[tuple[np.ndarray, np.ndarray]]) -> str:
    """A short hash of the evaluation set, to check that two evaluations used the same (start, goal) pairs."""
    data = np.stack([np.concatenate([start, goal]) for start, goal in pairs]).astype(np.float64)
    return hashlib.sha1(data.tobytes()).hexdigest()[:16]


def evaluate(args: argparse.Namespace) -> dict:
    """
    Evaluate a saved model on ``n_starts x n_goals`` seeded (start, goal) pairs, judged on the true state.

    :param args: Parsed command-line arguments.
    :return: The metrics of ``evaluate_goal_success`` (``success_by_goal`` included) and the run's settings
        (also written to ``--output``).
    """
    import gymnasium as gym

    from sb3_pixgoal.common.callbacks import evaluate_goal_success, make_eval_pairs

    if min(args.n_starts, args.n_goals, args.n_parallel) < 1:
        counts = f"{args.n_starts}, {args.n_goals} and {args.n_parallel}"
        raise ValueError(f"--n-starts, --n-goals and --n-parallel must be >= 1, got {counts}.")
    check_env_id(args.env)
    model = load_model(args.model, args.algo, args.device)
    choose_actor(model, args.actor)
    image_size = args.image_size or image_size_of(model, 64)
    env_kwargs = dict(image_size=image_size, episode_length=args.episode_length)
    if args.action_repeat is not None:
        env_kwargs["action_repeat"] = args.action_repeat
    n_parallel = min(args.n_parallel, args.n_starts * args.n_goals)
    envs = [gym.make(args.env, **env_kwargs) for _ in range(n_parallel)]
    check_model_fits_env(model, envs[0], args.env)
    pairs = make_eval_pairs(envs[0], args.n_starts, args.n_goals, args.seed)
    summary: dict[str, Any] = evaluate_goal_success(
        model, envs, pairs, deterministic=not args.stochastic, progress_bar=not args.no_progress
    )
    summary.update(
        model=str(args.model),
        algo=args.algo,
        actor=args.actor,
        env=args.env,
        seed=args.seed,
        n_starts=args.n_starts,
        n_goals=args.n_goals,
        eval_set=pairs_digest(pairs),
        **env_kwargs,
    )
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(json.dumps(summary, indent=2))
        summary["output"] = str(args.output)
    return summary


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``eval``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    parser = commands.add_parser(
        "eval",
        help="Evaluate a saved model on the fixed, seeded (start, goal) set; write a JSON summary.",
        description="Success rate (true state, final step) of a saved model on n_starts x n_goals seeded pairs.",
    )
    parser.add_argument("model", help="Saved model (.zip).")
    parser.add_argument("--algo", default="contrastive_td3", choices=sorted(ALGOS), help="Class that loads the model.")
    parser.add_argument(
        "--actor",
        default="saved",
        choices=ACTORS,
        help="ContrastiveTD3: act with the online or the target (Polyak-averaged) actor; 'saved' keeps the model's "
        "predict_with_target_actor.",
    )
    parser.add_argument("--env", default="PixelGoalReacher-v0", help="Registered env id.")
    parser.add_argument("--n-starts", type=int, default=10, help="Seeded start states (paper: 10).")
    parser.add_argument("--n-goals", type=int, default=10, help="Seeded goal states (paper: 10).")
    parser.add_argument("--seed", type=int, default=0, help="Seed of the evaluation set.")
    parser.add_argument("--image-size", type=int, default=None, help="Frame side (default: the model's).")
    parser.add_argument("--episode-length", type=int, default=50, help="Agent steps per episode.")
    parser.add_argument(
        "--action-repeat", type=int, default=None, help="Control steps per action (default: the env's, 10; FetchReach 1)."
    )
    parser.add_argument("--n-parallel", type=int, default=10, help="Episodes run in lockstep (batched predict).")
    parser.add_argument("--stochastic", action="store_true", help="Sample actions instead of deterministic ones.")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--output", default="eval.json", help="JSON summary file ('' for none).")
    add_progress_argument(parser)
    parser.set_defaults(func=evaluate)
