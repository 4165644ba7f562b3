"""The actor's saturation: the share of its action components at the action bounds, and the dead-seed warning."""

import warnings

import numpy as np
import torch as th

#: A component counts as at its bound from this share of the half-range on: tanh(2.65) = 0.99.
SATURATION_LEVEL = 0.99
#: A deterministic actor counts as collapsed when at least this share of its components is at the bounds ...
COLLAPSE_SATURATION = 0.95
#: ... over this many consecutive actor updates (TD3 steps the actor every ``policy_delay`` updates).
COLLAPSE_WINDOW = 1000
#: Where the docs say what a collapsed actor is and what to do about it.
COLLAPSE_DOCS = "docs/contrastive_td3.md#dead-seeds"


class ActorSaturationWarning(UserWarning):
    """The deterministic actor has been at its action bounds on nearly every component for a sustained window."""


def action_saturation(actions: th.Tensor | np.ndarray, low: float | np.ndarray = -1.0, high: float | np.ndarray = 1.0):
    """
    :param actions: Actions ``(..., action_dim)``.
    :param low: Lower action bound (scalar or per component).
    :param high: Upper action bound.
    :return: The share of components within ``1 - SATURATION_LEVEL`` of the half-range from a bound: a 0-dim tensor
        for a tensor (no host sync), a float for an array.
    """
    center, half_range = (high + low) / 2, (high - low) / 2
    if isinstance(actions, th.Tensor):
        return ((actions - center).abs() >= SATURATION_LEVEL * half_range).float().mean()
    return float(np.mean(np.abs(np.asarray(actions) - center) >= SATURATION_LEVEL * half_range))


def collapse_message(saturation: float, n_updates: int, window: int = COLLAPSE_WINDOW) -> str:
    """
    :param saturation: The actor's mean saturation over the window.
    :param n_updates: The update at which the window ended.
    :param window: Actor updates in the window.
    :return: The one-line warning for a collapsed actor.
    """
    return (
        f"The actor put {saturation:.0%} of its action components at the bounds on every training batch of the last "
        f"{window} actor updates (update {n_updates}): it has likely collapsed onto a constant bang-bang action and "
        f"will not learn from here. See {COLLAPSE_DOCS} for the cause and the fix."
    )


class SaturationMonitor:
    """
    Watches the actor's saturation on its training batches and warns, once per run, when it has stayed at or above
    ``threshold`` for ``window`` consecutive actor updates.

    :param threshold: Saturation that counts as collapsed.
    :param window: Consecutive actor updates at or above it before the warning.
    """

    def __init__(self, threshold: float = COLLAPSE_SATURATION, window: int = COLLAPSE_WINDOW) -> None:
        if not 0 < threshold <= 1 or window < 1:
            raise ValueError(f"threshold={threshold} must lie in (0, 1] and window={window} must be >= 1.")
        self.threshold = threshold
        self.window = window
        self.streak = 0
        self.streak_sum = 0.0
        self.warned_at: int | None = None

    def update(self, n_updates: int, saturation: float) -> bool:
        """
        :param n_updates: The model's update count at this actor update.
        :param saturation: The actor's saturation on that update's batch.
        :return: Whether this call raised the warning.
        """
        if saturation >= self.threshold:
            self.streak += 1
            self.streak_sum += saturation
        else:
            self.streak, self.streak_sum = 0, 0.0
        if self.warned_at is not None or self.streak < self.window:
            return False
        self.warned_at = n_updates
        message = collapse_message(self.streak_sum / self.streak, n_updates, self.window)
        warnings.warn(message, ActorSaturationWarning, stacklevel=2)
        return True
