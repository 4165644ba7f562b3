"""
The actor's saturation and spread, and the dead-seed warning.

A dead seed's deterministic actor gives one constant action, whatever the frame and goal, with its components at the
action bounds, where tanh's gradient has vanished. Saturation alone does not mark it: bang-bang control (many
components at the bounds, but different ones for different inputs) can be right, and a dead actor can have one
component drift off its bound. A constant action alone does not either: an untrained actor gives near-zero actions.
"""

import warnings

import numpy as np
import torch as th

#: A component counts as at its bound from this share of the half-range on: tanh(2.65) = 0.99.
SATURATION_LEVEL = 0.99
#: An actor counts as collapsed when at least this share of its action components is at the bounds ...
COLLAPSE_SATURATION = 0.5
#: ... and its actions spread over the batch by less than this share of the half-range (a constant action) ...
COLLAPSE_SPREAD = 0.01
#: ... on every one of this many consecutive actor updates (TD3 steps the actor every ``policy_delay`` updates).
COLLAPSE_WINDOW = 500
#: Where the docs say what a collapsed actor is and what to do about it.
COLLAPSE_DOCS = "docs/contrastive_td3.md#dead-seeds"


class ActorSaturationWarning(UserWarning):
    """The deterministic actor has given one constant action at its bounds for a sustained window."""


Actions = th.Tensor | np.ndarray
Bound = float | np.ndarray


def action_saturation(actions: Actions, low: Bound = -1.0, high: Bound = 1.0) -> th.Tensor | float:
    """
    :param actions: Actions ``(n, action_dim)``.
    :param low: Lower action bound (scalar or per component).
    :param high: Upper action bound.
    :return: The share of components within ``1 - SATURATION_LEVEL`` of the half-range from a bound: a 0-dim tensor
        for a tensor (no host sync), a float for an array.
    """
    center, half_range = (high + low) / 2, (high - low) / 2
    if isinstance(actions, th.Tensor):
        return ((actions - center).abs() >= SATURATION_LEVEL * half_range).float().mean()
    return float(np.mean(np.abs(np.asarray(actions) - center) >= SATURATION_LEVEL * half_range))


def action_spread(actions: Actions, low: Bound = -1.0, high: Bound = 1.0) -> th.Tensor | float:
    """
    :param actions: Actions ``(n, action_dim)``, ``n >= 2``.
    :param low: Lower action bound (scalar or per component).
    :param high: Upper action bound.
    :return: Each component's standard deviation over the ``n`` actions as a share of its half-range, averaged over
        the components: 0 for one constant action. A 0-dim tensor for a tensor (no host sync), a float for an array.
    """
    half_range = (high - low) / 2
    if isinstance(actions, th.Tensor):
        return (actions.std(dim=0, correction=0) / half_range).mean()  # as numpy's, so train/ and eval/ agree
    return float(np.mean(np.asarray(actions).std(axis=0) / half_range))


def is_collapsed(saturation: float, spread: float) -> bool:
    """
    :param saturation: :func:`action_saturation` of a batch of the deterministic actor's actions.
    :param spread: :func:`action_spread` of the same batch.
    :return: Whether they show a collapsed actor: one constant action, at the bounds.
    """
    return saturation >= COLLAPSE_SATURATION and spread < COLLAPSE_SPREAD


def collapse_message(saturation: float, spread: float, n_updates: int, window: int = COLLAPSE_WINDOW) -> str:
    """
    :param saturation: The actor's mean saturation over the window.
    :param spread: Its mean spread over the window.
    :param n_updates: The update at which the window ended.
    :param window: Actor updates in the window.
    :return: The one-line warning for a collapsed actor.
    """
    return (
        f"The actor gave one constant action (spread {spread:.1%} of the half-range) with {saturation:.0%} of its "
        f"components at the bounds on every training batch of the last {window} actor updates (update {n_updates}): "
        "it has collapsed and learns nothing until the critic regains signal. The likely cause is collapsed latents, "
        "which leave the rewards no spread (train/latent_std, train/reward_std near 0); pre_tanh_coef > 0 (1e-3 by "
        f"default) holds the actor off the bounds meanwhile. See {COLLAPSE_DOCS}."
    )


class SaturationMonitor:
    """
    Watches the actor on its training batches and warns, once per run, when it has stayed collapsed
    (:func:`is_collapsed`) for ``window`` consecutive actor updates.

    :param window: Consecutive collapsed actor updates before the warning.
    """

    def __init__(self, window: int = COLLAPSE_WINDOW) -> None:
        if window < 1:
            raise ValueError(f"window={window} must be >= 1.")
        self.window = window
        self.streak = 0
        self.streak_sums = np.zeros(2)
        self.warned_at: int | None = None

    def update(self, n_updates: int, saturation: float, spread: float) -> bool:
        """
        :param n_updates: The model's update count at this actor update.
        :param saturation: The actor's saturation on that update's batch.
        :param spread: The spread of its actions on that batch.
        :return: Whether this call raised the warning.
        """
        if is_collapsed(saturation, spread):
            self.streak += 1
            self.streak_sums += (saturation, spread)
        else:
            self.streak, self.streak_sums = 0, np.zeros(2)
        if self.warned_at is not None or self.streak < self.window:
            return False
        self.warned_at = n_updates
        saturation, spread = self.streak_sums / self.streak
        warnings.warn(collapse_message(saturation, spread, n_updates, self.window), ActorSaturationWarning, stacklevel=2)
        return True
