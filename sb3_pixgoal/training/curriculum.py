"""
Diverse-goal curriculum (paper, section V): train on goals that the encoder finds most diverse among the agent's own
achieved goals (Algorithm 4 on replay frames), passed to the env through ``reset(options={"goal_state": ...})``.
"""

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_pixgoal.data.goal_subsets import encode_frames, select_diverse_goals
from sb3_pixgoal.her.buffers import EncoderHerReplayBuffer


class GoalPoolWrapper(gym.Wrapper):
    """
    Resets with a goal drawn from a pool of goal states, with probability ``pool_ratio``; otherwise (or while the
    pool is empty) the env samples its own goal. Explicit ``goal_state`` options always win.

    :param env: A pixel goal env accepting ``reset(options={"goal_state": ...})``.
    :param pool_ratio: Share of resets that use the pool once it is set.
    """

    def __init__(self, env: gym.Env, pool_ratio: float = 0.5) -> None:
        super().__init__(env)
        if not 0.0 <= pool_ratio <= 1.0:
            raise ValueError(f"pool_ratio must lie in [0, 1], got {pool_ratio}.")
        self.pool_ratio = pool_ratio
        self.goal_pool = np.zeros((0, 0), dtype=np.float64)

    def set_goal_pool(self, goal_states: np.ndarray) -> None:
        """
        :param goal_states: ``(k, S)`` goal states to draw from.
        """
        self.goal_pool = np.asarray(goal_states, dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        options = dict(options or {})
        if seed is not None:
            self.pool_rng = np.random.default_rng(seed)
        rng = getattr(self, "pool_rng", None) or np.random.default_rng()
        self.pool_rng = rng
        if "goal_state" not in options and len(self.goal_pool) and rng.random() < self.pool_ratio:
            options["goal_state"] = self.goal_pool[rng.integers(len(self.goal_pool))]
        return self.env.reset(seed=seed, options=options or None)


class DiverseGoalCurriculumCallback(BaseCallback):
    """
    Every ``refresh_freq`` steps, draw ``n_candidates`` achieved goals from the replay buffer, embed them with the
    reward encoder and keep the ``n_goals`` most diverse (greedy farthest-point, Algorithm 4) as the goal pool of
    every training env wrapped in :class:`GoalPoolWrapper`.

    :param n_goals: Size of the goal pool (k).
    :param n_candidates: Candidates drawn from the buffer per refresh.
    :param refresh_freq: Env steps between refreshes.
    :param verbose: 1 prints each refresh.
    """

    def __init__(self, n_goals: int = 32, n_candidates: int = 1024, refresh_freq: int = 2000, verbose: int = 0) -> None:
        super().__init__(verbose)
        if n_goals > n_candidates:
            raise ValueError(f"n_goals={n_goals} must not exceed n_candidates={n_candidates}.")
        self.n_goals = n_goals
        self.n_candidates = n_candidates
        self.refresh_freq = refresh_freq
        self.goal_states: np.ndarray | None = None

    def _init_callback(self) -> None:
        if not isinstance(self.model.replay_buffer, EncoderHerReplayBuffer):
            raise TypeError("DiverseGoalCurriculumCallback needs an EncoderHerReplayBuffer (it holds frames and states).")
        if not self.training_env.has_attr("set_goal_pool"):
            raise TypeError("Wrap the training env in sb3_pixgoal.training.curriculum.GoalPoolWrapper to use the curriculum.")

    def _on_step(self) -> bool:
        if self.n_calls % self.refresh_freq == 0 and self.model.num_timesteps > self.model.learning_starts:
            self.refresh()
        return True

    def refresh(self) -> np.ndarray:
        """
        Select a new goal pool now and hand it to the training envs.

        :return: The ``(n_goals, S)`` goal states.
        """
        buffer = self.model.replay_buffer
        frames, states = buffer.sample_achieved_goals(self.n_candidates)
        if states is None:
            raise RuntimeError("The replay buffer holds no true states; the env's info must carry 'state'.")
        # Batched, so a large n_candidates never becomes one huge forward pass.
        latents = encode_frames(self.model.policy.reward_latents, frames, device=self.model.device)
        first = int(np.random.randint(len(frames)))
        selected = select_diverse_goals(latents, self.n_goals, first=first)
        self.goal_states = states[selected]
        self.training_env.env_method("set_goal_pool", self.goal_states)
        self.logger.record("train/curriculum_goal_spread", float(np.linalg.norm(self.goal_states.std(axis=0))))
        if self.verbose:
            print(f"Curriculum: {self.n_goals} diverse goals from {self.n_candidates} candidates")
        return self.goal_states
