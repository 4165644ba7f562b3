"""What ContrastiveTD3 takes from its training env: its id, a check of its spaces, the default buffer and noise; and
the check of an env it is given later."""

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import check_for_correct_spaces
from stable_baselines3.common.vec_env import VecEnv

from sb3_pixgoal.contrastive_td3.arguments import DEFAULT_NOISE_STD
from sb3_pixgoal.contrastive_td3.policies import check_observation_space
from sb3_pixgoal.her.buffers import EncoderHerReplayBuffer


def env_id_of(env: GymEnv) -> str | None:
    """
    :param env: An env or a VecEnv.
    :return: The registered id it was made from (of its first env for a VecEnv), or None.
    """
    spec = env.get_attr("spec", indices=[0])[0] if isinstance(env, VecEnv) else getattr(env, "spec", None)
    return None if spec is None else spec.id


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


def _shapes(space: spaces.Space) -> dict[str, tuple[int, ...] | None] | tuple[int, ...] | None:
    """:return: The shape of each key of a Dict space, or the space's shape."""
    if isinstance(space, spaces.Dict):
        return {key: subspace.shape for key, subspace in space.spaces.items()}
    return space.shape


def adopted_env_id(
    env_id: str | None,
    env: GymEnv,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    adopt_env: bool,
    replay_buffer: ReplayBuffer | None = None,
) -> str | None:
    """
    Check an env that a model is given after it was built (``load(path, env=...)``, ``set_env``).

    :param env_id: The id of the env the model was trained on (``ContrastiveTD3.env_id``; None if unknown).
    :param env: The env it is given.
    :param observation_space: The model's observation space.
    :param action_space: The model's action space.
    :param adopt_env: Take ``env``'s id as the model's, where it differs (the model then trains on another env).
    :param replay_buffer: The model's replay buffer, whose transitions must be ``env_id``'s (None: not checked).
    :return: The id the model records from now on: ``env_id``, or with ``adopt_env`` the given env's.
    :raises ValueError: If the spaces differ; or the ids differ and ``adopt_env`` is False; or it is True and the
        replay buffer holds transitions of the other env.
    """
    trained_on = env_id or "an env of no id"
    try:
        check_for_correct_spaces(env, observation_space, action_space)
    except ValueError:
        raise ValueError(
            f"The env gives observations {_shapes(env.observation_space)} and takes actions {env.action_space.shape}, "
            f"but the model's observation space is {_shapes(observation_space)} and its actions {action_space.shape} "
            f"(trained on {trained_on}): give an env of the id and image size the model was trained with."
        ) from None
    given = env_id_of(env)
    if given is None or given == env_id:
        return env_id
    if env_id is not None and not adopt_env:
        raise ValueError(
            f"The model was trained on {env_id}, not {given}: give it an env of {env_id}, or pass adopt_env=True to "
            f"train it on {given} (its saved env id then becomes {given})."
        )
    if not adopt_env:  # a model that records no env id is not given one by the env it acts in
        return env_id
    if replay_buffer is not None and replay_buffer.size() > 0:
        raise ValueError(
            f"The replay buffer holds {replay_buffer.size()} transitions of {trained_on}, which {given} cannot share: "
            f"load the model without them, ContrastiveTD3.load(path, env=<{given}>, adopt_env=True)."
        )
    return given
