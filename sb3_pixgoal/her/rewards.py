"""
Latent reward functions for relabelling goal-reaching transitions from pixels.

Every function maps two latent batches ``x`` (next achieved goal) and ``y`` (desired goal),
both of shape ``(B, d)``, to rewards of shape ``(B,)`` in ``[-1, 0]``: 0 means "goal reached".
They are looked up by name with :func:`get_reward_fn`; a user callable ``(x, y) -> rewards``
can be passed instead.

Thresholds, and how the sparse and dense variants line up (used by :func:`reward_decision_threshold`):

- ``cosine_sparse``: success iff ``cos(x, y) > eps``, ``eps = 0.95`` by default.
  ``cosine_dense`` (``max(cos, 0) - 1``) makes the same decision at ``reward >= eps - 1 = -0.05``.
  ``cosine_sqrt_dense`` (``-sqrt(1 - max(cos, 0))``) makes it at ``reward >= -sqrt(1 - eps) ~ -0.224``.
- ``l2_sparse``: success iff ``||x - y|| < eps``, ``eps = ln 2 ~ 0.693`` by default, chosen so that
  ``exp_l2_dense`` (``exp(-||x - y||) - 1``) makes the same decision at ``reward >= -0.5``.
  L2 rewards depend on the latent scale: tune ``eps`` to your encoder.
"""

import functools
import math
from collections.abc import Callable

import numpy as np
import torch as th
import torch.nn.functional as F

RewardFn = Callable[[th.Tensor, th.Tensor], th.Tensor]

#: Default threshold of ``cosine_sparse`` (cosine similarity above which a goal counts as reached).
DEFAULT_COSINE_EPS = 0.95
#: Default threshold of ``l2_sparse``: ``exp_l2_dense >= -0.5`` is then the same decision.
DEFAULT_L2_EPS = math.log(2.0)
#: Decision threshold for sparse rewards (values are exactly 0 or -1).
SPARSE_DECISION_THRESHOLD = -0.5


def _cosine(x: th.Tensor, y: th.Tensor) -> th.Tensor:
    # eps guards against zero latents (cosine is then 0, i.e. "not reached")
    return F.cosine_similarity(x, y, dim=-1, eps=1e-8)


def cosine_sparse(x: th.Tensor, y: th.Tensor, eps: float = DEFAULT_COSINE_EPS) -> th.Tensor:
    """
    Sparse cosine reward: 0 if ``cos(x, y) > eps`` else -1.

    :param x: Latents of the next achieved goal, shape ``(B, d)``
    :param y: Latents of the desired goal, shape ``(B, d)``
    :param eps: Cosine similarity threshold
    :return: Rewards of shape ``(B,)`` in ``{-1, 0}``
    """
    return (_cosine(x, y) > eps).to(x.dtype) - 1.0


def cosine_dense(x: th.Tensor, y: th.Tensor) -> th.Tensor:
    """
    Dense cosine reward: ``max(cos(x, y), 0) - 1``.

    Identical latents give 0, orthogonal ones -1. Anti-aligned latents are clamped to -1
    so that every reward lies in ``[-1, 0]``.

    :param x: Latents of the next achieved goal, shape ``(B, d)``
    :param y: Latents of the desired goal, shape ``(B, d)``
    :return: Rewards of shape ``(B,)`` in ``[-1, 0]``
    """
    return _cosine(x, y).clamp(0.0, 1.0) - 1.0


def cosine_sqrt_dense(x: th.Tensor, y: th.Tensor) -> th.Tensor:
    """
    Square-root dense cosine reward: ``-sqrt(1 - max(cos(x, y), 0))``, i.e. minus the distance between the unit
    latents ``||x/|x| - y/|y||| / sqrt(2)`` while ``cos >= 0``.

    ``cosine_dense`` is flat at the goal: for latents that vary smoothly with the state, ``1 - cos`` grows with the
    square of a small offset, so the last few pixels to the goal pay almost nothing. The square root makes the
    reward fall linearly with the offset instead, as a true-state ``-||s - g||`` reward does. Same decision as
    ``cosine_sparse`` at ``reward >= -sqrt(1 - eps)``.

    :param x: Latents of the next achieved goal, shape ``(B, d)``
    :param y: Latents of the desired goal, shape ``(B, d)``
    :return: Rewards of shape ``(B,)`` in ``[-1, 0]``
    """
    # The chord between unit vectors, not sqrt(1 - cos): the root would blow float rounding (1e-7) up to 3e-4.
    chord = th.linalg.vector_norm(F.normalize(x, dim=-1, eps=1e-8) - F.normalize(y, dim=-1, eps=1e-8), dim=-1)
    # zero latents have cosine 0 (see _cosine): "not reached", as for cosine_dense
    return th.where(_cosine(x, y) > 0, -(chord / math.sqrt(2.0)).clamp(max=1.0), -1.0)


def l2_sparse(x: th.Tensor, y: th.Tensor, eps: float = DEFAULT_L2_EPS) -> th.Tensor:
    """
    Sparse L2 reward: 0 if ``||x - y|| < eps`` else -1.

    :param x: Latents of the next achieved goal, shape ``(B, d)``
    :param y: Latents of the desired goal, shape ``(B, d)``
    :param eps: Distance threshold, ``ln 2`` by default (see module docstring)
    :return: Rewards of shape ``(B,)`` in ``{-1, 0}``
    """
    return (th.linalg.vector_norm(x - y, dim=-1) < eps).to(x.dtype) - 1.0


def exp_l2_dense(x: th.Tensor, y: th.Tensor) -> th.Tensor:
    """
    Dense L2 reward: ``exp(-||x - y||) - 1``.

    :param x: Latents of the next achieved goal, shape ``(B, d)``
    :param y: Latents of the desired goal, shape ``(B, d)``
    :return: Rewards of shape ``(B,)`` in ``(-1, 0]``
    """
    return th.exp(-th.linalg.vector_norm(x - y, dim=-1)) - 1.0


#: Latent reward functions by name. Sparse ones take an ``eps`` threshold.
REWARD_FNS: dict[str, Callable[..., th.Tensor]] = {
    "cosine_sparse": cosine_sparse,
    "cosine_dense": cosine_dense,
    "cosine_sqrt_dense": cosine_sqrt_dense,
    "l2_sparse": l2_sparse,
    "exp_l2_dense": exp_l2_dense,
}
_SPARSE_FNS = ("cosine_sparse", "l2_sparse")


def get_reward_fn(name_or_callable: str | RewardFn, eps: float | None = None) -> RewardFn:
    """
    Look up a latent reward function.

    :param name_or_callable: One of ``REWARD_FNS`` (``cosine_sparse``, ``cosine_dense``, ``cosine_sqrt_dense``,
        ``l2_sparse``, ``exp_l2_dense``) or a callable ``(x, y) -> rewards`` that is returned unchanged.
    :param eps: Threshold of a sparse function (``None``: its default). Dense functions do not
        use it for the reward value (it only sets :func:`reward_decision_threshold`).
    :return: A function ``(x, y) -> rewards`` with ``x``, ``y`` of shape ``(B, d)`` and rewards of shape ``(B,)``
    """
    if callable(name_or_callable):
        if eps is not None:
            raise ValueError("reward eps cannot be used with a custom reward callable: bind it in the callable instead.")
        return name_or_callable
    if name_or_callable not in REWARD_FNS:
        raise ValueError(f"Unknown reward function {name_or_callable!r}; valid names: {sorted(REWARD_FNS)}")
    fn = REWARD_FNS[name_or_callable]
    if eps is not None and name_or_callable.startswith("cosine") and not -1.0 <= eps < 1.0:
        raise ValueError(f"reward_eps={eps} for {name_or_callable!r}: a cosine similarity threshold lies in [-1, 1).")
    if eps is not None and not name_or_callable.startswith("cosine") and not eps > 0:
        raise ValueError(f"reward_eps={eps} for {name_or_callable!r}: an L2 distance threshold must be > 0.")
    if name_or_callable in _SPARSE_FNS and eps is not None:
        return functools.partial(fn, eps=eps)
    return fn


def reward_decision_threshold(name_or_callable: str | RewardFn, eps: float | None = None) -> float:
    """
    Reward value at or above which a transition counts as a "predicted success".

    Sparse rewards (and custom callables, assumed sparse): -0.5. ``cosine_dense``: ``eps - 1``
    (``eps`` defaults to the ``cosine_sparse`` default, 0.95, so -0.05); ``cosine_sqrt_dense``: ``-sqrt(1 - eps)``.
    ``exp_l2_dense``: ``exp(-eps) - 1``
    (``eps`` defaults to the ``l2_sparse`` default, ln 2, so -0.5). Each dense decision is thus the
    decision of its sparse counterpart with the same ``eps``.

    :param name_or_callable: Reward function name or callable
    :param eps: Threshold of the matching sparse function (``None``: its default)
    :return: Decision threshold
    """
    if name_or_callable == "cosine_dense":
        return (DEFAULT_COSINE_EPS if eps is None else eps) - 1.0
    if name_or_callable == "cosine_sqrt_dense":
        return -math.sqrt(1.0 - (DEFAULT_COSINE_EPS if eps is None else eps))
    if name_or_callable == "exp_l2_dense":
        return math.exp(-(DEFAULT_L2_EPS if eps is None else eps)) - 1.0
    return SPARSE_DECISION_THRESHOLD


def reward_agreement(
    rewards: th.Tensor | np.ndarray,
    success: th.Tensor | np.ndarray,
    threshold: float = SPARSE_DECISION_THRESHOLD,
) -> dict[str, float]:
    """
    How well a learned reward agrees with true-state success on a batch.

    Undefined statistics are reported as 0.0, never nan: the correlation when rewards or success
    are constant over the batch, the precision when nothing is predicted a success, the recall
    when nothing truly is.

    :param rewards: Rewards, any shape (flattened)
    :param success: True-state success (bool or 0/1), same number of elements
    :param threshold: ``rewards >= threshold`` is the predicted success
        (see :func:`reward_decision_threshold`; -0.5 suits sparse rewards)
    :return: ``reward_correlation`` (Pearson, reward vs success), ``reward_precision``, ``reward_recall``
        and ``reward_true_success_rate``
    """
    if isinstance(rewards, th.Tensor):
        rewards = rewards.detach().cpu().numpy()
    if isinstance(success, th.Tensor):
        success = success.detach().cpu().numpy()
    r = np.asarray(rewards, dtype=np.float64).reshape(-1)
    s = np.asarray(success, dtype=np.float64).reshape(-1)
    if r.shape != s.shape:
        raise ValueError(f"rewards and success must have the same number of elements, got {r.size} and {s.size}")
    true = s > 0.5
    predicted = r >= threshold
    r_c, s_c = r - r.mean(), s - s.mean()
    denom = math.sqrt(float(r_c @ r_c) * float(s_c @ s_c))
    n_hits = float(np.count_nonzero(predicted & true))
    n_pred, n_true = int(np.count_nonzero(predicted)), int(np.count_nonzero(true))
    return {
        "reward_correlation": float(r_c @ s_c) / denom if denom > 0 else 0.0,
        "reward_precision": n_hits / n_pred if n_pred > 0 else 0.0,
        "reward_recall": n_hits / n_true if n_true > 0 else 0.0,
        "reward_true_success_rate": float(true.mean()) if true.size > 0 else 0.0,
    }
