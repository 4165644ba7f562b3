"""Distance and success on true states, shared by the envs (``info``) and the HER buffer (oracle reward, statistics)."""

from collections.abc import Callable

import numpy as np

#: ``distance_fn(states, goal_states) -> distances``, vectorised over leading axes: ``(..., D), (..., D) -> (...)``.
DistanceFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: ``success_fn(state, goal_state) -> bool``, on one state.
SuccessFn = Callable[[np.ndarray, np.ndarray], bool]


def state_distance(states: np.ndarray, goal_states: np.ndarray, distance_fn: DistanceFn | None = None) -> np.ndarray:
    """
    :param states: True states ``(N, D)``.
    :param goal_states: Goal states ``(N, D)``.
    :param distance_fn: The env's distance (None: the L2 norm of the difference).
    :return: Distances ``(N,)``.
    """
    if distance_fn is None:
        return np.linalg.norm(states - goal_states, axis=-1)
    return np.asarray(distance_fn(states, goal_states), dtype=np.float64).reshape(len(states))


def state_success(
    states: np.ndarray,
    goal_states: np.ndarray,
    distance: np.ndarray,
    threshold: float | None,
    success_fn: SuccessFn | None = None,
) -> np.ndarray | None:
    """
    :param states: True states ``(N, D)``.
    :param goal_states: Goal states ``(N, D)``.
    :param distance: Their :func:`state_distance`.
    :param threshold: Success radius on ``distance``.
    :param success_fn: The env's own success on one state, which decides where given.
    :return: Success ``(N,)`` bool, None with neither ``success_fn`` nor ``threshold``.
    """
    if success_fn is not None:
        return np.array([bool(success_fn(state, goal)) for state, goal in zip(states, goal_states, strict=True)], bool)
    return None if threshold is None else distance < threshold
