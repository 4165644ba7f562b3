"""Crash-safe checkpoints of a model and its replay buffer, and resuming from the newest complete one."""

import contextlib
import glob
import json
import os
import secrets
import warnings
from collections.abc import Callable
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import GymEnv

#: The manifest names the newest complete checkpoint; it is written last, so whatever it names is whole.
MANIFEST = "checkpoint.json"
#: Prefix of files being written; they are never read, and :func:`remove_half_written` removes them.
TMP_PREFIX = ".tmp-"


def remove_half_written(folder: str) -> None:
    """
    Remove the files that a kill left half written in a folder (:data:`TMP_PREFIX`): never complete, never named.

    :param folder: A folder that :func:`atomic_write` writes into (nothing happens if it is missing).
    """
    for path in glob.glob(os.path.join(glob.escape(folder), TMP_PREFIX + "*")):
        with contextlib.suppress(FileNotFoundError):
            os.remove(path)


def _fsync_dir(folder: str) -> None:
    # The rename itself lives in the directory entry: flush it too (POSIX only).
    if hasattr(os, "O_DIRECTORY"):
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str, write: Callable[[str], None]) -> None:
    """
    Write a file so that ``path`` holds either its old content or the complete new one, never a part:
    ``write`` fills a temporary file in the same folder, which is fsynced and then renamed over ``path``.

    :param path: Final file path (its suffix is kept on the temporary file, as SB3's savers expect one).
    :param write: Writes the file at the path it is given.
    :raises OSError: If the file cannot be written (a full disk, say), naming ``path``; ``path`` is left as it was.
    """
    folder = os.path.dirname(os.path.abspath(path))
    tmp_path = os.path.join(folder, f"{TMP_PREFIX}{secrets.token_hex(8)}{os.path.splitext(path)[1]}")
    try:
        # Mode 0o666 less the umask, as open() gives the files SB3 writes itself (mkstemp's would be 0o600).
        os.close(os.open(tmp_path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
        write(tmp_path)
        with open(tmp_path, "rb+") as file_handler:
            os.fsync(file_handler.fileno())
        os.replace(tmp_path, path)
    except Exception as error:  # a kill leaves the temporary file, which is never read and removed later
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp_path)
        if isinstance(error.__context__, KeyboardInterrupt):  # Ctrl-C mid-write: torch's zip writer fails closing
            raise KeyboardInterrupt from error
        if isinstance(error, OSError):  # a full disk, say: SB3 names no file, or only the temporary one
            named = OSError(f"Could not write {path}: {error.strerror or error}")
            named.errno = error.errno
            raise named from error
        raise
    _fsync_dir(folder)


def write_json_atomic(path: str, data: dict[str, Any]) -> None:
    """
    :param path: JSON file, replaced atomically (see :func:`atomic_write`).
    :param data: JSON-serialisable dict.
    """

    def write(tmp_path: str) -> None:
        with open(tmp_path, "w") as file_handler:
            json.dump(data, file_handler, indent=2)

    atomic_write(path, write)


class CheckpointError(RuntimeError):
    """A checkpoint folder that cannot be resumed: it belongs to another run, or none of its checkpoints loads."""


class CheckpointWarning(UserWarning):
    """A damaged checkpoint or manifest was skipped while resuming."""


def read_json(path: str) -> dict[str, Any]:
    try:
        with open(path) as file_handler:
            data = json.load(file_handler)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CheckpointError(f"{path} is corrupt ({error})") from error
    if not isinstance(data, dict):
        raise CheckpointError(f"{path} is corrupt (a JSON object was expected)")
    return data


def read_manifest(save_path: str) -> dict[str, Any] | None:
    """
    :param save_path: Checkpoint folder.
    :return: The manifest of the newest complete checkpoint (``num_timesteps``, ``model``, ``replay_buffer``,
        ``run_id``, ``checkpoints``), or None if none was completed.
    :raises CheckpointError: If the manifest is not valid JSON.
    """
    path = os.path.join(save_path, MANIFEST)
    return read_json(path) if os.path.exists(path) else None


def record_name(model_name: str) -> str:
    """
    :param model_name: File name of a checkpoint's model (``rl_model_N_steps.zip``).
    :return: File name of its record (``rl_model_N_steps.json``), written once the checkpoint's files are complete.
    """
    return os.path.splitext(model_name)[0] + ".json"


def list_checkpoints(save_path: str) -> list[dict[str, Any]]:
    """
    The complete checkpoints of a folder, newest first.

    The manifest lists them; if it is corrupt, they are rebuilt from the record each checkpoint writes beside its
    files once they are complete, with a warning.

    :param save_path: Checkpoint folder.
    :return: Checkpoint entries (``num_timesteps``, ``model``, ``replay_buffer``, ``run_id``), newest first.
    """
    try:
        manifest = read_manifest(save_path)
    except CheckpointError as error:
        entries = []
        for path in glob.glob(os.path.join(glob.escape(save_path), "*.json")):
            if os.path.basename(path) != MANIFEST:
                try:
                    record = read_json(path)
                except CheckpointError:
                    continue
                if {"num_timesteps", "model", "replay_buffer"} <= set(record):
                    entries.append(record)
        warnings.warn(
            f"{error}: rebuilt the list of checkpoints from the {len(entries)} checkpoint records in {save_path}",
            CheckpointWarning,
        )
    else:
        entries = [] if manifest is None else manifest.get("checkpoints", [manifest])
    return sorted(entries, key=lambda entry: entry["num_timesteps"], reverse=True)


class AtomicCheckpointCallback(BaseCallback):
    """
    Save the model and (optionally) its replay buffer every ``save_freq`` env steps, crash-safely.

    Each file is written to a temporary file, fsynced and renamed; then a record of the checkpoint
    (``rl_model_N_steps.json``), and last the JSON manifest :data:`MANIFEST`, are written the same way. A process
    killed at any moment leaves the previous checkpoint intact and named by the manifest, so
    :func:`load_latest_checkpoint` never reads a half-written file. Checkpoints older than the ``keep_last`` newest
    are deleted once the manifest no longer names them, and so are checkpoints past the step training restarted
    from (those of an attempt that was resumed from an older checkpoint) and any other file of ``name_prefix``.

    :param save_freq: Checkpoint every this many env steps (``num_timesteps``, so the cadence survives a resume), once
        the rollout that reaches it is stored and trained on (at the start of the next one, or at the end of training).
    :param save_path: Folder of the checkpoints.
    :param save_replay_buffer: Also save the replay buffer (needed to resume off-policy training faithfully).
    :param keep_last: Complete checkpoints kept on disk (at least 1).
    :param name_prefix: Prefix of the checkpoint file names.
    :param run_id: Identity of the run, stored with every checkpoint. The callback refuses a folder that holds
        checkpoints of another run, and :func:`load_latest_checkpoint` refuses to resume them.
    :param verbose: 1 prints each checkpoint.
    """

    def __init__(
        self,
        save_freq: int,
        save_path: str,
        save_replay_buffer: bool = True,
        keep_last: int = 2,
        name_prefix: str = "rl_model",
        run_id: str | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if save_freq < 1 or keep_last < 1:
            raise ValueError(f"save_freq ({save_freq}) and keep_last ({keep_last}) must be at least 1.")
        self.save_freq = save_freq
        self.save_path = save_path
        self.save_replay_buffer = save_replay_buffer
        self.keep_last = keep_last
        self.name_prefix = name_prefix
        self.run_id = run_id
        self._last_saved = -1

    def _init_callback(self) -> None:
        os.makedirs(self.save_path, exist_ok=True)
        remove_half_written(self.save_path)
        entries = list_checkpoints(self.save_path)
        check_run_id(self.save_path, entries, self.run_id)
        # The model was loaded from a checkpoint at its step (or starts at 0): the next save is due after it.
        self._last_saved = self.model.num_timesteps if entries else -1

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        # Not in _on_step (before the step's transition is stored) nor at rollout end (before the step's gradient
        # update): here the buffer and the weights both include the last step, so a resume loses no update.
        self.num_timesteps = self.model.num_timesteps
        if self.num_timesteps // self.save_freq > max(self._last_saved, 0) // self.save_freq:
            self.save()

    def save(self) -> dict[str, Any]:
        """
        Write a checkpoint of the current state now.

        :return: The new manifest.
        """
        steps = self.num_timesteps
        entry: dict[str, Any] = dict(
            num_timesteps=steps,
            n_updates=getattr(self.model, "_n_updates", 0),
            model=f"{self.name_prefix}_{steps}_steps.zip",
            replay_buffer=None,
            run_id=self.run_id,
        )
        atomic_write(os.path.join(self.save_path, entry["model"]), self.model.save)
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            entry["replay_buffer"] = f"{self.name_prefix}_replay_buffer_{steps}_steps.pkl"
            atomic_write(os.path.join(self.save_path, entry["replay_buffer"]), self.model.save_replay_buffer)  # type: ignore[attr-defined]
        write_json_atomic(os.path.join(self.save_path, record_name(entry["model"])), entry)
        # Checkpoints past this step are of an attempt that was resumed from an older one: they go too.
        history = [e for e in reversed(list_checkpoints(self.save_path)) if e["num_timesteps"] < steps] + [entry]
        kept = history[-self.keep_last :]
        manifest = dict(entry, checkpoints=kept)
        write_json_atomic(os.path.join(self.save_path, MANIFEST), manifest)
        # Only now that the manifest no longer names them may other checkpoints' files go, each record first (so a
        # checkpoint never looks complete without its files), including those a kill left before they went.
        named = {name for e in kept for name in (record_name(e["model"]), e["model"], e["replay_buffer"]) if name}
        for name in sorted(os.listdir(self.save_path), key=lambda name: not name.endswith(".json")):
            if name.startswith(f"{self.name_prefix}_") and name not in named:
                os.remove(os.path.join(self.save_path, name))
        self._last_saved = steps
        if self.verbose >= 1:
            print(f"Checkpoint at {steps} steps in {self.save_path}")
        return manifest

    def _on_training_end(self) -> None:
        # The end of learn() is a checkpoint too, so a resume after a finished run has nothing left to redo.
        if self.num_timesteps != self._last_saved:
            self.save()


def check_run_id(save_path: str, entries: list[dict[str, Any]], run_id: str | None) -> None:
    """
    :param save_path: Checkpoint folder.
    :param entries: Its checkpoints (:func:`list_checkpoints`).
    :param run_id: The identity of the run that uses the folder (None: not checked).
    :raises CheckpointError: If a checkpoint belongs to another run.
    """
    others = sorted({str(e.get("run_id")) for e in entries if e.get("run_id") != run_id})
    if run_id is not None and others:
        raise CheckpointError(
            f"{save_path} holds checkpoints of another run (run_id {', '.join(others)}, not {run_id}): "
            "give each run its own output folder"
        )


def load_latest_checkpoint(
    save_path: str,
    env: GymEnv | None,
    algo_class: type[BaseAlgorithm],
    device: str = "auto",
    load_replay_buffer: bool = True,
    run_id: str | None = None,
    **kwargs: Any,
) -> BaseAlgorithm:
    """
    Load the newest complete checkpoint written by :class:`AtomicCheckpointCallback`, with its replay buffer.

    A checkpoint whose files fail to load (damaged on disk) is skipped, with a warning that names it, for the next
    older one. Continue training with ``model.learn(total - model.num_timesteps, reset_num_timesteps=False)``.

    :param save_path: Checkpoint folder.
    :param env: Env to attach (needed to keep training and for HER buffers).
    :param algo_class: Algorithm class of the checkpointed model.
    :param device: Torch device.
    :param load_replay_buffer: Also restore the replay buffer (its last, cut-off episode is truncated).
    :param run_id: The run's identity: checkpoints of any other run are refused (None: not checked).
    :param kwargs: Passed to ``algo_class.load``.
    :return: The model, ``num_timesteps`` as at the checkpoint.
    :raises FileNotFoundError: If the folder holds no complete checkpoint.
    :raises CheckpointError: If it holds another run's checkpoints, or none of its checkpoints loads.
    """
    entries = list_checkpoints(save_path)
    if not entries:
        raise FileNotFoundError(f"No complete checkpoint in {save_path} (no {MANIFEST}).")
    check_run_id(save_path, entries, run_id)
    damaged: list[str] = []
    for entry in entries:
        try:
            model = algo_class.load(existing_file(save_path, entry["model"]), env=env, device=device, **kwargs)
            if load_replay_buffer and entry["replay_buffer"] is not None:
                model.load_replay_buffer(existing_file(save_path, entry["replay_buffer"]))  # type: ignore[attr-defined]
        except Exception as error:  # any failure to read a checkpoint's files: try the older one
            damaged.append(f"{entry['num_timesteps']} steps ({type(error).__name__}: {error})")
            continue
        if damaged:
            warnings.warn(
                f"Damaged checkpoint(s) in {save_path} at {'; '.join(damaged)}: "
                f"resumed from the newest complete one, at {entry['num_timesteps']} steps ({entry['model']})",
                CheckpointWarning,
            )
        return model
    raise CheckpointError(f"No checkpoint in {save_path} loads: {'; '.join(damaged)}")


def existing_file(save_path: str, name: str) -> str:
    """
    :param save_path: A checkpoint folder.
    :param name: A file name in it.
    :return: Its path.
    :raises FileNotFoundError: If it is missing (SB3 would append a suffix to the path and report that one instead).
    """
    path = os.path.join(save_path, name)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path} is missing")
    return path
