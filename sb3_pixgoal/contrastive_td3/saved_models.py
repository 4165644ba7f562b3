"""What a saved ContrastiveTD3 carries beyond SB3's own, and the checks of what it loads."""

import io
import pathlib

from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_pixgoal.her.buffers import EncoderHerReplayBuffer

#: Not saved: rebuilt from the policy by ``_setup_model``.
PARAMETER_LISTS = ("_encoder_params", "_encoder_target_params", "_head_params", "_head_target_params")
#: Saved as state dicts, beside SB3's actor and critic optimizers.
OPTIMIZERS = ("policy.encoder.optimizer", "policy.curl_head.optimizer")


def replay_buffer_without_env(model: OffPolicyAlgorithm) -> ReplayBuffer | None:
    """
    :param model: A model that ``load()`` sets up without an env, to predict.
    :return: Its empty :class:`~sb3_pixgoal.EncoderHerReplayBuffer`, which needs no env (SB3's HER check would refuse
        one), or None for another buffer class, which SB3 builds.
    """
    if not issubclass(model.replay_buffer_class or object, EncoderHerReplayBuffer):
        return None
    return model.replay_buffer_class(
        model.buffer_size,
        model.observation_space,  # type: ignore[arg-type]
        model.action_space,
        env=None,
        device=model.device,
        n_envs=model.n_envs,
        **model.replay_buffer_kwargs,
    )


def buffer_mismatch(
    loaded: ReplayBuffer,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    path: str | pathlib.Path | io.BufferedIOBase,
) -> str | None:
    """
    :param loaded: The replay buffer just loaded.
    :param observation_space: The model's observation space.
    :param action_space: The model's action space.
    :param path: Where the buffer came from.
    :return: What is wrong, if the buffer holds other observations or actions than the model takes; else None.
    """
    if loaded.observation_space == observation_space and loaded.action_space == action_space:
        return None
    return (
        f"The replay buffer {path} was filled with observations {loaded.observation_space} and actions "
        f"{loaded.action_space}, but this model takes {observation_space} and {action_space}: "
        "load the buffer saved with this model (same env and image size)."
    )
