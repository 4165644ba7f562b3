"""The losses and statistics of ContrastiveTD3's updates: kept as tensors during ``train()``, recorded in one host sync."""

import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger

from sb3_pixgoal.diagnostics.saturation import SaturationMonitor

# The losses logged under train/, and those that must stay finite, in the order in which an update computes them.
LOGGED_LOSSES = ("critic_loss", "actor_loss", "contrastive_loss")
CHECKED_LOSSES = ("contrastive_loss", "critic_loss", "actor_loss")
# The scales logged beside them under train/, to see a collapse coming: the critic's Q and its TD target, the latents'
# spread over the batch, the actor's pre-tanh output, its saturation (the share of components at the bounds) and the
# spread of its actions over the batch (0 for one constant action).
LOGGED_STATS = ("q_mean", "target_q_mean", "latent_std", "actor_pre_tanh_abs", "actor_saturation", "actor_spread")

#: Per loss or statistic name, ``(update number, value)`` of each update that computed it, in update order.
TrainLogs = dict[str, list[tuple[int, th.Tensor]]]


def new_train_logs() -> TrainLogs:
    """:return: Empty logs for one ``train()`` call."""
    return {name: [] for name in (*LOGGED_LOSSES, *LOGGED_STATS)}


def record_train_logs(logs: TrainLogs, logger: Logger, saturation_monitor: SaturationMonitor) -> None:
    """
    Record the mean of each logged loss and statistic, watch the actor's saturation, and raise if a loss was not
    finite.

    The losses stay tensors during ``train()``, so that a GPU update never waits on the host: this is its one host
    sync, once per call rather than once per update.

    :param logs: The call's logs.
    :param logger: The model's logger.
    :param saturation_monitor: The model's monitor of the actor's saturation.
    :raises FloatingPointError: At the first non-finite loss, by update and then in the order of the update.
    """
    names = [name for name in (*LOGGED_LOSSES, *LOGGED_STATS) if logs[name]]
    if not names:
        return
    flat = th.stack([loss for name in names for _, loss in logs[name]]).tolist()
    values: dict[str, list[float]] = {}
    for name in names:
        values[name], flat = flat[: len(logs[name])], flat[len(logs[name]) :]
        logger.record(f"train/{name}", float(np.mean(values[name])))
    actor_updates = [update for update, _ in logs["actor_saturation"]]
    for update, saturation, spread in zip(
        actor_updates, values.get("actor_saturation", []), values.get("actor_spread", []), strict=True
    ):
        saturation_monitor.update(update, saturation, spread)
    failures = [
        (update, CHECKED_LOSSES.index(name), name, value)
        for name in CHECKED_LOSSES
        if name in values
        for (update, _), value in zip(logs[name], values[name], strict=True)
        if not np.isfinite(value)
    ]
    if failures:
        update, _, name, value = min(failures)
        raise FloatingPointError(
            f"{name} became {value} at update {update}; lower the learning rates, "
            "check the rewards lie in [-1, 0], or train in float32."
        )
