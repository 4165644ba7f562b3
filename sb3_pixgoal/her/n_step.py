"""
n-step returns inside an episode, for goal-relabelling buffers: the rewards of the n steps are labelled against the
sample's (possibly relabelled) goal, so the buffer labels them first and this module sums them.

Both HER buffers of the package use it (SB3's ``NStepReplayBuffer`` does not take Dict observations). The window of a
transition at position ``t`` is ``t, ..., t + n - 1``, cut at the episode's last transition: there the episode ended
(a termination, which stops the bootstrap, or a time limit, which does not).
"""

from typing import NamedTuple

import numpy as np


class NStepWindow(NamedTuple):
    """
    :param positions: ``(B, n)`` positions in the episode of the window's transitions, the cut-off ones repeating
        the last valid one: the last column is the transition whose next state the target bootstraps from.
    :param valid: ``(B, n)`` whether each step lies in the episode.
    :param n_valid: ``(B,)`` number of steps in the window, at least 1.
    """

    positions: np.ndarray
    valid: np.ndarray
    n_valid: np.ndarray


def check_n_steps(n_steps: int) -> int:
    """
    :param n_steps: Steps of the return.
    :return: It, as an int.
    :raises ValueError: If it is below 1.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps={n_steps} must be >= 1 (1: one-step TD targets).")
    return int(n_steps)


def n_step_window(t: np.ndarray, ep_length: np.ndarray, n_steps: int) -> NStepWindow:
    """
    :param t: Positions of the sampled transitions in their episodes.
    :param ep_length: Lengths of their (finished) episodes.
    :param n_steps: Steps of the return, at least 1.
    :return: The window of each transition.
    """
    positions = np.asarray(t, np.int64)[:, None] + np.arange(check_n_steps(n_steps))
    valid = positions < np.asarray(ep_length, np.int64)[:, None]
    last = np.minimum(positions[:, -1], np.asarray(ep_length) - 1)
    return NStepWindow(np.minimum(positions, last[:, None]), valid, valid.sum(axis=1))


def n_step_return(rewards: np.ndarray, window: NStepWindow, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """
    :param rewards: ``(B, n)`` rewards of the window's steps against the sample's goal (cut-off steps ignored).
    :param window: The windows, from :func:`n_step_window`.
    :param gamma: Discount factor.
    :return: ``sum_k gamma ** k * r_k`` over the valid steps, ``(B,)`` float32, and the discount of the bootstrap,
        ``gamma ** n_valid``, ``(B,)`` float32.
    """
    powers = gamma ** np.arange(rewards.shape[1], dtype=np.float64)
    returns = (np.where(window.valid, rewards, 0.0) * powers).sum(axis=1)
    return returns.astype(np.float32), (gamma ** window.n_valid.astype(np.float64)).astype(np.float32)
