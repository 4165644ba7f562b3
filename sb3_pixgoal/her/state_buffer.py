"""
SB3's HER replay buffer with the package's goal mix and n-step returns, for goal envs on vectors (the true-state
control, :class:`~sb3_pixgoal.envs.true_state.TrueStateGoalEnv`).
"""

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.her.goal_selection_strategy import GoalSelectionStrategy

from sb3_pixgoal.her.goal_mix import GoalMix, make_goal_mix
from sb3_pixgoal.her.n_step import check_n_steps, n_step_return, n_step_window


class StateHerReplayBuffer(HerReplayBuffer):
    """
    :class:`~stable_baselines3.HerReplayBuffer` whose relabelled goals follow a :class:`~sb3_pixgoal.her.goal_mix.GoalMix`
    and whose targets may be n-step returns.

    Every reward, of real and relabelled goals alike, is ``env.compute_reward(next_achieved_goal, goal, infos)`` of the
    first env, vectorised over the batch (and over the n steps of each window), so that the n rewards of a window are
    all labelled against the sample's goal. The share of sampled transitions whose next state already reaches its goal
    (the env's ``compute_success``, where it has one) is kept for :meth:`pop_reached_fraction`.

    :param buffer_size: Max number of transitions.
    :param observation_space: Dict of ``observation``, ``achieved_goal``, ``desired_goal`` vectors.
    :param action_space: Action space.
    :param env: The training VecEnv (its first env's ``compute_reward`` labels the rewards).
    :param device: PyTorch device.
    :param n_envs: Number of parallel envs.
    :param optimize_memory_usage: Not supported by HER (must be False).
    :param handle_timeout_termination: Bootstrap through time limits.
    :param n_sampled_goal: Relabelled goals per real one (``her_ratio = 1 - 1 / (n_sampled_goal + 1)``).
    :param goal_selection_strategy: Must be ``future``: the goal mix replaces it.
    :param copy_info_dict: Store infos and pass them to ``compute_reward``.
    :param goal_mix: Where relabelled goals come from (:func:`~sb3_pixgoal.her.goal_mix.make_goal_mix`; None: HER's
        ``future``).
    :param n_steps: Steps of the return (1: TD3's one-step target).
    :param gamma: Discount of the n-step return (the algorithm's ``gamma``).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        env: VecEnv,
        device: Any = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_sampled_goal: int = 4,
        goal_selection_strategy: GoalSelectionStrategy | str = "future",
        copy_info_dict: bool = False,
        *,
        goal_mix: GoalMix | dict[str, Any] | None = None,
        n_steps: int = 1,
        gamma: float = 0.99,
    ) -> None:
        super().__init__(
            buffer_size, observation_space, action_space, env, device, n_envs, optimize_memory_usage,
            handle_timeout_termination, n_sampled_goal, goal_selection_strategy, copy_info_dict,
        )  # fmt: skip
        if self.goal_selection_strategy != GoalSelectionStrategy.FUTURE:
            raise ValueError("StateHerReplayBuffer draws goals from its goal_mix: leave goal_selection_strategy 'future'.")
        self.goal_mix = make_goal_mix(goal_mix)
        self.n_steps = check_n_steps(n_steps)
        self.gamma = float(gamma)
        self._reached_sum, self._reached_batches = 0.0, 0  # since the last pop_reached_fraction()

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> DictReplayBufferSamples:  # type: ignore[override]
        """
        :param batch_size: Number of transitions; the first ``batch_size - int(her_ratio * batch_size)`` keep their
            goal, the others are relabelled.
        :param env: Associated VecNormalize, to normalize observations and rewards.
        :return: The samples; ``discounts`` is ``gamma ** k`` of each n-step return (None for one-step targets).
        """
        is_valid = self.ep_length > 0
        if not np.any(is_valid):
            raise RuntimeError("Unable to sample before the end of the first episode: raise learning_starts.")
        valid = np.flatnonzero(is_valid)
        batch_indices, env_indices = np.unravel_index(np.random.choice(valid, size=batch_size), is_valid.shape)
        n_real = batch_size - int(self.her_ratio * batch_size)
        ep_start = self.ep_start[batch_indices, env_indices]
        ep_length = self.ep_length[batch_indices, env_indices]
        t = (batch_indices - ep_start) % self.buffer_size

        goals = self.observations["desired_goal"][batch_indices, env_indices].copy()
        goal_t, is_random = self.goal_mix.sample(t[n_real:], ep_length[n_real:])
        goal_rows = (ep_start[n_real:] + goal_t) % self.buffer_size
        goal_envs = env_indices[n_real:].copy()
        if is_random.any():
            goal_rows[is_random], goal_envs[is_random] = np.unravel_index(
                np.random.choice(valid, size=int(is_random.sum())), is_valid.shape
            )
        goals[n_real:] = self.next_observations["achieved_goal"][goal_rows, goal_envs]

        window = n_step_window(t, ep_length, self.n_steps)
        rows = (ep_start[:, None] + window.positions) % self.buffer_size
        rewards = self._label(rows, env_indices, goals)
        last = rows[:, -1]  # the window's last valid transition (cut-off steps repeat it)
        returns, discounts = n_step_return(rewards, window, self.gamma)

        obs = {key: value[batch_indices, env_indices] for key, value in self.observations.items()}
        next_obs = {key: value[last, env_indices] for key, value in self.next_observations.items()}
        obs["desired_goal"] = next_obs["desired_goal"] = goals
        dones = self.dones[last, env_indices] * (1 - self.timeouts[last, env_indices])
        return DictReplayBufferSamples(
            observations={key: self.to_torch(value) for key, value in self._normalize_obs(obs, env).items()},  # type: ignore[union-attr]
            actions=self.to_torch(self.actions[batch_indices, env_indices]),
            next_observations={key: self.to_torch(value) for key, value in self._normalize_obs(next_obs, env).items()},  # type: ignore[union-attr]
            dones=self.to_torch(dones).reshape(-1, 1),
            rewards=self.to_torch(self._normalize_reward(returns.reshape(-1, 1), env)),
            discounts=self.to_torch(discounts).reshape(-1, 1) if self.n_steps > 1 else None,
        )

    def _label(self, rows: np.ndarray, env_indices: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """
        :param rows: ``(B, n)`` ring indices of each window's transitions.
        :param env_indices: ``(B,)`` their env.
        :param goals: ``(B, G)`` the samples' goals.
        :return: ``(B, n)`` rewards of reaching each goal with each step's next achieved goal.
        """
        assert self.env is not None, "StateHerReplayBuffer needs the env to label rewards: call set_env() after loading"
        batch, n = rows.shape
        envs = np.repeat(env_indices, n)
        achieved = self.next_observations["achieved_goal"][rows.reshape(-1), envs]
        repeated = np.repeat(goals, n, axis=0)
        infos = list(self.infos[rows.reshape(-1), envs]) if self.copy_info_dict else [{}] * len(achieved)
        rewards = self.env.env_method("compute_reward", achieved, repeated, infos, indices=[0])[0]
        if self.env.has_attr("compute_success"):
            first = np.arange(0, batch * n, n)
            reached = self.env.env_method("compute_success", achieved[first], goals, indices=[0])[0]
            self._reached_sum += float(np.mean(reached))
            self._reached_batches += 1
        return np.asarray(rewards, dtype=np.float32).reshape(batch, n)

    def pop_reached_fraction(self) -> float | None:
        """
        :return: The mean, over the batches sampled since the last call, of the share of transitions whose next state
            already reaches the sample's goal (None if none was sampled or the env has no ``compute_success``).
        """
        total, batches = self._reached_sum, self._reached_batches
        self._reached_sum, self._reached_batches = 0.0, 0
        return total / batches if batches else None

    def sample_achieved_states(self, n: int) -> np.ndarray:
        """
        :param n: Number of states, drawn with replacement.
        :return: ``(n, G)`` achieved goals (next states) of stored transitions of finished episodes.
        """
        is_valid = self.ep_length > 0
        if not np.any(is_valid):
            raise RuntimeError("No finished episode in the buffer yet: collect at least one episode first.")
        rows, envs = np.unravel_index(np.random.choice(np.flatnonzero(is_valid), size=n), is_valid.shape)
        return self.next_observations["achieved_goal"][rows, envs].copy()
