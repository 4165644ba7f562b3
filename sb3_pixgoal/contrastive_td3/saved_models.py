"""What a saved ContrastiveTD3 carries beyond SB3's own, and how an earlier version's model reads today."""

import io
import pathlib
from typing import Any

from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_pixgoal.contrastive_td3.policies import ENCODER_OPTIONS, FORMER_ARGUMENTS
from sb3_pixgoal.her.buffers import EncoderHerReplayBuffer

#: Not saved: rebuilt from the policy by ``_setup_model``.
PARAMETER_LISTS = ("_encoder_params", "_encoder_target_params", "_head_params", "_head_target_params")
#: Saved as state dicts, beside SB3's actor and critic optimizers.
OPTIMIZERS = ("policy.encoder.optimizer", "policy.curl_head.optimizer")


def adopt_saved_options(attributes: dict[str, Any]) -> None:
    """
    Move the options that a model saved before 1.0 keeps as attributes into its ``policy_kwargs``, their home now, so
    that it loads, predicts and resumes as it did.

    :param attributes: The model's ``__dict__`` after SB3's ``load`` restored the saved data into it.
    :raises ValueError: If the model weighted its contrastive loss other than by 1 (``contrastive_coef``, no longer an
        option).
    """
    policy_kwargs = attributes["policy_kwargs"] = dict(attributes.get("policy_kwargs") or {})
    extractor_kwargs = dict(policy_kwargs.get("features_extractor_kwargs") or {})
    for name, option in FORMER_ARGUMENTS.items():
        if name in attributes:  # the saved policy_kwargs may hold it already (augmentation_pad does)
            (extractor_kwargs if option in ENCODER_OPTIONS else policy_kwargs).setdefault(option, attributes.pop(name))
    if extractor_kwargs:
        policy_kwargs["features_extractor_kwargs"] = extractor_kwargs
    if attributes.pop("contrastive_coef", 1.0) != 1.0:
        raise ValueError(
            "This model weighted its contrastive loss by contrastive_coef != 1, which ContrastiveTD3 no longer takes: "
            "load it with sb3_pixgoal 0.1.0 to resume it."
        )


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
