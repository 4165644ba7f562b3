"""``sb3-pixgoal train``: train ContrastiveTD3 into a folder that belongs to one run, resumable from its checkpoints."""

import argparse
import ast
import contextlib
import datetime
import hashlib
import json
import os
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sb3_pixgoal.cli.common import add_progress_argument
from sb3_pixgoal.cli.final_outputs import final_outputs, missing_outputs, write_final_outputs
from sb3_pixgoal.cli.run_folder import check_output_folder, remove_run_files

#: Env steps of a run without ``--timesteps`` whose zoo entry gives no ``n_timesteps``.
DEFAULT_TIMESTEPS = 1500
#: Parsed arguments that are not settings of the run.
NOT_SAVED = ("func", "resume", "overwrite", "no_progress", "debug", "command")
#: Defaults of the flags whose parser default is None, so that what was typed can be told from what was not.
DEFAULTS: dict[str, Any] = dict(
    env="PixelGoalReacher-v0", output="runs/train", seed=0, eval_freq=0, n_eval=100, eval_episodes=4,
    log_formats="stdout,csv,tensorboard", policy_kwargs="{}", checkpoint_freq=0, checkpoint_keep=2,
)  # fmt: skip
#: The flags that ``--resume`` takes: any other would change the run.
RESUME_FLAGS = ("resume", "timesteps", "no_progress")
#: SB3's logger formats (``stable_baselines3.common.logger.make_output_format``).
LOG_FORMATS = ("stdout", "csv", "log", "json", "tensorboard")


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


def typed_flags(args: argparse.Namespace) -> list[str]:
    """
    :param args: Parsed arguments of ``train``.
    :return: The flags given on the command line (the parser's defaults are None, or False for switches).
    """
    return [
        f"--{dest.replace('_', '-')}"
        for dest, value in vars(args).items()
        if dest not in ("func", "command", "debug") and value is not None and value is not False
    ]


def new_run_settings(args: argparse.Namespace) -> dict[str, Any]:
    """
    :param args: Parsed arguments of a new run.
    :return: Its settings, to be saved as ``args.json``: the flags (their defaults where not given), the zoo entry as
        read now (a resume uses this copy, whatever the YAML says by then), the start time and the resulting
        ``run_id``.
    :raises RunLockedError: If a live run holds ``--output``.
    :raises FileExistsError: If ``--output`` holds another run and ``--overwrite`` is not given, or holds files of no
        run.
    """
    from sb3_pixgoal.cli.common import check_env_id
    from sb3_pixgoal.training.run_lock import check_unlocked
    from sb3_pixgoal.zoo.config import read_zoo_entry

    settings = {
        key: DEFAULTS.get(key) if value is None else value for key, value in vars(args).items() if key not in NOT_SAVED
    }
    check_unlocked(settings["output"])  # a live run first: "already holds a run" would send its user to --resume
    check_output_folder(Path(settings["output"]), args.overwrite)
    check_env_id(settings["env"])
    settings["zoo_entry"] = {} if args.config == "none" else read_zoo_entry(settings["env"], args.config)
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
        ``--no-progress`` is given, whatever its value (the saved settings define the run).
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
    given = [flag for flag in typed_flags(args) if flag[2:].replace("-", "_") not in RESUME_FLAGS]
    if given:
        raise ValueError(
            f"--resume continues {folder} with the settings it was started with, so {' '.join(given)} cannot apply: "
            "drop them (only --timesteps extends a run), or start a new run with --output."
        )
    return {**settings, "output": str(folder)}


def _hyperparams(settings: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The run's zoo entry, then the flags given explicitly on top."""
    from sb3_pixgoal.zoo.config import merge_kwargs, parse_zoo_entry

    hyperparams, env_kwargs = parse_zoo_entry(settings["zoo_entry"])
    for key in ("learning_starts", "buffer_size", "batch_size", "train_freq", "gradient_steps"):
        if settings.get(key) is not None:  # .get: runs saved before a flag existed lack its key
            hyperparams[key] = settings[key]
    if settings["reward_fn"] is not None:
        hyperparams["replay_buffer_kwargs"] = {
            **hyperparams.get("replay_buffer_kwargs", {}),
            "reward_fn": settings["reward_fn"],
        }
    policy_kwargs = _policy_kwargs(settings["policy_kwargs"])
    if policy_kwargs:
        hyperparams["policy_kwargs"] = merge_kwargs(hyperparams.get("policy_kwargs", {}), policy_kwargs)
    for key in ("image_size", "episode_length"):
        if settings[key] is not None:
            env_kwargs[key] = settings[key]
    return hyperparams, env_kwargs


def _log_formats(text: str) -> list[str]:
    """``--log-formats``, checked, with tensorboard dropped (and said so) where the package is missing."""
    formats = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in formats if name not in LOG_FORMATS]
    if unknown:
        raise ValueError(
            f"Unknown --log-formats {', '.join(map(repr, unknown))}: give a comma-separated list of {', '.join(LOG_FORMATS)}."
        )
    if "tensorboard" in formats:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            print("tensorboard is not installed (pip install tensorboard): writing no TensorBoard logs")
            formats.remove("tensorboard")
    return formats


def _final_model(output: Path, env: Any, timesteps: int) -> Any:
    """:return: The ``model.zip`` of a run without checkpoints if it reached ``timesteps``, else None."""
    from sb3_pixgoal.contrastive_td3 import ContrastiveTD3

    if not zipfile.is_zipfile(output / "model.zip"):
        return None
    try:
        model = ContrastiveTD3.load(output / "model.zip", env=env)
    except Exception:  # unreadable: the run is trained again, as after a kill before its first checkpoint
        return None
    return model if model.num_timesteps >= timesteps else None


def _new_length(args: argparse.Namespace, settings: dict[str, Any], model: Any, notices: list[str]) -> int:
    """:return: The run's length: the saved one, or a resume's ``--timesteps`` (said so in ``notices``)."""
    timesteps = settings["timesteps"]
    if args.resume and args.timesteps is not None and args.timesteps != timesteps:
        if args.timesteps <= model.num_timesteps:
            raise ValueError(
                f"--timesteps {args.timesteps}: the run in {settings['output']} is at {model.num_timesteps} steps "
                "already; give more steps to extend it."
            )
        change = "Extending" if args.timesteps > timesteps else "Shortening"
        notices.append(f"{change} the run in {settings['output']} from {timesteps} to {args.timesteps} env steps")
        timesteps = args.timesteps
    return timesteps


def _open_run(
    args: argparse.Namespace, settings: dict[str, Any], env: Any, build: Callable[[], Any], stack: contextlib.ExitStack
) -> tuple[Any, bool, list[str]]:
    """
    Lock the run folder (in ``stack``) and build the model, or resume it.

    :return: The model, whether it was resumed, and what to tell the user, the last notice saying where it starts.
    """
    from sb3_pixgoal.contrastive_td3 import ContrastiveTD3
    from sb3_pixgoal.training.run_lock import run_lock
    from sb3_pixgoal.training.runs import build_or_resume

    output = Path(settings["output"])
    if not args.resume:
        model = build()  # every setting is checked before the folder is touched
        stack.enter_context(run_lock(output))
        check_output_folder(output, args.overwrite)  # again: a run may have ended in it since
        return model, False, []
    stack.enter_context(run_lock(output))  # before its checkpoints are read
    model, resumed, notices = build_or_resume(
        output, env, build, resume=True, algo_class=ContrastiveTD3, run_id=settings["run_id"]
    )
    if not resumed:
        final = _final_model(output, env, settings["timesteps"] if args.timesteps is None else args.timesteps)
        if final is not None:
            return final, True, notices
    return model, resumed, notices


def train(args: argparse.Namespace) -> dict:
    """
    Train ContrastiveTD3 on a pixel goal env, score the final model on the development set (``--n-eval`` pairs) and
    draw a few of its episodes into ``rollouts.png``.

    The output folder belongs to one run, and to one live process: a new run refuses a folder that holds another
    (unless ``--overwrite``) or files of no run, and every start refuses a folder that a live run holds (its lock,
    ``run.lock``). ``--resume`` continues the run with the settings saved in its ``args.json``, from its newest
    complete checkpoint (``--checkpoint-freq``) of the same ``run_id``; ``--timesteps`` then sets a new length. A
    finished run is said to be so, and the final outputs it lacks are written.

    :param args: Parsed command-line arguments.
    :return: A summary (also written to ``summary.json``).
    """
    from sb3_pixgoal.cli.common import make_env
    from sb3_pixgoal.contrastive_td3 import ContrastiveTD3
    from sb3_pixgoal.training.checkpoints import TMP_PREFIX, write_json_atomic
    from sb3_pixgoal.training.runs import learn_to, run_callbacks, set_run_logger
    from sb3_pixgoal.zoo.config import apply_zoo_action_noise, parse_env_wrapper

    settings = resumed_run_settings(args) if args.resume else new_run_settings(args)
    output, run_id = Path(settings["output"]), settings["run_id"]
    formats = _log_formats(settings["log_formats"])
    hyperparams, env_kwargs = _hyperparams(settings)
    env = make_env(settings["env"], **env_kwargs)
    # The zoo entry's env_wrapper (rl-zoo3's key) wraps the training env; the evaluations keep the env's own goals.
    wrap = parse_env_wrapper(settings["zoo_entry"].get("env_wrapper"))
    if wrap is not None:
        env = wrap(env)

    def build() -> ContrastiveTD3:
        kwargs = apply_zoo_action_noise(hyperparams, env.action_space)
        return ContrastiveTD3("MultiInputPolicy", env, seed=settings["seed"], verbose=1, **kwargs)

    with contextlib.ExitStack() as stack:
        model, resumed, notices = _open_run(args, settings, env, build, stack)
        resumed_at = (model.num_timesteps, model.replay_buffer.size()) if resumed else (None, None)
        timesteps = _new_length(args, settings, model, notices)
        finished = resumed and model.num_timesteps >= timesteps
        write = missing_outputs(output, settings, model.num_timesteps) if finished else final_outputs(settings)
        if finished:
            notices[-1] = (
                f"The run in {output} is finished ({model.num_timesteps} env steps): "
                + (f"writing its missing {', '.join(write)}" if write else "nothing to do")
                + f"; extend it with `sb3-pixgoal train --resume {output} --timesteps N`"
            )
        # Everything is checked: only now is the folder written, and the resume told about (on stderr: stdout ends with
        # the JSON summary).
        for notice in notices:
            print(notice, file=sys.stderr, flush=True)
        if finished and not write:
            return json.loads((output / "summary.json").read_text())
        if args.overwrite:
            remove_run_files(output)  # the earlier run's files (refused without --overwrite)
        for name in os.listdir(output):  # files a kill left half written
            if name.startswith(TMP_PREFIX):
                os.remove(output / name)
        try:
            if not finished:
                write_json_atomic(str(output / "args.json"), {**settings, "timesteps": timesteps})
            set_run_logger(model, output, formats, resumed=args.resume is not None)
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
            assert evaluation is not None
            if finished:  # learn() is not called: the evaluation is set up as learn() would
                evaluation.init_callback(model)
                evaluation.on_training_start({}, {})
            learn_to(model, timesteps, callbacks, resumed, progress_bar=not args.no_progress)
            return write_final_outputs(model, evaluation, settings, timesteps, resumed_at, write)
        except KeyboardInterrupt:
            raise KeyboardInterrupt(f"continue the run with `sb3-pixgoal train --resume {output}`") from None
        except OSError as error:
            fix = f"once that is fixed, continue the run with `sb3-pixgoal train --resume {output}`"
            raise OSError(f"{error}; {fix}") from error


def whole_number(text: str) -> int:
    """
    :param text: A count as typed: ``1000``, or ``1e3`` (as YAML writes ``n_timesteps``).
    :return: Its value.
    :raises ValueError: If it is not a whole number.
    """
    try:
        return int(text)
    except ValueError:
        value = float(text)  # a ValueError of its own for text that is no number
        if not value.is_integer():
            raise ValueError(f"{text!r} is not a whole number") from None
        return int(value)


def _int_at_least(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = whole_number(text)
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
    p_train.add_argument("--env", default=None, help=f"Registered env id (default: {DEFAULTS['env']}).")
    p_train.add_argument(
        "--timesteps",
        type=_positive_int,
        default=None,
        help=f"Env steps to train for (default: the zoo entry's n_timesteps, or {DEFAULT_TIMESTEPS} with --config none or "
        "an entry without it); with --resume, the run's new length.",
    )
    p_train.add_argument(
        "--output", default=None, help=f"Folder for model.zip, progress.csv, rollouts.png (default: {DEFAULTS['output']})."
    )
    p_train.add_argument(
        "--overwrite", action="store_true", help="Replace the run already in --output (the files it wrote are deleted)."
    )
    p_train.add_argument("--seed", type=int, default=None, help="Seed of the run (default: 0).")
    p_train.add_argument(
        "--config",
        default=None,
        help="rl-zoo-style YAML whose entry for --env gives the hyperparameters (default: the shipped "
        "sb3_pixgoal/zoo/contrastive_td3.yml; 'none': ContrastiveTD3's defaults). The flags below override it.",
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
        "--train-freq",
        type=_positive_int,
        default=None,
        help="Agent steps between rounds of updates (SB3's train_freq; the zoo entry's, else 1).",
    )
    p_train.add_argument(
        "--gradient-steps",
        type=_positive_int,
        default=None,
        help="Gradient updates per round (SB3's gradient_steps; the zoo entry's, else 1): with --train-freq, the data rate.",
    )
    p_train.add_argument(
        "--eval-freq",
        type=_non_negative_int,
        default=None,
        help="Success-rate evaluation every N steps (default 0: only the final one, which the summary reports).",
    )
    p_train.add_argument(
        "--n-eval", type=_positive_int, default=None, help="(Start, goal) pairs of each evaluation, dev set (default 100)."
    )
    p_train.add_argument(
        "--eval-episodes",
        type=_non_negative_int,
        default=None,
        help="Episodes drawn in rollouts.png (the first pairs of the evaluation; default 4).",
    )
    p_train.add_argument(
        "--log-formats", default=None, help=f"SB3 logger formats, comma-separated (default: {DEFAULTS['log_formats']})."
    )
    p_train.add_argument(
        "--policy-kwargs",
        default=None,
        help='Policy kwargs as a Python dict literal, e.g. \'{"net_arch": [32, 32], "features_extractor_kwargs": '
        '{"features_dim": 16, "n_filters": [8, 8], "strides": [2, 2]}}\'.',
    )
    p_train.add_argument(
        "--checkpoint-freq",
        type=_non_negative_int,
        default=None,
        help="Checkpoint model + replay buffer every N steps (default 0: off).",
    )
    p_train.add_argument(
        "--checkpoint-keep", type=_positive_int, default=None, help="Complete checkpoints kept on disk (default 2)."
    )
    p_train.add_argument(
        "--resume",
        metavar="DIR",
        default=None,
        help="Continue the run in DIR from its newest complete checkpoint, with its saved settings (only --timesteps "
        "and --no-progress may be given); on a finished run, write the final outputs it lacks.",
    )
    add_progress_argument(p_train)
    p_train.set_defaults(func=train)
