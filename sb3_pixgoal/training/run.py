"""
A run: one folder, held by one live process, with one record of its settings, trained to its length over segments
that a kill or Ctrl-C may cut short. ``sb3-pixgoal train``, ``benchmarks/reproduce.py`` and the zoo launcher's runs
go through it. How a run resumes is told here, in :meth:`Run.build_or_resume`, :meth:`Run.set_logger` and
:meth:`Run.learn`; the checkpoints themselves are :mod:`~sb3_pixgoal.training.checkpoints`'.
"""

import contextlib
import hashlib
import json
import sys
import warnings
import zipfile
from collections.abc import Callable, Iterator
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
    remove_half_written,
    write_json_atomic,
)
from sb3_pixgoal.training.final_outputs import final_outputs, missing_outputs, write_final_outputs
from sb3_pixgoal.training.run_folder import check_output_folder, remove_run_files
from sb3_pixgoal.training.run_lock import check_unlocked, run_lock
from sb3_pixgoal.training.run_logs import resume_logger

#: The file of a run folder that records the run's settings; while it is there, the folder holds a run.
SETTINGS_FILE = "args.json"


def run_identity(settings: dict[str, Any]) -> str:
    """
    :param settings: A run's saved settings (``args.json``).
    :return: A hash of everything that defines the run: its flags, the zoo entry it read, its seed and start time.
        The length (``timesteps``, which ``--resume`` may extend) and the folder (which may be moved) are left out.
    """
    defining = {key: value for key, value in settings.items() if key not in ("timesteps", "output", "run_id")}
    return hashlib.sha256(json.dumps(defining, sort_keys=True, default=str).encode()).hexdigest()[:16]


class Run:
    """
    The run in a folder: its lock, its settings, its model built or resumed, its logs, checkpoints and evaluations,
    and the clean-up of a start that failed.

    :param folder: The run folder.
    :param algo_class: Class of the run's model: its checkpoints and ``model.zip`` load as it.
    :param settings_file: The file in ``folder`` that records the run's settings.
    """

    def __init__(self, folder: str | Path, algo_class: type[BaseAlgorithm], settings_file: str = SETTINGS_FILE) -> None:
        self.folder = Path(folder)
        self.algo_class = algo_class
        self.settings_path = self.folder / settings_file
        self.checkpoints = self.folder / "checkpoints"

    # The lock: one live process per folder.

    def check_unlocked(self) -> None:
        """:raises RunLockedError: If a live run holds the folder (checked before anything else is)."""
        check_unlocked(self.folder)

    def held(self) -> contextlib.AbstractContextManager[None]:
        """:return: A context that holds the folder's lock (:func:`~sb3_pixgoal.training.run_lock.run_lock`)."""
        return run_lock(self.folder)

    # The settings.

    def check_new(self, overwrite: bool) -> None:
        """
        :param overwrite: Whether the run may replace the run in the folder.
        :raises RunLockedError: If a live run holds the folder.
        :raises FileExistsError: If it holds another run and ``overwrite`` is False, or files of no run.
        """
        self.check_unlocked()  # a live run first: "already holds a run" would send its user to --resume
        check_output_folder(self.folder, overwrite)

    def read_settings(self) -> dict[str, Any]:
        """
        :return: The saved settings, checked against the ``run_id`` they were saved with (where they have one).
        :raises FileNotFoundError: If the folder holds no run.
        :raises ValueError: If the settings file is damaged or was edited.
        """
        path = self.settings_path
        if not path.is_file():
            raise FileNotFoundError(
                f"{self.folder} holds no run (no {path.name}): --resume takes the --output folder of an earlier "
                "`sb3-pixgoal train`."
            )
        try:
            settings = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"{path} is damaged ({error}): the run cannot be resumed; start a new one.") from error
        if not isinstance(settings, dict) or ("run_id" in settings and settings["run_id"] != run_identity(settings)):
            raise ValueError(
                f"{path} does not match the run it was written for (edited, or written by another version of "
                "sb3-pixgoal): restore it, or start a new run with --output."
            )
        return settings

    def check_settings(self, settings: dict[str, Any]) -> None:
        """
        :param settings: What the run is to be resumed with.
        :raises ValueError: If the folder's run was started with other settings (the checkpoints carry those).
        """
        if self.settings_path.is_file() and self.read_settings() != settings:
            raise ValueError(
                f"{self.settings_path} differs from the settings given now (the config changed since this run started): "
                "resume it with the settings it started with, or give a new --output folder."
            )

    # Build or resume.

    def resumable(self) -> bool:
        """:return: Whether the folder holds a complete checkpoint, or a final ``model.zip``, to go on from."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CheckpointWarning)
            return bool(list_checkpoints(str(self.checkpoints))) or zipfile.is_zipfile(self.folder / "model.zip")

    def build_or_resume(
        self,
        env: GymEnv,
        build: Callable[[], BaseAlgorithm],
        resume: bool,
        run_id: str | None = None,
        length: int | None = None,
    ) -> tuple[BaseAlgorithm, bool, list[str]]:
        """
        Build the model, or resume it: from the newest complete checkpoint of the same ``run_id``, with its replay
        buffer (a damaged one is skipped for the next older one); without one, from a ``model.zip`` already at
        ``length`` (a finished run without checkpoints); else the run trains again from step 0.

        :param env: The training env.
        :param build: Makes a new model.
        :param resume: Continue the run in the folder, if it can be.
        :param run_id: The run's identity: another run's checkpoints are refused (None: not checked).
        :param length: The run's length: a ``model.zip`` that reached it is the finished model (None: not looked for).
        :return: The model, whether it was resumed, and what to tell the user (damaged checkpoints skipped, then, with
            ``resume``, last, the step resumed from or a restart from step 0).
        """
        checkpoints = str(self.checkpoints)
        with warnings.catch_warnings(record=True) as caught:  # a damaged checkpoint or manifest: one line, said once
            warnings.simplefilter("always", CheckpointWarning)
            resumed = resume and bool(list_checkpoints(checkpoints))
            final = self._final_model(env, length) if resume and not resumed and length is not None else None
            if resumed:
                model = load_latest_checkpoint(checkpoints, env, algo_class=self.algo_class, run_id=run_id)
            else:
                model = build() if final is None else final
                resumed = final is not None
        notices = []
        for warning in caught:
            if issubclass(warning.category, CheckpointWarning):
                notices.append(str(warning.message))
            else:
                warnings.showwarning(warning.message, warning.category, warning.filename, warning.lineno)
        if resumed:
            notices.append(f"Resuming {self.folder} from its checkpoint at {model.num_timesteps} steps")
        elif resume:
            notices.append(f"{self.folder} has no complete checkpoint: training its run again from step 0")
        return model, resumed, list(dict.fromkeys(notices))

    def _final_model(self, env: GymEnv, length: int) -> BaseAlgorithm | None:
        """:return: The folder's ``model.zip`` if it reached ``length``, else None."""
        path = self.folder / "model.zip"
        if not zipfile.is_zipfile(path):
            return None
        try:
            model = self.algo_class.load(path, env=env)
        except Exception:  # unreadable: the run is trained again, as after a kill before its first checkpoint
            return None
        return model if model.num_timesteps >= length else None

    # Train: logs, checkpoints and evaluations, appended across segments.

    def set_logger(self, model: BaseAlgorithm, formats: list[str], resumed: bool) -> None:
        """
        :param model: The model.
        :param formats: SB3 logger formats.
        :param resumed: Continue the log files, every format (rows after the last checkpoint appear twice, as those
            steps are redone), instead of starting them.
        """
        folder = str(self.folder)
        model.set_logger(resume_logger(folder, formats) if resumed else configure(folder, formats))

    def callbacks(
        self,
        checkpoint_freq: int,
        checkpoint_keep: int = 2,
        run_id: str | None = None,
        eval_env: str | None = None,
        eval_freq: int = 0,
        **eval_kwargs: Any,
    ) -> tuple[list[BaseCallback], GoalSuccessEvalCallback | None]:
        """
        :param checkpoint_freq: Env steps between checkpoints (0: none), in ``checkpoints/``.
        :param checkpoint_keep: Complete checkpoints kept.
        :param run_id: The run's identity, stored with each checkpoint.
        :param eval_env: The env id evaluations run on (None: no evaluation callback); ``evaluations.jsonl`` and
            ``best_model.zip`` go in the folder.
        :param eval_freq: Env steps between evaluations (0: only when ``evaluate()`` is called, as for a final score).
        :param eval_kwargs: Options of :class:`~sb3_pixgoal.training.callbacks.GoalSuccessEvalCallback`.
        :return: The callbacks, and the evaluation callback among them (or None).
        """
        callbacks: list[BaseCallback] = []
        if checkpoint_freq:
            checkpoints = str(self.checkpoints)
            callbacks.append(AtomicCheckpointCallback(checkpoint_freq, checkpoints, keep_last=checkpoint_keep, run_id=run_id))
        evaluation = None
        if eval_env is not None:
            folder = str(self.folder)
            evaluation = GoalSuccessEvalCallback(
                eval_env, eval_freq=eval_freq, log_path=folder, best_model_save_path=folder, **eval_kwargs
            )
            callbacks.append(evaluation)
        return callbacks, evaluation

    @staticmethod
    def learn(
        model: BaseAlgorithm, total_timesteps: int, callbacks: list[BaseCallback], resumed: bool, progress_bar: bool = False
    ) -> None:
        """
        Train until ``model.num_timesteps`` reaches ``total_timesteps`` (nothing if it has), a resumed model's step
        count going on (``reset_num_timesteps=False``), with freed memory kept for reuse
        (:func:`~sb3_pixgoal.training.allocator.reuse_freed_memory`).

        :param model: The model, new or resumed.
        :param total_timesteps: The run's length in env steps.
        :param callbacks: Its callbacks.
        :param resumed: Whether it was resumed.
        :param progress_bar: Show SB3's progress bar.
        """
        remaining = total_timesteps - model.num_timesteps
        if remaining > 0:
            reuse_freed_memory()
            model.learn(remaining, callback=callbacks or None, reset_num_timesteps=not resumed, progress_bar=progress_bar)

    # Start, and the clean-up of a start that failed.

    @contextlib.contextmanager
    def start(self, settings: dict[str, Any] | None, new: bool, overwrite: bool = False) -> Iterator[None]:
        """
        Ready the folder for a segment of the run, under its lock: the run it replaces removed (``overwrite``), the
        files a kill left half written removed, the settings written. A new run that fails (an exception, not Ctrl-C)
        before it left anything to resume from is removed, its settings last, so that the same start can be retried.

        :param settings: The settings to record (None: leave the record as it is).
        :param new: Whether this segment starts the run.
        :param overwrite: Remove the run the folder holds first (checked by :meth:`check_new`).
        """
        if overwrite:
            remove_run_files(self.folder)
        remove_half_written(str(self.folder))
        if settings is not None:
            write_json_atomic(str(self.settings_path), settings)
        try:
            yield
        except Exception:
            if new and not self.resumable():
                remove_run_files(self.folder)
            raise

    # A segment of ``sb3-pixgoal train``, from its lock to its final outputs.

    def train(
        self,
        settings: dict[str, Any],
        env: GymEnv,
        build: Callable[[], BaseAlgorithm],
        formats: list[str],
        env_kwargs: dict[str, Any],
        resume: bool = False,
        overwrite: bool = False,
        length: int | None = None,
        progress_bar: bool = True,
        eval_wrapper: Callable[[Any], Any] | None = None,
    ) -> dict[str, Any]:
        """
        Train the run of ``sb3-pixgoal train`` to its length, score the final model on the development set and write
        the final outputs, each atomically, ``summary.json`` last. A finished run is said to be so, and the final
        outputs it lacks are written. Everything is checked before the folder is written.

        :param settings: The run's settings (``args.json``): ``run_id``, ``timesteps``, ``env``, ``eval_freq``,
            ``n_eval``, ``eval_episodes``, ``checkpoint_freq``, ``checkpoint_keep``.
        :param env: The training env.
        :param build: Makes the model of a new run (it checks every setting).
        :param formats: SB3 logger formats.
        :param env_kwargs: ``gym.make`` kwargs of the evaluation envs.
        :param resume: Continue the run in the folder (else start it).
        :param overwrite: Replace the run the folder holds.
        :param length: A resume's new length in env steps (None: the saved one).
        :param progress_bar: Show SB3's progress bar.
        :param eval_wrapper: Wraps each evaluation env (the true-state control's view), None: nothing.
        :return: The run's summary (as in ``summary.json``).
        """
        run_id = settings["run_id"]
        with contextlib.ExitStack() as stack:
            if resume:
                stack.enter_context(self.held())  # before its checkpoints are read
                saved_length = settings["timesteps"] if length is None else length
                model, resumed, notices = self.build_or_resume(env, build, True, run_id, saved_length)
            else:
                model, resumed, notices = build(), False, []  # every setting is checked before the folder is touched
                stack.enter_context(self.held())
                check_output_folder(self.folder, overwrite)  # again: a run may have ended in it since
            resumed_at = (model.num_timesteps, model.replay_buffer.size()) if resumed else (None, None)
            timesteps = self._length(settings, model, length, notices)
            finished = resumed and model.num_timesteps >= timesteps
            write = missing_outputs(self.folder, settings, model.num_timesteps) if finished else final_outputs(settings)
            if finished:
                notices[-1] = (
                    f"The run in {self.folder} is finished ({model.num_timesteps} env steps): "
                    + (f"writing its missing {', '.join(write)}" if write else "nothing to do")
                    + f"; extend it with `sb3-pixgoal train --resume {self.folder} --timesteps N`"
                )
            # Everything is checked: only now is the folder written, and the resume told about (on stderr: stdout ends
            # with the JSON summary).
            for notice in notices:
                print(notice, file=sys.stderr, flush=True)
            if finished and not write:
                return json.loads((self.folder / "summary.json").read_text())
            try:
                with self.start(None if finished else {**settings, "timesteps": timesteps}, not resume, overwrite):
                    self.set_logger(model, formats, resumed=resume)
                    stack.callback(model.logger.close)  # its files (progress.csv, ...) closed as the run ends
                    callbacks, evaluation = self.callbacks(
                        settings["checkpoint_freq"],
                        settings["checkpoint_keep"],
                        run_id,
                        eval_env=settings["env"],
                        eval_freq=settings["eval_freq"],
                        eval_set="dev",
                        n_pairs=settings["n_eval"],
                        env_kwargs=env_kwargs,
                        env_wrapper=eval_wrapper,
                    )
                    assert evaluation is not None
                    if finished:  # learn() is not called: the evaluation is set up as learn() would
                        evaluation.init_callback(model)
                        evaluation.on_training_start({}, {})
                    self.learn(model, timesteps, callbacks, resumed, progress_bar)
                    return write_final_outputs(model, evaluation, settings, timesteps, resumed_at, write)
            except KeyboardInterrupt:
                raise KeyboardInterrupt(f"continue the run with `sb3-pixgoal train --resume {self.folder}`") from None
            except OSError as error:
                kept = self.settings_path.is_file()  # else the failed start was removed (see start())
                fix = f"continue the run with `sb3-pixgoal train --resume {self.folder}`" if kept else "start the run again"
                raise OSError(f"{error}; once that is fixed, {fix}") from error

    def _length(self, settings: dict[str, Any], model: BaseAlgorithm, length: int | None, notices: list[str]) -> int:
        """:return: The run's length: the saved one, or a resume's new ``length`` (said so in ``notices``)."""
        timesteps = settings["timesteps"]
        if length is not None and length != timesteps:
            if length <= model.num_timesteps:
                raise ValueError(
                    f"--timesteps {length}: the run in {self.folder} is at {model.num_timesteps} steps already; give "
                    "more steps to extend it."
                )
            change = "Extending" if length > timesteps else "Shortening"
            notices.append(f"{change} the run in {self.folder} from {timesteps} to {length} env steps")
            timesteps = length
        return timesteps
