"""``sb3-pixgoal train``: train ContrastiveTD3 into a folder that belongs to one run, resumable from its checkpoints."""

import argparse
from collections.abc import Callable

from stable_baselines3 import TD3

from sb3_pixgoal.cli.common import add_progress_argument
from sb3_pixgoal.cli.train_settings import (
    DEFAULT_TIMESTEPS,
    DEFAULTS,
    log_formats_of,
    new_run_settings,
    observes_state,
    resumed_run_settings,
    training_env,
)
from sb3_pixgoal.contrastive_td3 import ContrastiveTD3
from sb3_pixgoal.training.run import Run


def train(args: argparse.Namespace) -> dict:
    """
    Train ContrastiveTD3 on a pixel goal env, score the final model on the development set (``--n-eval`` pairs) and
    draw a few of its episodes into ``rollouts.png``.

    The output folder belongs to one run, and to one live process: a new run refuses a folder that holds another
    (unless ``--overwrite``) or files of no run, and every start refuses a folder that a live run holds (its lock,
    ``run.lock``). ``--resume`` continues the run with the settings saved in its ``args.json``, from its newest
    complete checkpoint (``--checkpoint-freq``) of the same ``run_id``; ``--timesteps`` then sets a new length. A
    finished run is said to be so, and the final outputs it lacks are written (see
    :class:`~sb3_pixgoal.training.run.Run`).

    :param args: Parsed command-line arguments.
    :return: A summary (also written to ``summary.json``).
    """
    resume = args.resume is not None
    settings = resumed_run_settings(args) if resume else new_run_settings(args)
    formats = log_formats_of(settings["log_formats"])
    env, build, env_kwargs, eval_wrapper = training_env(settings)
    run = Run(settings["output"], TD3 if observes_state(settings) else ContrastiveTD3)
    length = args.timesteps if resume else None
    return run.train(
        settings, env, build, formats, env_kwargs, resume, args.overwrite, length, not args.no_progress, eval_wrapper
    )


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
        "--observation",
        choices=("pixels", "state"),
        default=None,
        help="pixels (default): ContrastiveTD3 on the frames; state: the true-state control, stock TD3 with HER on the "
        "env's true state, its success as the reward (minus its scaled distance for reward_fn oracle_dense), with the "
        "entry's TD3 settings, scored on the same pairs (no rollouts.png).",
    )
    p_train.add_argument(
        "--config",
        default=None,
        help="rl-zoo-style YAML whose entry for --env gives the hyperparameters (default: the shipped "
        "zoo_configs/contrastive_td3.yml, which the wheel carries; 'none': ContrastiveTD3's defaults). The flags below "
        "override it.",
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
