"""``sb3-pixgoal eval``: success rate of a saved model on a seeded evaluation set, judged on the true state."""

import argparse
import math
from pathlib import Path
from typing import Any

from sb3_pixgoal.cli.common import (
    ALGOS,
    add_progress_argument,
    check_env_id,
    check_model_fits_env,
    check_output_file,
    env_of_model,
    eval_set_argument,
    image_size_of,
    load_model,
)
from sb3_pixgoal.training.eval_sets import PROTOCOLS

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
    policy = getattr(model, "policy", model)  # a model, or a policy saved alone
    if not hasattr(policy, "predict_with_target_actor"):
        raise ValueError(
            f"--actor {actor} needs a ContrastiveTD3 model (it has a target actor); {type(model).__name__} has none: "
            "leave --actor at 'saved'."
        )
    policy.predict_with_target_actor = actor == "target"


def make_eval_env(env_id: str, true_state: bool, **kwargs: Any) -> Any:
    """
    :param env_id: A registered pixel goal env.
    :param true_state: Observe it through its true state (:class:`~sb3_pixgoal.envs.true_state.TrueStateGoalEnv`).
    :param kwargs: Its constructor kwargs.
    :return: The env.
    """
    import gymnasium as gym

    from sb3_pixgoal.envs.true_state import TrueStateGoalEnv

    env = gym.make(env_id, **kwargs)
    return TrueStateGoalEnv(env) if true_state else env


def evaluate(args: argparse.Namespace) -> dict:
    """
    Evaluate a saved model (or a policy saved alone) on a seeded evaluation set, judged on the true state.

    :param args: Parsed command-line arguments.
    :return: The metrics of ``evaluate_goal_success`` (``success_by_goal`` included), the standard error of the
        success rate (``pairs`` protocol) and the settings (also written to ``--output``).
    """
    from sb3_pixgoal.envs.true_state import observes_true_state
    from sb3_pixgoal.training.callbacks import evaluate_goal_success
    from sb3_pixgoal.training.checkpoints import write_json_atomic
    from sb3_pixgoal.training.eval_sets import (
        eval_set_seeds,
        make_eval_pairs,
        pairs_digest,
        set_sizes,
        success_standard_error,
    )

    if args.n_parallel < 1:
        raise ValueError(f"--n-parallel must be >= 1, got {args.n_parallel}.")
    if args.output:
        check_output_file(args.output, inputs=[args.model])  # before the evaluation, whose results would be lost
    set_kwargs = dict(n_pairs=args.n_pairs, n_starts=args.n_starts, n_goals=args.n_goals)
    seeds = eval_set_seeds(args.eval_set, args.protocol, **set_kwargs)  # a bad set fails before anything is loaded
    n_pairs = math.prod(len(seed_range) for seed_range in seeds)  # at least, for the benchmark's goals
    if args.env is not None:
        check_env_id(args.env)  # before the model is loaded
    model = load_model(args.model, args.algo, args.device)
    env_id = env_of_model(model, args.model, args.env)
    check_env_id(env_id)
    choose_actor(model, args.actor)
    image_size = args.image_size or image_size_of(model, 64)
    env_kwargs = dict(image_size=image_size)
    if args.episode_length is not None:
        env_kwargs["episode_length"] = args.episode_length
    if args.action_repeat is not None:
        env_kwargs["action_repeat"] = args.action_repeat
    # A true-state control acts on the same env observed through its true state, on the same pairs.
    state = observes_true_state(model.observation_space)
    envs = [make_eval_env(env_id, state, **env_kwargs)]
    check_model_fits_env(model, envs[0], env_id, args.model)
    envs += [make_eval_env(env_id, state, **env_kwargs) for _ in range(min(args.n_parallel, n_pairs) - 1)]
    pairs = make_eval_pairs(envs[0], args.eval_set, args.protocol, **set_kwargs)
    summary: dict[str, Any] = evaluate_goal_success(
        model, envs, pairs, deterministic=not args.stochastic, progress_bar=not args.no_progress
    )
    if args.protocol == "pairs":
        summary["success_rate_se"] = success_standard_error(summary["success_rate"], len(pairs))
    summary.update(
        model=str(args.model),
        algo=args.algo,
        actor=args.actor,
        env=env_id,
        eval_set=args.eval_set,
        protocol=args.protocol,
        **set_sizes(args.protocol, **set_kwargs),
        eval_pairs=pairs_digest(pairs),
        **env_kwargs,
    )
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(args.output, summary)
        summary["output"] = str(args.output)
    return summary


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``eval``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    parser = commands.add_parser(
        "eval",
        help="Evaluate a saved model on a seeded evaluation set (dev or test); write a JSON summary.",
        description="Success rate (true state, final step) of a saved model or policy on a seeded evaluation set.",
    )
    parser.add_argument("model", help="Saved model (.zip, from model.save) or policy (from model.policy.save).")
    parser.add_argument("--algo", default="contrastive_td3", choices=sorted(ALGOS), help="Class that loads the model.")
    parser.add_argument(
        "--actor",
        default="saved",
        choices=ACTORS,
        help="ContrastiveTD3: act with the online or the target (Polyak-averaged) actor; 'saved' keeps the model's "
        "predict_with_target_actor.",
    )
    parser.add_argument(
        "--env",
        default=None,
        help="Registered env id (default: the one the model records; a model that records none needs it).",
    )
    parser.add_argument(
        "--eval-set",
        default="dev",
        type=eval_set_argument,
        help="dev (development: curves and config choices), test (held out: published figures) or the first seed "
        "of a custom set.",
    )
    parser.add_argument(
        "--protocol",
        default="pairs",
        choices=PROTOCOLS,
        help="pairs: --n-pairs pairs, each with its own goal; paper: --n-goals goals x --n-starts starts; benchmark: the "
        "env's fixed goals (RoboYoga's 12 poses) x --n-starts starts, with the success of each goal.",
    )
    parser.add_argument("--n-pairs", type=int, default=100, help="Pairs of the pairs protocol.")
    parser.add_argument("--n-starts", type=int, default=10, help="Starts of the paper (paper: 10) and benchmark protocols.")
    parser.add_argument("--n-goals", type=int, default=10, help="Goal states of the paper protocol (paper: 10).")
    parser.add_argument("--image-size", type=int, default=None, help="Frame side (default: the model's).")
    parser.add_argument("--episode-length", type=int, default=None, help="Agent steps per episode (default: the env's).")
    parser.add_argument(
        "--action-repeat", type=int, default=None, help="Control steps per action (default: the env's, 10; FetchReach 1)."
    )
    parser.add_argument("--n-parallel", type=int, default=10, help="Episodes run in lockstep (batched predict).")
    parser.add_argument("--stochastic", action="store_true", help="Sample actions instead of deterministic ones.")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--output", default="eval.json", help="JSON summary file ('' for none).")
    add_progress_argument(parser)
    parser.set_defaults(func=evaluate)
