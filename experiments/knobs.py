"""
ContrastiveTD3 with the options of the ``action_l2_*`` and ``random_action_0.2-point_mass`` rows of docs/benchmarks.md
("Changes without a measured gain"): the action penalty of HER's DDPG, faded out or not, and HER's uniformly random
exploration actions.
Their defaults are off, and then :class:`ActionPenaltyTD3` trains exactly as :class:`~sb3_pixgoal.ContrastiveTD3`.
"""

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.noise import ActionNoise

from sb3_pixgoal import ContrastiveTD3


class ActionPenaltyTD3(ContrastiveTD3):
    """
    :class:`~sb3_pixgoal.ContrastiveTD3` with an action penalty on the actor loss and random exploration actions.

    The penalty targets a policy that learns full-strength actions right up to the goal and overshoots goals next to a
    wall: near the goal the Q gradient is flat, so the penalty is what is left to shape the action there. Gaussian
    noise cannot turn a saturated action around, so a policy that presses the mass into a wall never tries leaving it;
    random actions supply that step. ``train/action_l2_loss`` logs the mean squared action and
    ``train/action_l2_weight`` the penalty's weight, averaged over the actor updates of each ``train`` call.

    :param args: ContrastiveTD3's positional arguments.
    :param action_l2: Weight of the mean squared action (in ``[-1, 1]`` units) added to the actor loss, as in HER's
        DDPG (``action_l2``, 1.0 there); 0 is plain TD3.
    :param action_l2_until: None keeps ``action_l2`` for the whole run. A number of gradient updates makes the weight
        fall linearly from ``action_l2`` to 0 at that update, after which the actor follows the critic alone (a
        constant penalty holds the policy where the critic's pull and the penalty balance).
    :param random_action_prob: Chance that an exploration step after ``learning_starts`` takes an action drawn
        uniformly from the action box instead of the policy's action plus ``action_noise``, HER's behaviour policy
        (``random_eps``). ``predict`` and evaluation are unchanged.
    :param kwargs: ContrastiveTD3's keyword arguments.
    """

    def __init__(
        self,
        *args: Any,
        action_l2: float = 0.0,
        action_l2_until: int | None = None,
        random_action_prob: float = 0.0,
        **kwargs: Any,
    ) -> None:
        if action_l2 < 0:
            raise ValueError(f"action_l2={action_l2} is negative; it is a penalty weight, use 0 to disable it.")
        if action_l2_until is not None and (action_l2_until < 1 or action_l2 == 0):
            raise ValueError(
                f"action_l2_until={action_l2_until} with action_l2={action_l2}: give a number of updates >= 1 and a "
                "positive action_l2 to fade, or None for a constant penalty."
            )
        if not 0.0 <= random_action_prob <= 1.0:
            raise ValueError(f"random_action_prob={random_action_prob} is not a probability: give a value in [0, 1].")
        self.action_l2 = action_l2
        self.action_l2_until = action_l2_until
        self.random_action_prob = random_action_prob
        # (weight, penalty) of each actor update of the current train() call.
        self._action_l2_logs: list[tuple[float, th.Tensor]] = []
        super().__init__(*args, **kwargs)

    def _action_l2_weight(self) -> float:
        """
        :return: The penalty's weight at the current update.
        """
        if self.action_l2_until is None:
            return self.action_l2
        return self.action_l2 * max(0.0, 1.0 - self._n_updates / self.action_l2_until)

    def _actor_loss(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        loss = super()._actor_loss(features, actions)
        weight = self._action_l2_weight()
        if weight != 0:
            penalty = actions.pow(2).mean()
            self._action_l2_logs.append((weight, penalty.detach()))
            loss = loss + weight * penalty
        return loss

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self._action_l2_logs = []
        super().train(gradient_steps, batch_size)
        if self._action_l2_logs:
            weights, penalties = zip(*self._action_l2_logs, strict=True)
            # One host sync per call, as ContrastiveTD3 does for its own losses.
            self.logger.record("train/action_l2_loss", float(np.mean(th.stack(penalties).tolist())))
            self.logger.record("train/action_l2_weight", float(np.mean(weights)))

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        if self.random_action_prob > 0 and self.num_timesteps >= learning_starts:
            # np.random, like SB3's action noise: seeded by set_random_seed.
            random = np.random.rand(n_envs) < self.random_action_prob
            if random.any():
                buffer_action[random] = np.random.uniform(-1.0, 1.0, (int(random.sum()), *buffer_action.shape[1:]))
                action[random] = self.policy.unscale_action(buffer_action[random])
        return action, buffer_action

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_action_l2_logs"]
