"""What ContrastiveTD3 takes from its training env: its id, a check of its spaces, the default buffer and noise."""

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_pixgoal.common.utils import env_id_of
from sb3_pixgoal.contrastive_td3.arguments import DEFAULT_NOISE_STD
from sb3_pixgoal.contrastive_td3.policies import check_observation_space
from sb3_pixgoal.her.buffers import EncoderHerReplayBuffer


class EnvDefaults(NamedTuple):
    """The env and the arguments that :func:`env_defaults` fills in."""

    env: GymEnv | None
    env_id: str | None
    replay_buffer_class: type[ReplayBuffer] | None
    action_noise: ActionNoise | None


def env_defaults(
    env: GymEnv | str | None,
    policy: str | type[BasePolicy],
    verbose: int,
    replay_buffer_class: type[ReplayBuffer] | None,
    action_noise: ActionNoise | None,
    extra_image_keys: Sequence[str] = (),
) -> EnvDefaults:
    """
    :param env: The training env (or its id), or None (``load()`` without an env).
    :param policy: The policy (class or alias) that will read its observations.
    :param verbose: Verbosity, for SB3's ``maybe_make_env``.
    :param replay_buffer_class: The buffer asked for; None is :class:`~sb3_pixgoal.EncoderHerReplayBuffer` on a goal env.
    :param action_noise: The exploration noise asked for; None is Gaussian with std ``DEFAULT_NOISE_STD``.
    :param extra_image_keys: Image keys beyond the goal env's that the algorithm reads where the env has them.
    :return: The env, its id (``env.spec.id``, None for an env made without ``gym.make``), and the two arguments.
    :raises ValueError: If the policy cannot read the env's observations (before SB3 would silently transpose them).
    """
    if env is None:
        return EnvDefaults(None, None, replay_buffer_class, action_noise)
    env = maybe_make_env(env, verbose)
    assert env is not None
    check_observation_space(env.observation_space, policy, extra_image_keys)
    if replay_buffer_class is None and isinstance(env.observation_space, spaces.Dict):
        replay_buffer_class = EncoderHerReplayBuffer
    if action_noise is None:
        n_actions = env.action_space.shape[-1]
        action_noise = NormalActionNoise(np.zeros(n_actions), DEFAULT_NOISE_STD * np.ones(n_actions))
    return EnvDefaults(env, env_id_of(env), replay_buffer_class, action_noise)
