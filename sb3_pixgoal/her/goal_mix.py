"""
Where relabelled goals come from: the transition's own next state, a later state of its episode, or any state in the
buffer, as OGBench's goal-conditioned agents mix them (20% current, 50% geometric future, 30% random for the value).

Both HER buffers of the package (:class:`~sb3_pixgoal.her.buffers.EncoderHerReplayBuffer` on frames,
:class:`~sb3_pixgoal.her.state_buffer.StateHerReplayBuffer` on true states) draw their relabelled goals here.
A goal is named by the position ``goal_t`` in an episode of the transition whose next state it is (HER's convention):
``goal_t = t`` is the state the sampled transition reaches.
"""

from dataclasses import dataclass
from typing import Any

import numpy as np

#: The goal kinds, in the order of :attr:`GoalMix.fractions`.
GOAL_KINDS = ("current", "future", "random")


@dataclass(frozen=True)
class GoalMix:
    """
    Fractions of the relabelled goals of each kind; they sum to 1.

    :param current: The transition's own next state (``goal_t = t``): a goal reached by construction.
    :param future: A later state of the same episode (``goal_t`` in ``[t, ep_length)``): HER's ``future``.
    :param random: The next state of a transition drawn uniformly from the buffer (any episode).
    :param future_discount: None: future goals uniform over the rest of the episode (HER's ``future``); a discount
        ``gamma`` in ``(0, 1)``: ``goal_t = t + k - 1`` with ``k ~ Geometric(1 - gamma)``, clipped to the episode's
        last transition (OGBench's ``value_geom_sample``).
    """

    current: float = 0.0
    future: float = 1.0
    random: float = 0.0
    future_discount: float | None = None

    def __post_init__(self) -> None:
        fractions = self.fractions
        if not all(np.isfinite(f) and f >= 0 for f in fractions) or not np.isclose(sum(fractions), 1.0):
            raise ValueError(
                f"goal_mix fractions current={self.current}, future={self.future}, random={self.random} must be >= 0 "
                "and sum to 1, e.g. dict(current=0.2, future=0.5, random=0.3)."
            )
        if self.future_discount is not None and not 0.0 < self.future_discount < 1.0:
            raise ValueError(
                f"goal_mix future_discount={self.future_discount} must lie in (0, 1) (None: uniform future goals)."
            )

    @property
    def fractions(self) -> tuple[float, float, float]:
        """:return: ``(current, future, random)``."""
        return (self.current, self.future, self.random)

    @property
    def is_her_future(self) -> bool:
        """:return: Whether this is HER's ``future`` alone (uniform future goals), which draws as SB3 does."""
        return self.future == 1.0 and self.future_discount is None

    def sample(self, t: np.ndarray, ep_length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Draw the goals of relabelled transitions, from ``np.random`` (which SB3 seeds).

        :param t: Positions of the transitions in their episodes.
        :param ep_length: Lengths of their episodes.
        :return: ``goal_t``, the position in the same episode of the transition whose next state is the goal, and
            ``is_random``, where the goal is instead to be drawn from the whole buffer (``goal_t`` is then ``t``).
        """
        if self.is_her_future:  # exactly upstream's draw, so that the default stays bitwise-identical
            return np.random.randint(t, ep_length), np.zeros(len(t), bool)
        kind = np.random.choice(len(GOAL_KINDS), size=len(t), p=np.asarray(self.fractions) / sum(self.fractions))
        goal_t = np.array(t, dtype=np.int64, copy=True)
        future = kind == GOAL_KINDS.index("future")
        if self.future_discount is None:
            goal_t[future] = np.random.randint(t[future], ep_length[future])
        else:
            offsets = np.random.geometric(1.0 - self.future_discount, size=int(future.sum()))
            goal_t[future] = np.minimum(t[future] + offsets - 1, ep_length[future] - 1)
        return goal_t, kind == GOAL_KINDS.index("random")


def make_goal_mix(goal_mix: "GoalMix | dict[str, Any] | None") -> GoalMix:
    """
    :param goal_mix: A :class:`GoalMix`, its fields as a dict (as a YAML config writes it), or None (HER's
        ``future``).
    :return: The goal mix.
    """
    if goal_mix is None:
        return GoalMix()
    if isinstance(goal_mix, GoalMix):
        return goal_mix
    if not isinstance(goal_mix, dict):
        raise TypeError(f"goal_mix must be a dict such as dict(current=0.2, future=0.5, random=0.3), got {goal_mix!r}.")
    unknown = sorted(set(goal_mix) - {"current", "future", "random", "future_discount"})
    if unknown:
        raise ValueError(f"Unknown goal_mix key(s) {unknown}: give current, future, random and future_discount.")
    if not set(goal_mix) & set(GOAL_KINDS):
        return GoalMix(**goal_mix)
    # Fractions left out are 0: dict(future=0.5, random=0.5) mixes those two.
    return GoalMix(**{"current": 0.0, "future": 0.0, "random": 0.0, **goal_mix})
