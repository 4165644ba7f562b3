"""
The true-state control of a run: stock SB3 TD3 with :class:`~sb3_pixgoal.her.state_buffer.StateHerReplayBuffer` on
:class:`~sb3_pixgoal.envs.true_state.TrueStateGoalEnv`, configured from the same zoo entry as the pixel model.
"""

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise

from sb3_pixgoal.contrastive_td3.arguments import DEFAULT_NOISE_STD
from sb3_pixgoal.contrastive_td3.env_defaults import env_id_of
from sb3_pixgoal.envs.true_state import TrueStateGoalEnv
from sb3_pixgoal.her.state_buffer import StateHerReplayBuffer

#: The entry's keys that are TD3's and so apply to the state control; the others are the pixel model's own.
TD3_KEYS = (
    "learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "train_freq", "gradient_steps",
    "action_noise", "policy_delay", "target_policy_noise", "target_noise_clip",
)  # fmt: skip
#: The entry's ``replay_buffer_kwargs`` that apply to the state buffer.
BUFFER_KEYS = ("n_sampled_goal", "goal_selection_strategy", "goal_mix")
#: The pixel model's rewards that have a true-state form (:data:`~sb3_pixgoal.envs.true_state.STATE_REWARDS`).
STATE_REWARD_OF = {"oracle": "sparse", "oracle_dense": "dense"}


def state_reward(hyperparams: dict[str, Any]) -> str:
    """
    :param hyperparams: The run's algorithm kwargs.
    :return: The true-state reward: ``dense`` for ``reward_fn="oracle_dense"``, else ``sparse`` (the env's success,
        whatever latent reward the pixel model would label with).
    """
    return STATE_REWARD_OF.get(hyperparams.get("replay_buffer_kwargs", {}).get("reward_fn"), "sparse")


def make_state_env(env: gym.Env, hyperparams: dict[str, Any]) -> TrueStateGoalEnv:
    """
    :param env: The pixel goal env (possibly wrapped, e.g. to command its goals).
    :param hyperparams: The run's algorithm kwargs (they choose the reward).
    :return: The env observed through its true state.
    """
    return TrueStateGoalEnv(env, reward=state_reward(hyperparams))


def make_state_control(env: TrueStateGoalEnv, hyperparams: dict[str, Any], seed: int | None = None, verbose: int = 0) -> TD3:
    """
    :param env: The training env, observed through its true state.
    :param hyperparams: The run's algorithm kwargs (a zoo entry with its ``action_noise`` built): TD3's own keys, the
        buffer's ``n_sampled_goal`` and ``goal_mix``, ``n_steps`` and the policy's ``net_arch`` apply; the pixel
        model's own keys (encoder, reward, policy options) do not.
    :param seed: Seed of the run.
    :param verbose: SB3's verbosity.
    :return: Stock TD3 with a :class:`StateHerReplayBuffer`, exploring with a Gaussian noise of std 0.1 (as
        ContrastiveTD3) unless the entry sets one. It records its env's id as ``env_id``, saved with it, so that
        ``sb3-pixgoal eval`` finds the env as for a ContrastiveTD3 model.
    """
    kwargs = {key: hyperparams[key] for key in TD3_KEYS if key in hyperparams}
    if "action_noise" not in kwargs:
        n_actions = env.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n_actions), DEFAULT_NOISE_STD * np.ones(n_actions))
    buffer_kwargs = {k: v for k, v in hyperparams.get("replay_buffer_kwargs", {}).items() if k in BUFFER_KEYS}
    buffer_kwargs.update(n_steps=hyperparams.get("n_steps", 1), gamma=kwargs.get("gamma", 0.99))
    net_arch = hyperparams.get("policy_kwargs", {}).get("net_arch")
    model = TD3(
        "MultiInputPolicy",
        env,
        replay_buffer_class=StateHerReplayBuffer,
        replay_buffer_kwargs=buffer_kwargs,
        policy_kwargs=None if net_arch is None else dict(net_arch=net_arch),
        seed=seed,
        verbose=verbose,
        **kwargs,
    )
    model.env_id = env_id_of(env)  # TD3.save keeps every attribute it does not exclude
    return model


class ReachedFractionCallback(BaseCallback):
    """
    Logs ``train/reward_true_success_rate``: the share of the state buffer's sampled transitions whose next state
    already reaches its goal (the key the pixel buffer logs the same share under).
    """

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buffer = self.model.replay_buffer
        reached = buffer.pop_reached_fraction() if isinstance(buffer, StateHerReplayBuffer) else None
        if reached is not None:
            self.logger.record("train/reward_true_success_rate", reached)
