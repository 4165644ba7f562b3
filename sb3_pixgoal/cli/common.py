"""Helpers that several ``sb3-pixgoal`` subcommands share: making the env, loading a model and checking the two fit."""

import argparse
import importlib
import os
import warnings
import zipfile
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import torch as th

from sb3_pixgoal.training.run_folder import check_not_run_file

#: ``--algo`` name -> ``"module:Class"`` whose ``load(path, device=...)`` reads the saved model (imported lazily).
ALGOS: dict[str, str] = {
    "contrastive_td3": "sb3_pixgoal:ContrastiveTD3",
    "td3": "stable_baselines3:TD3",
    "sac": "stable_baselines3:SAC",
    "ddpg": "stable_baselines3:DDPG",
    "inverse": "sb3_pixgoal.baselines.inverse_model:InverseModel",
}

#: What a ``dataset`` argument takes.
DATASET = "a dataset .npz that `sb3-pixgoal collect` wrote"
#: ``custom_objects`` that load an off-policy model for prediction only.
PREDICT_ONLY: dict[str, Any] = dict(replay_buffer_class=None, replay_buffer_kwargs={}, buffer_size=1)


def eval_set_argument(text: str) -> str | int:
    """
    ``type=`` of an ``--eval-set`` argument.

    :param text: ``dev``, ``test`` or the first seed of a custom set.
    :return: The set name, or the seed as an int.
    """
    return int(text) if text.lstrip("-").isdigit() else text


def add_progress_argument(parser: argparse.ArgumentParser) -> None:
    """
    Add ``--no-progress``, the same on every subcommand that shows a progress bar.

    :param parser: A subcommand's parser.
    """
    parser.add_argument("--no-progress", action="store_true", help="Hide the progress bar.")


def add_runs_arguments(parser: argparse.ArgumentParser) -> None:
    """
    Add the run folders and ``--labels``, as :func:`~sb3_pixgoal.training.run_logs.find_runs` groups them.

    :param parser: A subcommand's parser.
    """
    parser.add_argument("runs", nargs="+", help="Run folders (with evaluations.jsonl) or folders of run folders.")
    parser.add_argument("--labels", nargs="+", default=None, help="Group label of each path (same label = same group).")


def existing_file(path: str, what: str) -> str:
    """
    :param path: A file the user named.
    :param what: What it should be, naming where it comes from (e.g. "the .npz that `sb3-pixgoal collect` wrote").
    :return: ``path``.
    :raises FileNotFoundError: If it is not a file.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"No file {path}: give {what}.")
    return path


def check_output_file(path: str, flag: str = "--output", inputs: Sequence[str] = ()) -> None:
    """
    Check, before any work is done, that a file can be written at ``path``, and that it replaces neither an input
    nor a file of a run.

    :param path: The file a subcommand writes its results to (its folders may be missing: they are made).
    :param flag: The flag that gave it.
    :param inputs: The files the subcommand reads.
    :raises ValueError: If ``path`` is a folder, one of ``inputs``, a file of a run folder, or a file stands where
        one of its folders would go.
    :raises PermissionError: If the folder it would go into cannot be written.
    """
    for read in inputs:
        if os.path.realpath(path) == os.path.realpath(read):
            raise ValueError(f"{flag} {path} is the file this command reads, which it would replace: give another path.")
    check_not_run_file(path, flag)
    if os.path.isdir(path):
        raise ValueError(f"{flag} {path} is a folder: give a file path, e.g. {os.path.join(path, 'eval.json')}.")
    folder = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(folder):  # the nearest folder that exists is where the missing ones would be made
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder):
        raise ValueError(f"{flag} {path}: {folder} is a file, not a folder: give another path.")
    if not os.access(folder, os.W_OK):
        raise PermissionError(f"{flag} {path}: {folder} is not writable: give another path.")


def check_env_id(env_id: str) -> None:
    """
    :param env_id: A ``--env`` value.
    :raises ValueError: If no env of that id is registered, naming the package's ids.
    """
    import sb3_pixgoal.envs  # noqa: F401  (registers the envs)
    from sb3_pixgoal.envs import ENV_IDS

    if env_id not in gym.registry:
        raise ValueError(f"Unknown --env {env_id!r}: give a registered env id, e.g. {', '.join(ENV_IDS)}.")


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """
    :param env_id: A registered env id (checked first, see :func:`check_env_id`).
    :param kwargs: Keyword arguments of ``gym.make``.
    :return: The env.
    """
    check_env_id(env_id)
    return gym.make(env_id, **kwargs)


def load_model(path: str, algo: str = "contrastive_td3", device: str = "cpu") -> Any:
    """
    :param path: A saved model (``.zip``).
    :param algo: A key of :data:`ALGOS`.
    :param device: Torch device.
    :return: The loaded model (anything with SB3's ``predict``); an off-policy model comes without its replay buffer,
        and a file written by ``model.policy.save()`` loads as that policy.
    :raises FileNotFoundError: If ``path`` is not a file.
    :raises ValueError: If it is not a saved model, does not load as ``algo``, or ``algo`` is unknown.
    """
    if algo not in ALGOS:
        raise ValueError(f"Unknown --algo {algo!r}; choose one of {sorted(ALGOS)}.")
    existing_file(path, "the model .zip that training wrote (e.g. OUTPUT/model.zip)")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not a saved model: give a .zip written by model.save() (e.g. OUTPUT/model.zip).")
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    module_name, class_name = ALGOS[algo].split(":")
    algo_class = getattr(importlib.import_module(module_name), class_name)
    with zipfile.ZipFile(path) as archive:
        saved_alone = "data" not in archive.namelist()  # model.save() writes a "data" entry, policy.save() a torch file
    try:
        if saved_alone and hasattr(algo_class, "policy_aliases"):
            return algo_class.policy_aliases["MultiInputPolicy"].load(path, device=device)
        if isinstance(algo_class, type) and issubclass(algo_class, OffPolicyAlgorithm):
            # Only predict() is needed: a one-slot default buffer, since SB3 cannot rebuild a HER buffer without an env.
            return algo_class.load(path, device=device, custom_objects=PREDICT_ONLY)
        return algo_class.load(path, device=device)
    except Exception as error:  # whatever SB3 or torch raise on a file they cannot read names neither file nor fix
        raise ValueError(
            f"{path} does not load as --algo {algo} ({type(error).__name__}: {error}): give a file that model.save() "
            f"or model.policy.save() wrote, with the --algo of the class that saved it ({', '.join(sorted(ALGOS))})."
        ) from error


def add_encoder_arguments(parser: argparse.ArgumentParser) -> None:
    """
    Add ``--model`` / ``--encoder`` (one required) and ``--device``.

    :param parser: A subcommand's parser.
    """
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", help="ContrastiveTD3 .zip: its reward encoder (policy.reward_latents) is used.")
    source.add_argument("--encoder", help="PixelEncoder .pt saved by save_pixel_encoder (e.g. `pretrain-encoder`).")
    parser.add_argument("--device", default="cpu")


def encoder_from_args(args: argparse.Namespace) -> Callable[[th.Tensor], th.Tensor]:
    """
    :param args: Parsed arguments with ``model``, ``encoder`` and ``device``.
    :return: ``encode(frames) -> latents`` for uint8 ``(N, C, H, W)`` frames.
    """
    if args.model:
        return load_model(args.model, "contrastive_td3", args.device).policy.reward_latents
    from sb3_pixgoal.common.encoders import load_pixel_encoder

    return load_pixel_encoder(existing_file(args.encoder, "an encoder .pt from `sb3-pixgoal pretrain-encoder`"), args.device)


def image_size_of(model: Any, default: int) -> int:
    """
    :param model: A loaded model.
    :param default: The size to return when the model has no image observation space.
    :return: The side of the model's observation images.
    """
    spaces = getattr(getattr(model, "observation_space", None), "spaces", None)
    if spaces is not None and "observation" in spaces and len(spaces["observation"].shape) == 3:
        return int(spaces["observation"].shape[-1])
    return default


def no_env_id(path: str) -> str:
    """
    :param path: A saved model that records no env id.
    :return: What that means, the start of a message.
    """
    return f"The model records no env id ({path}: a stock SB3 zip, or one saved before sb3-pixgoal recorded it)"


def env_of_model(model: Any, path: str, env_id: str | None) -> str:
    """
    :param model: A loaded model.
    :param path: Its file.
    :param env_id: The ``--env`` given, or None.
    :return: The env to act in: ``--env``, else the one the model records.
    :raises ValueError: If neither names one: a model that records no env is scored only on an env named for it.
    """
    chosen = env_id or getattr(model, "env_id", None)
    if chosen is None:
        raise ValueError(f"{no_env_id(path)}: pass --env, the env it was trained on.")
    return chosen


def check_model_fits_env(model: Any, env: gym.Env, env_id: str, path: str = "") -> None:
    """
    Check that a model can act in an env: the env it was trained on (where the model recorded it, as
    ``ContrastiveTD3.env_id`` and the ``env_id`` of its policy; a warning says when it did not), and the same
    observation and action spaces.

    :param model: A loaded model.
    :param env: The env it will act in.
    :param env_id: The env's id, as the user gave it.
    :param path: The model's file, named in the warning.
    :raises ValueError: Naming what differs and the fix.
    """
    trained_on = getattr(model, "env_id", None)
    if trained_on is not None and trained_on != env_id:
        raise ValueError(f"The model was trained on {trained_on}, not {env_id}: pass --env {trained_on}.")
    if trained_on is None:
        warnings.warn(
            f"{no_env_id(path or 'its file')}: it acts in --env {env_id} as given, and only the observation and "
            "action spaces are checked.",
            stacklevel=2,
        )
    model_space, env_space = getattr(model, "observation_space", None), env.observation_space
    if model_space is not None and model_space != env_space:
        model_shapes = {key: space.shape for key, space in getattr(model_space, "spaces", {"": model_space}).items()}
        env_shapes = {key: space.shape for key, space in getattr(env_space, "spaces", {"": env_space}).items()}
        raise ValueError(
            f"The model takes observations {model_shapes} but {env_id} gives {env_shapes}: evaluate it on the env and "
            "image size it was trained with (omit --image-size to use the model's)."
        )
    model_actions = getattr(model, "action_space", None)
    if model_actions is not None and model_actions.shape != env.action_space.shape:
        raise ValueError(
            f"The model outputs actions of shape {model_actions.shape} but {env_id} takes {env.action_space.shape}: "
            "pass the --env it was trained on."
        )
