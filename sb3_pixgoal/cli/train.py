"""``sb3-pixgoal train``: train ContrastiveTD3 into a folder that belongs to one run, resumable from its checkpoints."""

import argparse
import ast
import datetime
import hashlib
import json
import os
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pixgoal.cli.common import add_progress_argument

#: Env steps of a run without ``--timesteps`` whose zoo entry gives no ``n_timesteps``.
DEFAULT_TIMESTEPS = 1500
#: What a training run writes into its output folder; a folder that holds any of them holds a run.
RUN_FILES = (
    "args.json", "checkpoints", "model.zip", "best_model.zip", "progress.csv", "evaluations.jsonl", "summary.json",
    "rollouts.png", "log.txt", "progress.json",
)  # fmt: skip
TENSORBOARD_PREFIX = "events.out.tfevents."
#: Parsed arguments that are not settings of the run.
NOT_SAVED = ("func", "defaults", "resume", "overwrite", "no_progress", "debug", "command")


def _image_strip(frames: list[np.ndarray], goal: np.ndarray, scale: int = 3) -> np.ndarray:
    """Goal frame, a gap, then the agent's frames; channel-first RGB in, HWC BGR out (for cv2)."""
    gap = np.full((goal.shape[1], 4, 3), 255, np.uint8)
    tiles = [goal.transpose(1, 2, 0), gap] + [frame.transpose(1, 2, 0) for frame in frames]
    strip = np.concatenate(tiles, axis=1)[:, :, ::-1]
    return np.kron(strip, np.ones((scale, scale, 1), np.uint8))


def _policy_kwargs(text: str) -> dict[str, Any]:
    """Parse ``--policy-kwargs``: a Python dict literal (no calls: ``{"net_arch": [32, 32]}``, not ``dict(...)``)."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError) as error:
        raise ValueError(f"--policy-kwargs must be a Python dict literal, got {text!r}: {error}") from error
    if not isinstance(value, dict):
        raise ValueError(f"--policy-kwargs must be a dict literal, got {text!r}.")
    return value


def run_identity(settings: dict[str, Any]) -> str:
    """
    :param settings: A run's saved settings (``args.json``).
    :return: A hash of everything that defines the run: its flags, the zoo entry it read, its seed and start time.
        The length (``timesteps``, which ``--resume`` may extend) and the folder (which may be moved) are left out.
    """
    defining = {key: value for key, value in settings.items() if key not in ("timesteps", "output", "run_id")}
    return hashlib.sha256(json.dumps(defining, sort_keys=True, default=str).encode()).hexdigest()[:16]


def run_files(folder: Path) -> list[str]:
    """
    :param folder: An output folder.
    :return: The files in it that a training run writes (none: the folder holds no run).
    """
    if not folder.is_dir():
        return []
    return sorted(name for name in os.listdir(folder) if name in RUN_FILES or name.startswith(TENSORBOARD_PREFIX))


def remove_run_files(folder: Path) -> None:
    """
    :param folder: An output folder whose run ``--overwrite`` replaces.
    """
    for name in run_files(folder):
        if (folder / name).is_dir():
            shutil.rmtree(folder / name)
        else:
            (folder / name).unlink()


def new_run_settings(args: argparse.Namespace) -> dict[str, Any]:
    """
    :param args: Parsed arguments of a new run.
    :return: Its settings, to be saved as ``args.json``: the flags, the zoo entry as read now (a resume uses this
        copy, whatever the YAML says by then), the start time and the resulting ``run_id``.
    :raises FileExistsError: If ``--output`` holds another run and ``--overwrite`` is not given.
    """
    from sb3_pixgoal.cli.common import check_env_id
    from sb3_pixgoal.zoo_config import read_zoo_entry

    found = run_files(Path(args.output))
    if found and not args.overwrite:
        raise FileExistsError(
            f"{args.output} already holds a run ({', '.join(found)}): continue it with "
            f"`sb3-pixgoal train --resume {args.output}`, or pass --overwrite to replace it."
        )
    check_env_id(args.env)
    settings = {key: value for key, value in vars(args).items() if key not in NOT_SAVED}
    settings["zoo_entry"] = {} if args.config == "none" else read_zoo_entry(args.env, args.config)
    zoo_length = int(float(settings["zoo_entry"].get("n_timesteps", DEFAULT_TIMESTEPS)))  # YAML may write 2e4
    settings["timesteps"] = zoo_length if args.timesteps is None else args.timesteps
    settings["started_at"] = datetime.datetime.now(datetime.timezone.utc).isoformat()
    settings["run_id"] = run_identity(settings)
    return settings


def resumed_run_settings(args: argparse.Namespace) -> dict[str, Any]:
    """
    :param args: Parsed arguments with ``--resume DIR``.
    :return: The settings saved in ``DIR/args.json``, checked against the ``run_id`` they were saved with.
    :raises FileNotFoundError: If DIR holds no run.
    :raises ValueError: If ``args.json`` is damaged or edited, or a flag other than ``--timesteps`` and
        ``--no-progress`` is given (the saved settings define the run).
    """
    folder = Path(args.resume)
    path = folder / "args.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"{folder} holds no run (no args.json): --resume takes the --output folder of an earlier `sb3-pixgoal train`."
        )
    try:
        settings = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is damaged ({error}): the run cannot be resumed; start a new one.") from error
    if not isinstance(settings, dict) or settings.get("run_id") != run_identity(settings):
        raise ValueError(
            f"{path} does not match the run it was written for (edited, or written by another version of sb3-pixgoal): "
            "restore it, or start a new run with --output."
        )
    given = [f"--{dest.replace('_', '-')}" for dest, default in args.defaults.items() if getattr(args, dest) != default]
    given = [flag for flag in given if flag not in ("--resume", "--timesteps", "--no-progress")]
    if given:
        raise ValueError(
            f"--resume continues {folder} with the settings it was started with, so {' '.join(given)} cannot apply: "
            "drop them (only --timesteps extends a run), or start a new run with --output."
        )
    return {**settings, "output": str(folder)}


def _hyperparams(settings: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The run's zoo entry, then the flags given explicitly on top."""
    from sb3_pixgoal.zoo_config import parse_zoo_entry

    hyperparams, env_kwargs = parse_zoo_entry(settings["zoo_entry"])
    for key in ("learning_starts", "buffer_size", "batch_size"):
        if settings[key] is not None:
            hyperparams[key] = settings[key]
    if settings["reward_fn"] is not None:
        hyperparams["replay_buffer_kwargs"] = {
            **hyperparams.get("replay_buffer_kwargs", {}),
            "reward_fn": settings["reward_fn"],
        }
    policy_kwargs = _policy_kwargs(settings["policy_kwargs"])
    if policy_kwargs:
        hyperparams["policy_kwargs"] = {**hyperparams.get("policy_kwargs", {}), **policy_kwargs}
    for key in ("image_size", "episode_length"):
        if settings[key] is not None:
            env_kwargs[key] = settings[key]
    return hyperparams, env_kwargs


def _log_formats(text: str) -> list[str]:
    """``--log-formats``, with tensorboard dropped (and said so) where the package is missing."""
    formats = [name.strip() for name in text.split(",") if name.strip()]
    if "tensorboard" in formats:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            print("tensorboard is not installed (pip install tensorboard): writing no TensorBoard logs")
            formats.remove("tensorboard")
    return formats


def train(args: argparse.Namespace) -> dict:
    """
    Train ContrastiveTD3 on a pixel goal env, score the final model on the development set (``--n-eval`` pairs) and
    draw a few of its episodes into ``rollouts.png``.

    The output folder belongs to one run: a new run refuses a folder that holds another (unless ``--overwrite``),
    and ``--resume`` continues the run with the settings saved in its ``args.json``, from its newest complete
    checkpoint (``--checkpoint-freq``) of the same ``run_id``; ``--timesteps`` then sets a new length.

    :param args: Parsed command-line arguments.
    :return: A summary (also written to ``summary.json``).
    """
    import cv2

    from sb3_pixgoal import ContrastiveTD3
    from sb3_pixgoal.cli.common import make_env
    from sb3_pixgoal.common.callbacks import rollout_episode
    from sb3_pixgoal.common.checkpoints import write_json_atomic
    from sb3_pixgoal.common.eval_sets import success_standard_error
    from sb3_pixgoal.common.training import build_or_resume, learn_to, run_callbacks, set_run_logger
    from sb3_pixgoal.zoo_config import apply_zoo_action_noise, parse_env_wrapper

    settings = resumed_run_settings(args) if args.resume else new_run_settings(args)
    output, run_id = Path(settings["output"]), settings["run_id"]
    hyperparams, env_kwargs = _hyperparams(settings)
    env = make_env(settings["env"], **env_kwargs)
    # The zoo entry's env_wrapper (rl-zoo3's key) wraps the training env; the evaluations keep the env's own goals.
    wrap = parse_env_wrapper(settings["zoo_entry"].get("env_wrapper"))
    if wrap is not None:
        env = wrap(env)

    def build() -> ContrastiveTD3:
        kwargs = apply_zoo_action_noise(hyperparams, env.action_space)
        return ContrastiveTD3("MultiInputPolicy", env, seed=settings["seed"], verbose=1, **kwargs)

    model, resumed, notices = build_or_resume(output, env, build, resume=args.resume is not None, run_id=run_id)
    resumed_from, buffer_size_at_resume = (model.num_timesteps, model.replay_buffer.size()) if resumed else (None, None)
    timesteps = settings["timesteps"]
    if args.resume and args.timesteps is not None and args.timesteps != timesteps:
        if args.timesteps <= model.num_timesteps:
            raise ValueError(
                f"--timesteps {args.timesteps}: the run in {output} is at {model.num_timesteps} steps already; "
                "give more steps to extend it."
            )
        change = "Extending" if args.timesteps > timesteps else "Shortening"
        notices.append(f"{change} the run in {output} from {timesteps} to {args.timesteps} env steps")
        timesteps = args.timesteps
    # Everything is checked: only now is the folder written, and the resume told about (on stderr: stdout ends with
    # the JSON summary).
    for notice in notices:
        print(notice, file=sys.stderr, flush=True)
    if not args.resume:
        remove_run_files(output)  # an earlier run's files, with --overwrite (refused without it)
        output.mkdir(parents=True, exist_ok=True)
    write_json_atomic(str(output / "args.json"), {**settings, "timesteps": timesteps})

    set_run_logger(model, output, _log_formats(settings["log_formats"]), resumed=args.resume is not None)
    callbacks, evaluation = run_callbacks(
        output,
        settings["checkpoint_freq"],
        settings["checkpoint_keep"],
        run_id,
        eval_env=settings["env"],
        eval_freq=settings["eval_freq"],
        eval_set="dev",
        n_pairs=settings["n_eval"],
        env_kwargs=env_kwargs,
    )
    learn_to(model, timesteps, callbacks, resumed, progress_bar=not args.no_progress)
    model.save(output / "model.zip")
    assert evaluation is not None
    # The summary's success is the default evaluation of the final model, not a handful of rollouts.
    last = evaluation.evaluations[-1] if evaluation.evaluations else None
    final = last if last is not None and last["timesteps"] == model.num_timesteps else evaluation.evaluate()

    strips = []
    for episode in range(settings["eval_episodes"]):
        start, goal = evaluation.pairs[episode % len(evaluation.pairs)]
        options = {"start_state": start, "goal_state": goal}
        observations, _ = rollout_episode(model, evaluation.envs[0], options=options)
        frames = [obs["observation"] for obs in observations]
        strips.append(_image_strip(frames[:: max(1, len(frames) // 8)], observations[-1]["desired_goal"]))
    if strips:
        width = max(strip.shape[1] for strip in strips)
        grid = np.concatenate([np.pad(s, ((0, 6), (0, width - s.shape[1]), (0, 0)), constant_values=255) for s in strips])
        cv2.imwrite(str(output / "rollouts.png"), grid)
    summary = dict(
        env=settings["env"],
        run_id=run_id,
        timesteps=timesteps,
        num_timesteps=model.num_timesteps,
        n_updates=model._n_updates,
        resumed_from=resumed_from,
        replay_buffer_size_at_resume=buffer_size_at_resume,
        success_rate=final["success_rate"],
        success_rate_se=success_standard_error(final["success_rate"], final["n_episodes"]),
        final_distance=final["final_distance"],
        eval_set=final["eval_set"],
        eval_pairs=final["n_episodes"],
        output=str(output),
    )
    (output / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _int_at_least(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    return parse


_positive_int, _non_negative_int = _int_at_least(1), _int_at_least(0)


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``train``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    p_train = commands.add_parser(
        "train",
        help="Train ContrastiveTD3 on a pixel goal env and write model, logs, images.",
        description="Train ContrastiveTD3 into an output folder that belongs to this run; --resume continues it. The "
        "zoo entry of --env (--config) gives n_timesteps and every other setting, unless a flag below overrides it.",
    )
    p_train.add_argument("--env", default="PixelGoalReacher-v0", help="Registered env id.")
    p_train.add_argument(
        "--timesteps",
        type=_positive_int,
        default=None,
        help=f"Env steps to train for (default: the zoo entry's n_timesteps, or {DEFAULT_TIMESTEPS} with --config none or "
        "an entry without it); with --resume, the run's new length.",
    )
    p_train.add_argument("--output", default="runs/train", help="Folder for model.zip, progress.csv, rollouts.png.")
    p_train.add_argument(
        "--overwrite", action="store_true", help="Replace the run already in --output (its files are deleted)."
    )
    p_train.add_argument("--seed", type=int, default=0)
    p_train.add_argument(
        "--config",
        default=None,
        help="rl-zoo-style YAML whose entry for --env gives the hyperparameters (default: the shipped "
        "zoo_configs/contrastive_td3.yml; 'none': ContrastiveTD3's defaults). The flags below override it.",
    )
    p_train.add_argument("--image-size", type=int, default=None, help="Frame size (config / env default: 64).")
    p_train.add_argument("--episode-length", type=_positive_int, default=None, help="Agent steps per episode (default 50).")
    p_train.add_argument("--learning-starts", type=_non_negative_int, default=None, help="Env steps before the first update.")
    p_train.add_argument("--buffer-size", type=_positive_int, default=None, help="Replay capacity in transitions.")
    p_train.add_argument(
        "--reward-fn", default=None, help="Latent reward: cosine_sparse, cosine_dense, cosine_sqrt_dense, l2_sparse, ..."
    )
    p_train.add_argument("--batch-size", type=_positive_int, default=None, help="Minibatch size of each gradient step.")
    p_train.add_argument(
        "--eval-freq",
        type=_non_negative_int,
        default=0,
        help="Success-rate evaluation every N steps (0: only the final one, which the summary reports).",
    )
    p_train.add_argument(
        "--n-eval", type=_positive_int, default=100, help="(Start, goal) pairs of each evaluation, from the development set."
    )
    p_train.add_argument(
        "--eval-episodes",
        type=_non_negative_int,
        default=4,
        help="Episodes drawn in rollouts.png (the first pairs of the evaluation).",
    )
    p_train.add_argument("--log-formats", default="stdout,csv,tensorboard", help="SB3 logger formats, comma-separated.")
    p_train.add_argument(
        "--policy-kwargs",
        default="{}",
        help='Policy kwargs as a Python dict literal, e.g. \'{"net_arch": [32, 32], "features_extractor_kwargs": '
        '{"features_dim": 16, "n_filters": [8, 8], "strides": [2, 2]}}\'.',
    )
    p_train.add_argument(
        "--checkpoint-freq",
        type=_non_negative_int,
        default=0,
        help="Checkpoint model + replay buffer every N steps (0: off).",
    )
    p_train.add_argument("--checkpoint-keep", type=_positive_int, default=2, help="Complete checkpoints kept on disk.")
    p_train.add_argument(
        "--resume",
        metavar="DIR",
        default=None,
        help="Continue the run in DIR from its newest complete checkpoint, with its saved settings (only --timesteps "
        "and --no-progress may be given).",
    )
    add_progress_argument(p_train)
    p_train.set_defaults(defaults=vars(p_train.parse_args([])), func=train)
