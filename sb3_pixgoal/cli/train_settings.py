"""The settings of ``sb3-pixgoal train`` from its flags: a new run's (with the zoo entry it reads), a resumed run's
(saved in ``args.json``), and what they make: the hyperparameters, the log formats and the training env."""

import argparse
import ast
import datetime
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sb3_pixgoal.cli.common import check_env_id, make_env
from sb3_pixgoal.contrastive_td3 import ContrastiveTD3
from sb3_pixgoal.training.run import Run, run_identity
from sb3_pixgoal.training.state_control import make_state_control, make_state_env
from sb3_pixgoal.zoo.config import (
    apply_zoo_action_noise,
    merge_kwargs,
    parse_env_wrapper,
    parse_zoo_entry,
    read_zoo_entry,
)

#: Env steps of a run without ``--timesteps`` whose zoo entry gives no ``n_timesteps``.
DEFAULT_TIMESTEPS = 1500
#: Parsed arguments that are not settings of the run.
NOT_SAVED = ("func", "resume", "overwrite", "no_progress", "debug", "command")
#: Defaults of the flags whose parser default is None, so that what was typed can be told from what was not.
DEFAULTS: dict[str, Any] = dict(
    env="PixelGoalReacher-v0", output="runs/train", seed=0, eval_freq=0, n_eval=100, eval_episodes=4,
    log_formats="stdout,csv,tensorboard", policy_kwargs="{}", checkpoint_freq=0, checkpoint_keep=2, observation="pixels",
)  # fmt: skip
#: The flags that ``--resume`` takes: any other would change the run.
RESUME_FLAGS = ("resume", "timesteps", "no_progress")
#: SB3's logger formats (``stable_baselines3.common.logger.make_output_format``).
LOG_FORMATS = ("stdout", "csv", "log", "json", "tensorboard")


def policy_kwargs_of(text: str) -> dict[str, Any]:
    """
    :param text: ``--policy-kwargs``: a Python dict literal (no calls: ``{"net_arch": [32, 32]}``, not ``dict(...)``).
    :return: The dict.
    :raises ValueError: If it is no dict literal.
    """
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError) as error:
        raise ValueError(f"--policy-kwargs must be a Python dict literal, got {text!r}: {error}") from error
    if not isinstance(value, dict):
        raise ValueError(f"--policy-kwargs must be a dict literal, got {text!r}.")
    return value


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
    settings = {
        key: DEFAULTS.get(key) if value is None else value for key, value in vars(args).items() if key not in NOT_SAVED
    }
    Run(settings["output"], ContrastiveTD3).check_new(args.overwrite)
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
    settings = Run(folder, ContrastiveTD3).read_settings()
    if settings.get("run_id") is None:
        raise ValueError(f"{folder / 'args.json'} is no run record (no run_id): restore it, or start a new run with --output.")
    given = [flag for flag in typed_flags(args) if flag[2:].replace("-", "_") not in RESUME_FLAGS]
    if given:
        raise ValueError(
            f"--resume continues {folder} with the settings it was started with, so {' '.join(given)} cannot apply: "
            "drop them (only --timesteps extends a run), or start a new run with --output."
        )
    return {**settings, "output": str(folder)}


def hyperparams_of(settings: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    :param settings: A run's settings.
    :return: The model's kwargs and the env's: the run's zoo entry, then the flags given explicitly on top.
    """
    hyperparams, env_kwargs = parse_zoo_entry(settings["zoo_entry"])
    for key in ("learning_starts", "buffer_size", "batch_size", "train_freq", "gradient_steps"):
        if settings.get(key) is not None:  # .get: runs saved before a flag existed lack its key
            hyperparams[key] = settings[key]
    if settings["reward_fn"] is not None:
        hyperparams["replay_buffer_kwargs"] = {
            **hyperparams.get("replay_buffer_kwargs", {}),
            "reward_fn": settings["reward_fn"],
        }
    policy_kwargs = policy_kwargs_of(settings["policy_kwargs"])
    if policy_kwargs:
        hyperparams["policy_kwargs"] = merge_kwargs(hyperparams.get("policy_kwargs", {}), policy_kwargs)
    for key in ("image_size", "episode_length"):
        if settings[key] is not None:
            env_kwargs[key] = settings[key]
    return hyperparams, env_kwargs


def log_formats_of(text: str) -> list[str]:
    """
    :param text: ``--log-formats``.
    :return: The formats, checked, with tensorboard dropped (and said so) where the package is missing.
    :raises ValueError: If a format is unknown.
    """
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


def observes_state(settings: dict[str, Any]) -> bool:
    """:return: Whether the run is the true-state control (``--observation state``; runs saved before it: pixels)."""
    return settings.get("observation", "pixels") == "state"


def training_env(
    settings: dict[str, Any],
) -> tuple[Any, Callable[[], Any], dict[str, Any], Callable[[Any], Any] | None]:
    """
    :param settings: A run's settings.
    :return: The training env (wrapped by the zoo entry's ``env_wrapper``, rl-zoo3's key: the evaluations keep the
        env's own goals; for ``--observation state``, observed through its true state), what builds a new model of
        the run (ContrastiveTD3, or the true-state control's TD3), the env's kwargs, and what wraps the evaluation
        envs (None: nothing).
    """
    hyperparams, env_kwargs = hyperparams_of(settings)
    env = make_env(settings["env"], **env_kwargs)
    wrap = parse_env_wrapper(settings["zoo_entry"].get("env_wrapper"))
    if wrap is not None:
        env = wrap(env)
    state = observes_state(settings)
    if state:
        env = make_state_env(env, hyperparams)

    def build() -> Any:
        kwargs = apply_zoo_action_noise(hyperparams, env.action_space)
        if state:
            return make_state_control(env, kwargs, seed=settings["seed"], verbose=1)
        return ContrastiveTD3("MultiInputPolicy", env, seed=settings["seed"], verbose=1, **kwargs)

    return env, build, env_kwargs, (lambda eval_env: make_state_env(eval_env, hyperparams)) if state else None
