"""The final outputs of a trained run, each written atomically, ``summary.json`` last: what a finished run lacks is
written again from its final model."""

import json
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pixgoal.training.callbacks import rollout_episode
from sb3_pixgoal.training.checkpoints import atomic_write, write_json_atomic
from sb3_pixgoal.training.eval_sets import success_standard_error
from sb3_pixgoal.training.run_logs import wall_clock_seconds


def image_strip(frames: list[np.ndarray], goal: np.ndarray, scale: int = 3) -> np.ndarray:
    """
    :param frames: The agent's frames, channel-first RGB.
    :param goal: The goal frame, channel-first RGB.
    :param scale: Pixels per frame pixel.
    :return: The goal frame, a gap, then the agent's frames, HWC BGR (for cv2).
    """
    gap = np.full((goal.shape[1], 4, 3), 255, np.uint8)
    tiles = [goal.transpose(1, 2, 0), gap] + [frame.transpose(1, 2, 0) for frame in frames]
    strip = np.concatenate(tiles, axis=1)[:, :, ::-1]
    return np.kron(strip, np.ones((scale, scale, 1), np.uint8))


def final_outputs(settings: dict[str, Any]) -> list[str]:
    """
    :param settings: A run's settings.
    :return: The files it writes once trained, each atomically, ``summary.json`` last (a true-state control draws no
        ``rollouts.png``: it renders no frame).
    """
    draws = settings["eval_episodes"] and settings.get("observation", "pixels") == "pixels"
    return ["model.zip", "best_model.zip", *(["rollouts.png"] if draws else []), "summary.json"]


def missing_outputs(output: Path, settings: dict[str, Any], num_timesteps: int) -> list[str]:
    """
    :param output: A finished run's folder.
    :param settings: Its settings.
    :param num_timesteps: The env steps it was trained for.
    :return: Its final outputs that are missing or unreadable; all of them but an existing ``best_model.zip`` if
        ``summary.json`` (written last) is missing or describes another length (the outputs are then an earlier
        length's, or were cut short).
    """
    try:
        summary = json.loads((output / "summary.json").read_text())
    except (OSError, ValueError):
        summary = None
    stale = not isinstance(summary, dict) or summary.get("num_timesteps") != num_timesteps
    present = {
        "model.zip": not stale and zipfile.is_zipfile(output / "model.zip"),
        "best_model.zip": zipfile.is_zipfile(output / "best_model.zip"),
        "rollouts.png": not stale and (output / "rollouts.png").is_file() and (output / "rollouts.png").stat().st_size > 0,
        "summary.json": not stale,
    }
    return [name for name in final_outputs(settings) if not present[name]]


def write_rollouts(path: Path, model: Any, evaluation: Any, n_episodes: int) -> None:
    """
    Draw ``n_episodes`` episodes of the evaluation's first pairs, one strip of frames each, into a PNG, atomically.

    :param path: The PNG (``rollouts.png``).
    :param model: The model that acts.
    :param evaluation: The run's evaluation callback (its pairs and envs).
    :param n_episodes: Episodes drawn (at least 1).
    """
    import cv2

    strips = []
    for episode in range(n_episodes):
        start, goal = evaluation.pairs[episode % len(evaluation.pairs)]
        options = {"start_state": start, "goal_state": goal}
        observations, _ = rollout_episode(model, evaluation.envs[0], options=options)
        frames = [obs["observation"] for obs in observations]
        strips.append(image_strip(frames[:: max(1, len(frames) // 8)], observations[-1]["desired_goal"]))
    width = max(strip.shape[1] for strip in strips)
    grid = np.concatenate([np.pad(s, ((0, 6), (0, width - s.shape[1]), (0, 0)), constant_values=255) for s in strips])

    def write(tmp_path: str) -> None:
        if not cv2.imwrite(tmp_path, grid):  # cv2 reports a failed write by its return value alone
            raise OSError(f"cv2.imwrite could not write {path}")

    atomic_write(str(path), write)


def final_evaluation(model: Any, evaluation: Any) -> dict[str, Any]:
    """
    :param model: The trained model.
    :param evaluation: The run's evaluation callback, initialised on ``model``.
    :return: The last evaluation if it is of this model (at its step and its update: an evaluation at the last step
        may come before that step's updates), else a new one of it.
    """
    last = evaluation.evaluations[-1] if evaluation.evaluations else None
    now = (model.num_timesteps, getattr(model, "_n_updates", 0))
    if last is not None and (last["timesteps"], last.get("n_updates")) == now:
        return last
    return evaluation.evaluate()


def write_final_outputs(
    model: Any, evaluation: Any, settings: dict[str, Any], timesteps: int, resumed: tuple[Any, Any], write: list[str]
) -> dict[str, Any]:
    """
    Write the final outputs of a trained run, each atomically: the model, the default evaluation of it on the
    development set (the last logged one if it is of this model), the best model, ``rollouts.png``, and last
    ``summary.json``.

    :param model: The trained model.
    :param evaluation: The run's evaluation callback, initialised on ``model``.
    :param settings: The run's settings.
    :param timesteps: The run's length.
    :param resumed: The step and replay buffer size this invocation resumed from (None, None for a new run).
    :param write: The outputs to write (:func:`final_outputs`, or those of them that are missing).
    :return: The run's summary (as in ``summary.json``).
    """
    output = Path(settings["output"])
    if "model.zip" in write:
        atomic_write(str(output / "model.zip"), model.save)
    # The summary's success is the default evaluation of the final model, not a handful of rollouts.
    final = final_evaluation(model, evaluation)
    best = output / "best_model.zip"
    if "best_model.zip" in write and not zipfile.is_zipfile(best):  # the evaluation above did not write it
        if final["success_rate"] >= max(e["success_rate"] for e in evaluation.evaluations):
            atomic_write(str(best), model.save)
        else:
            warnings.warn(f"{best} is missing, and the best evaluation is not the final model's: it cannot be rebuilt.")
    if "rollouts.png" in write:
        write_rollouts(output / "rollouts.png", model, evaluation, settings["eval_episodes"])
    if "summary.json" not in write:
        return json.loads((output / "summary.json").read_text())
    summary = dict(
        env=settings["env"],
        run_id=settings["run_id"],
        timesteps=timesteps,
        num_timesteps=model.num_timesteps,
        n_updates=model._n_updates,
        resumed_from=resumed[0],
        replay_buffer_size_at_resume=resumed[1],
        success_rate=final["success_rate"],
        success_rate_se=success_standard_error(final["success_rate"], final["n_episodes"]),
        final_distance=final["final_distance"],
        eval_set=final["eval_set"],
        eval_pairs=final["n_episodes"],
        # training time up to the last row of progress.csv, summed over resumed segments (None without that log)
        wall_clock_s=wall_clock_seconds(output) if (output / "progress.csv").is_file() else None,
        output=str(output),
    )
    write_json_atomic(str(output / "summary.json"), summary)
    return summary
