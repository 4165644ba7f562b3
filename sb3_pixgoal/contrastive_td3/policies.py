"""ContrastiveTD3 policy: TD3 heads on ONE shared goal-image encoder, its EMA target, and the CURL head."""

import inspect
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import FloatSchedule
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from sb3_pixgoal.common.curl import CurlHead
from sb3_pixgoal.common.encoders import (
    GoalImageEncoder,
    PixelEncoder,
    check_goal_image_space,
    check_image_space,
    load_pixel_encoder,
)
from sb3_pixgoal.contrastive_td3.arguments import check_reward_encoder

#: Options of the encoder: they go in ``policy_kwargs["features_extractor_kwargs"]``.
ENCODER_OPTIONS = ("augmentation_pad", "shared_translation", "precision")
#: ContrastiveTD3's own options: they are its arguments, never policy options.
ALGORITHM_OPTIONS = ("encoder_tau", "pre_tanh_coef", "encoder_gradients")
#: ContrastiveTD3's arguments before 1.0 that are policy options now -> their name there (an encoder option's in
#: ``features_extractor_kwargs``).
FORMER_ARGUMENTS = {
    **{name: name for name in ENCODER_OPTIONS},
    "encoder_learning_rate": "encoder_lr",
    "contrastive_learning_rate": "contrastive_lr",
    **{name: name for name in ("reward_encoder", "freeze_reward_encoder_at", "predict_with_target_actor")},
}


def policy_kwargs_entry(option: str) -> str:
    """
    :param option: A policy option, or an encoder option.
    :return: How ``policy_kwargs`` sets it, e.g. ``features_extractor_kwargs=dict(augmentation_pad=...)``.
    """
    return f"features_extractor_kwargs=dict({option}=...)" if option in ENCODER_OPTIONS else f"{option}=..."


def check_policy_kwargs(policy_kwargs: dict[str, Any] | None) -> None:
    """
    :param policy_kwargs: The model's ``policy_kwargs``.
    :raises ValueError: If it sets an option outside its one home (an encoder option beside the policy's own, or one
        of ContrastiveTD3's own arguments), or reward encoder options the policy would refuse (checked before
        ContrastiveTD3 reads the ``reward_encoder`` file).
    """
    policy_kwargs = policy_kwargs or {}
    for name in policy_kwargs.keys() & {*ENCODER_OPTIONS, *ALGORITHM_OPTIONS}:
        if name in ENCODER_OPTIONS:
            raise ValueError(f"{name} is an encoder option: set it in policy_kwargs['features_extractor_kwargs'].")
        raise ValueError(f"{name} is ContrastiveTD3's argument: pass it to ContrastiveTD3, not in policy_kwargs.")
    check_reward_encoder(policy_kwargs.get("reward_encoder"), policy_kwargs.get("freeze_reward_encoder_at"))


def check_observation_space(
    observation_space: spaces.Space, policy: str | type[BasePolicy], extra_image_keys: Sequence[str] = ()
) -> None:
    """
    :param observation_space: The env's observation space.
    :param policy: The policy (class or alias) that will read it.
    :param extra_image_keys: Image keys beyond the goal env's that are read where the space has them.
    :raises ValueError: If it is not an image Box for ``CnnPolicy``, or a Dict goal space of images for the others
        (checked before SB3 would silently transpose it).
    """
    if policy == "CnnPolicy" or policy is CnnPolicy:
        check_image_space(observation_space, "observation_space")
    else:
        check_goal_image_space(observation_space, extra_image_keys)


def with_reward_encoder_kwargs(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """
    :param policy_kwargs: The model's ``policy_kwargs``.
    :return: A copy, with the architecture of its ``reward_encoder`` file (``reward_encoder_kwargs``) where it names
        one, so that the saved model loads without that file.
    """
    policy_kwargs = dict(policy_kwargs)
    if policy_kwargs.get("reward_encoder") is not None and policy_kwargs.get("reward_encoder_kwargs") is None:
        policy_kwargs["reward_encoder_kwargs"] = load_pixel_encoder(policy_kwargs["reward_encoder"]).kwargs
    return policy_kwargs


def initial_value(value: float | Schedule | None) -> float | None:
    """
    :param value: A learning rate, a schedule of one, or None.
    :return: Its value at the start of training (None stays None).
    """
    return None if value is None else FloatSchedule(value)(1)


def check_batch_sizes(observation: np.ndarray | dict[str, np.ndarray], observation_space: spaces.Space) -> None:
    """
    SB3 reshapes each key of a Dict observation to a batch on its own, so that one unbatched goal beside a batch of
    frames would give actions of another batch size, pairing frames and goals wrongly; stock TD3 fails there later.

    :param observation: What ``predict`` is given.
    :param observation_space: The policy's observation space.
    :raises ValueError: If the keys of a Dict observation hold different batch sizes (an unbatched key counts as its
        own size), naming each key's shape.
    """
    if not isinstance(observation, dict) or not isinstance(observation_space, spaces.Dict):
        return
    shapes = {key: np.shape(value) for key, value in observation.items()}
    sizes = {
        shape[0] if key in observation_space.spaces and len(shape) > len(observation_space[key].shape or ()) else None
        for key, shape in shapes.items()
    }
    if len(sizes) > 1:
        given = ", ".join(f"{key} {shape}" for key, shape in shapes.items())
        raise ValueError(
            f"predict was given keys of different batch sizes, {given}: give every key the same number of frames (a "
            "batch of N each, or one unbatched each)."
        )


class ContrastiveTD3Policy(TD3Policy):
    """
    Actor and twin critics of TD3 that read the latents of one shared :class:`GoalImageEncoder`.

    Unlike SB3's ``share_features_extractor=True`` (which trains a shared extractor from the actor loss only), the
    encoder here has its own optimizer and is trained by the losses that ``ContrastiveTD3(encoder_gradients=...)``
    routes to it (CURL: critic + contrastive). ``encoder_target`` is its EMA copy: it feeds the actor/critic targets,
    the CURL positives and (in online mode) the reward.

    The options of the parts the policy builds are its own (``ContrastiveTD3(policy_kwargs=...)``): the encoder's
    augmentation and precision (``features_extractor_kwargs``), each optimizer's learning rate, the reward encoder,
    and which actor acts.

    :param observation_space: Dict goal space of images (``MultiInputPolicy``) or an image Box (``CnnPolicy``).
    :param action_space: Action space.
    :param lr_schedule: Learning rate schedule of the actor and critic heads.
    :param net_arch: Hidden layers of the actor and critic heads.
    :param activation_fn: Activation function of the heads.
    :param features_extractor_class: Encoder class (must expose ``pixel_encoder``, ``stack_images``,
        ``merge_latents`` and ``translate`` like :class:`GoalImageEncoder`).
    :param features_extractor_kwargs: Encoder options (``features_dim``, ``n_filters``, ``strides``, and
        ``augmentation_pad``, ``shared_translation``, ``precision``: see :class:`GoalImageEncoder`).
    :param normalize_images: Must stay True: SB3 then scales frames to [0, 1] when acting, as the encoder does with
        the uint8 frames of training.
    :param optimizer_class: Optimizer of every part.
    :param optimizer_kwargs: Extra optimizer arguments. ``foreach=True`` is added where the optimizer takes it and
        neither ``foreach`` nor ``fused`` is given: torch's multi-tensor implementation, the same arithmetic as its
        per-tensor loop (bitwise, for Adam on the CPU) in fewer kernels.
    :param n_critics: Number of critics.
    :param share_features_extractor: Must stay True: the encoder is always shared (see above).
    :param encoder_lr: Learning rate of the encoder (float or schedule, which the algorithm follows); None uses
        ``lr_schedule``, the heads' ``learning_rate``.
    :param contrastive_lr: Learning rate of the bilinear ``W`` (float or schedule).
    :param reward_encoder: None for online rewards (the EMA of the encoder being trained), or the path of an
        encoder saved by ``ContrastiveTD3.save_encoder`` / ``save_pixel_encoder``, frozen and used for rewards only.
    :param freeze_reward_encoder_at: None keeps the rewards online for the whole run. A number of gradient updates
        freezes them then: a copy of the EMA encoder labels every later reward (the paper's drop-off, section IV.B:
        the online reward grows sharper as the contrastive loss keeps falling). The encoder goes on training.
    :param reward_encoder_kwargs: Architecture of the frozen reward encoder (``ContrastiveTD3`` reads it from the
        ``reward_encoder`` file, so that a saved model loads without that file), or None for online rewards.
    :param predict_with_target_actor: Act with TD3's Polyak-averaged actor and the momentum encoder instead of the
        online ones, in ``predict`` (evaluation, deployment, and SB3's rollouts, which call it: exploration follows
        the target actor too, plus the action noise). The updates themselves are unchanged.
    :param env_id: Id of the env the policy was trained on (``ContrastiveTD3`` sets its own ``env_id``), saved with a
        policy saved alone (``model.policy.save``), so that an evaluation can check the env it is given.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = GoalImageEncoder,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = True,
        encoder_lr: float | Schedule | None = None,
        contrastive_lr: float | Schedule = 1e-3,
        reward_encoder: str | None = None,
        freeze_reward_encoder_at: int | None = None,
        reward_encoder_kwargs: dict[str, Any] | None = None,
        predict_with_target_actor: bool = False,
        env_id: str | None = None,
    ) -> None:
        if not normalize_images:
            raise ValueError("ContrastiveTD3Policy needs normalize_images=True (frames in [0, 1], as in training).")
        if not share_features_extractor:
            raise ValueError("ContrastiveTD3Policy always shares its encoder; leave share_features_extractor=True.")
        check_reward_encoder(reward_encoder, freeze_reward_encoder_at)
        self.encoder_lr = encoder_lr
        self.contrastive_lr = contrastive_lr
        self.reward_encoder_path = reward_encoder
        self.freeze_reward_encoder_at = freeze_reward_encoder_at
        self.reward_encoder_kwargs = reward_encoder_kwargs
        self.predict_with_target_actor = predict_with_target_actor
        self.env_id = env_id
        optimizer_kwargs = dict(optimizer_kwargs or {})
        if "foreach" in inspect.signature(optimizer_class).parameters and not {"foreach", "fused"} & set(optimizer_kwargs):
            optimizer_kwargs["foreach"] = True
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            [256, 256] if net_arch is None else net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            share_features_extractor=True,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        self.encoder = self.make_features_extractor()
        self.encoder_target = self.make_features_extractor()
        self.encoder_target.load_state_dict(self.encoder.state_dict())
        self.encoder_target.requires_grad_(False)

        self.actor = self.make_actor(features_extractor=self.encoder)
        self.actor_target = self.make_actor(features_extractor=self.encoder_target)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic = self.make_critic(features_extractor=self.encoder)
        self.critic_target = self.make_critic(features_extractor=self.encoder_target)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.actor_target.set_training_mode(False)
        self.critic_target.set_training_mode(False)
        self.curl_head = CurlHead(self.encoder.latent_dim)

        self.reward_encoder: PixelEncoder | None = None
        if self.reward_encoder_kwargs is not None:
            self.reward_encoder = PixelEncoder(**self.reward_encoder_kwargs).eval().requires_grad_(False)
        #: True while ``reward_encoder`` labels the rewards; False while the EMA encoder does (online rewards).
        self.reward_encoder_frozen = self.reward_encoder is not None

        # One optimizer per part, each over its own parameters only, so gradient routing is decided in train().
        initial_lr = lr_schedule(1)
        self.actor.optimizer = self.optimizer_class(self.actor.mu.parameters(), lr=initial_lr, **self.optimizer_kwargs)
        self.critic.optimizer = self.optimizer_class(
            [p for q_net in self.critic.q_networks for p in q_net.parameters()], lr=initial_lr, **self.optimizer_kwargs
        )
        encoder_lr = initial_lr if self.encoder_lr is None else initial_value(self.encoder_lr)
        self.encoder.optimizer = self.optimizer_class(self.encoder.parameters(), lr=encoder_lr, **self.optimizer_kwargs)
        self.curl_head.optimizer = self.optimizer_class(
            self.curl_head.parameters(), lr=initial_value(self.contrastive_lr), **self.optimizer_kwargs
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            # Their initial values, as SB3 saves a dummy lr_schedule: a policy loaded alone does not train.
            encoder_lr=initial_value(self.encoder_lr),
            contrastive_lr=initial_value(self.contrastive_lr),
            reward_encoder=self.reward_encoder_path,
            freeze_reward_encoder_at=self.freeze_reward_encoder_at,
            # An encoder added by freeze_reward_encoder_at too, so that a policy saved alone loads its state dict.
            reward_encoder_kwargs=None if self.reward_encoder is None else self.reward_encoder.kwargs,
            predict_with_target_actor=self.predict_with_target_actor,
            env_id=self.env_id,
        )
        return data

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        SB3's ``predict``, refusing a Dict observation whose keys hold different batch sizes (:func:`check_batch_sizes`).

        :param observation: The observation, batched or not.
        :param state: Unused (no recurrent state).
        :param episode_start: Unused.
        :param deterministic: Deterministic actions.
        :return: The actions and the (None) state.
        """
        check_batch_sizes(observation, self.observation_space)
        return super().predict(observation, state, episode_start, deterministic)

    def _predict(self, observation: th.Tensor | dict[str, th.Tensor], deterministic: bool = False) -> th.Tensor:
        # The online actor follows each critic step; its Polyak average moves slowly and smooths out those swings.
        return (self.actor_target if self.predict_with_target_actor else self.actor)(observation)

    @th.no_grad()
    def reward_latents(self, images: th.Tensor) -> th.Tensor:
        """
        The reward encoder, which ``ContrastiveTD3`` hands its buffer (``set_reward_latents``) to label rewards.

        :param images: ``(N, C, H, W)`` un-augmented uint8 frames.
        :return: Their latents under the reward encoder: the frozen one once there is one, else the EMA encoder.
        """
        if self.reward_encoder_frozen:
            assert self.reward_encoder is not None
            return self.reward_encoder(images)
        return self.encoder_target.pixel_encoder(images)

    def setup_reward_encoder(self, n_updates: int) -> None:
        """
        Set up the reward encoder that ``reward_encoder`` and ``freeze_reward_encoder_at`` ask for, once the policy is
        built (``load()`` then restores the saved weights). The weights of ``reward_encoder`` are read if its file
        still exists.

        :param n_updates: Updates done so far (restored already inside ``load()``).
        """
        path, freeze_at = self.reward_encoder_path, self.freeze_reward_encoder_at
        if path is not None and os.path.exists(path):
            assert self.reward_encoder is not None
            self.reward_encoder.load_state_dict(load_pixel_encoder(path).state_dict())
        if freeze_at is not None:
            # Built now so that load() finds it in the state dict.
            self.add_reward_encoder()
            self.reward_encoder_frozen = n_updates >= freeze_at

    def add_reward_encoder(self) -> None:
        """Give the policy an (unused, not yet frozen) reward encoder of the EMA encoder's architecture."""
        # Its init must not draw from the global RNG: a run is then the same as an online one up to the freeze.
        with th.random.fork_rng(devices=[]):
            reward_encoder = PixelEncoder(**self.encoder_target.pixel_encoder.kwargs)
        self.reward_encoder = reward_encoder.to(self.device).eval().requires_grad_(False)

    @th.no_grad()
    def freeze_reward_encoder(self) -> None:
        """
        Freeze the online reward: copy the EMA encoder into the reward encoder, which labels every later reward.
        The EMA encoder goes on training and still feeds the TD targets and the CURL positives.
        """
        if self.reward_encoder is None:
            self.add_reward_encoder()
        assert self.reward_encoder is not None
        self.reward_encoder.load_state_dict(self.encoder_target.pixel_encoder.state_dict())
        self.reward_encoder_frozen = True

    def set_training_mode(self, mode: bool) -> None:
        self.actor.set_training_mode(mode)
        self.critic.set_training_mode(mode)
        self.encoder.train(mode)
        self.training = mode


MultiInputPolicy = ContrastiveTD3Policy


class CnnPolicy(ContrastiveTD3Policy):
    """
    ContrastiveTD3 policy for plain image tasks with an env reward (the CURL baseline of the paper's Figures 3-4).
    Same parameters as :class:`ContrastiveTD3Policy`.
    """
