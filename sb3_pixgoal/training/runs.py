"""The one training path of ``sb3-pixgoal train`` and ``benchmarks/reproduce.py``: build the model or resume it from
its newest complete checkpoint, log, checkpoint, evaluate, and train to a total number of env steps. The zoo launcher
(:mod:`sb3_pixgoal.zoo`) keeps rl-zoo3's own model building and logger, so that every zoo flag works, and takes its
checkpoints from here."""

import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import GymEnv

from sb3_pixgoal.training.allocator import reuse_freed_memory
from sb3_pixgoal.training.callbacks import GoalSuccessEvalCallback
from sb3_pixgoal.training.checkpoints import (
    AtomicCheckpointCallback,
    CheckpointWarning,
    list_checkpoints,
    load_latest_checkpoint,
    resume_logger,
)


def build_or_resume(
    output: str | Path,
    env: GymEnv,
    build: Callable[[], BaseAlgorithm],
    resume: bool,
    algo_class: type[BaseAlgorithm],
    run_id: str | None = None,
) -> tuple[BaseAlgorithm, bool, list[str]]:
    """
    :param output: The run folder (checkpoints in ``output/checkpoints``).
    :param env: The training env.
    :param build: Makes a new model.
    :param resume: Continue from the newest complete checkpoint, if there is one.
    :param algo_class: Class of the checkpointed model.
    :param run_id: The run's identity: another run's checkpoints are refused (None: not checked).
    :return: The model, whether it was resumed, and what to tell the user (damaged checkpoints skipped, then, with
        ``resume``, last, the step resumed from or a restart from step 0).
    """
    checkpoints = str(Path(output) / "checkpoints")
    with warnings.catch_warnings(record=True) as caught:  # a damaged checkpoint or manifest: one line, said once
        warnings.simplefilter("always", CheckpointWarning)
        resumed = resume and bool(list_checkpoints(checkpoints))
        model = load_latest_checkpoint(checkpoints, env, algo_class=algo_class, run_id=run_id) if resumed else build()
    notices = []
    for warning in caught:
        if issubclass(warning.category, CheckpointWarning):
            notices.append(str(warning.message))
        else:
            warnings.showwarning(warning.message, warning.category, warning.filename, warning.lineno)
    if resumed:
        notices.append(f"Resuming {output} from its checkpoint at {model.num_timesteps} steps")
    elif resume:
        notices.append(f"{output} has no complete checkpoint: training its run again from step 0")
    return model, resumed, list(dict.fromkeys(notices))


def set_run_logger(model: BaseAlgorithm, output: str | Path, formats: list[str], resumed: bool) -> None:
    """
    :param model: The model.
    :param output: The run folder.
    :param formats: SB3 logger formats.
    :param resumed: Continue ``progress.csv`` (rows after the last checkpoint appear twice, as those steps are redone)
        instead of starting it.
    """
    model.set_logger(resume_logger(str(output), formats) if resumed else configure(str(output), formats))


def run_callbacks(
    output: str | Path,
    checkpoint_freq: int,
    checkpoint_keep: int = 2,
    run_id: str | None = None,
    eval_env: str | None = None,
    eval_freq: int = 0,
    **eval_kwargs: Any,
) -> tuple[list[BaseCallback], GoalSuccessEvalCallback | None]:
    """
    :param output: The run folder: checkpoints in ``output/checkpoints``, ``evaluations.jsonl`` and
        ``best_model.zip`` in it.
    :param checkpoint_freq: Env steps between checkpoints (0: none).
    :param checkpoint_keep: Complete checkpoints kept.
    :param run_id: The run's identity, stored with each checkpoint.
    :param eval_env: The env id evaluations run on (None: no evaluation callback).
    :param eval_freq: Env steps between evaluations (0: only when ``evaluate()`` is called, as for a final score).
    :param eval_kwargs: Options of :class:`~sb3_pixgoal.training.callbacks.GoalSuccessEvalCallback`.
    :return: The callbacks, and the evaluation callback among them (or None).
    """
    callbacks: list[BaseCallback] = []
    if checkpoint_freq:
        checkpoints = str(Path(output) / "checkpoints")
        callbacks.append(AtomicCheckpointCallback(checkpoint_freq, checkpoints, keep_last=checkpoint_keep, run_id=run_id))
    evaluation = None
    if eval_env is not None:
        evaluation = GoalSuccessEvalCallback(
            eval_env, eval_freq=eval_freq, log_path=str(output), best_model_save_path=str(output), **eval_kwargs
        )
        callbacks.append(evaluation)
    return callbacks, evaluation


def learn_to(
    model: BaseAlgorithm, total_timesteps: int, callbacks: list[BaseCallback], resumed: bool, progress_bar: bool = False
) -> None:
    """
    Train until ``model.num_timesteps`` reaches ``total_timesteps`` (nothing if it has), with freed memory kept for
    reuse (:func:`~sb3_pixgoal.training.allocator.reuse_freed_memory`).

    :param model: The model, new or resumed.
    :param total_timesteps: The run's length in env steps.
    :param callbacks: Its callbacks.
    :param resumed: Whether it was resumed (its step count and logs go on).
    :param progress_bar: Show SB3's progress bar.
    """
    remaining = total_timesteps - model.num_timesteps
    if remaining > 0:
        reuse_freed_memory()
        model.learn(remaining, callback=callbacks or None, reset_num_timesteps=not resumed, progress_bar=progress_bar)
