"""ContrastiveTD3 policy: TD3 heads on ONE shared goal-image encoder, its EMA target, and the CURL head."""

import inspect
import os
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from sb3_pixgoal.common.curl import CurlHead
from sb3_pixgoal.common.encoders import GoalImageEncoder, PixelEncoder, load_pixel_encoder

#: ContrastiveTD3 arguments that are options of its encoder (``features_extractor_kwargs``).
ENCODER_OPTIONS = ("augmentation_pad", "shared_translation", "precision")


def policy_kwargs_with(policy_kwargs: dict[str, Any] | None, **options: Any) -> dict[str, Any]:
    """
    :param policy_kwargs: The model's ``policy_kwargs``.
    :param options: Policy options the algorithm takes as its own arguments; those of ``ENCODER_OPTIONS`` go to
        ``features_extractor_kwargs``.
    :return: A copy of ``policy_kwargs`` with the options set.
    :raises ValueError: If ``policy_kwargs`` sets one of them too: each option has one home.
    """
    policy_kwargs = dict(policy_kwargs or {})
    extractor_kwargs = dict(policy_kwargs.get("features_extractor_kwargs") or {})
    for name, value in options.items():
        home = extractor_kwargs if name in ENCODER_OPTIONS else policy_kwargs
        if name in home:
            raise ValueError(f"{name} is given twice: set it as ContrastiveTD3's argument only, not in policy_kwargs.")
        home[name] = value
    policy_kwargs["features_extractor_kwargs"] = extractor_kwargs
    return policy_kwargs


class ContrastiveTD3Policy(TD3Policy):
    """
    Actor and twin critics of TD3 that read the latents of one shared :class:`GoalImageEncoder`.

    Unlike SB3's ``share_features_extractor=True`` (which trains a shared extractor from the actor loss only), the
    encoder here has its own optimizer and is trained by the losses that ``ContrastiveTD3(encoder_gradients=...)``
    routes to it (CURL: critic + contrastive). ``encoder_target`` is its EMA copy: it feeds the actor/critic targets,
    the CURL positives and (in online mode) the reward.

    :param observation_space: Dict goal space of images (``MultiInputPolicy``) or an image Box (``CnnPolicy``).
    :param action_space: Action space.
    :param lr_schedule: Learning rate schedule of the actor and critic heads.
    :param net_arch: Hidden layers of the actor and critic heads.
    :param activation_fn: Activation function of the heads.
    :param features_extractor_class: Encoder class (must expose ``pixel_encoder``, ``stack_images``,
        ``merge_latents`` and ``translate`` like :class:`GoalImageEncoder`).
    :param features_extractor_kwargs: Encoder options (``features_dim``, ``n_filters``, ``strides``,
        ``augmentation_pad``).
    :param normalize_images: Must stay True: SB3 then scales frames to [0, 1] when acting, as the encoder does with
        the uint8 frames of training.
    :param optimizer_class: Optimizer of every part.
    :param optimizer_kwargs: Extra optimizer arguments. ``foreach=True`` is added where the optimizer takes it and
        neither ``foreach`` nor ``fused`` is given: torch's multi-tensor implementation, the same arithmetic as its
        per-tensor loop (bitwise, for Adam on the CPU) in fewer kernels.
    :param n_critics: Number of critics.
    :param share_features_extractor: Must stay True: the encoder is always shared (see above).
    :param encoder_lr: Initial learning rate of the encoder (the algorithm schedules it).
    :param contrastive_lr: Initial learning rate of the bilinear ``W`` (the algorithm schedules it).
    :param reward_encoder_kwargs: Architecture of a frozen, pretrained reward encoder, or None for online rewards.
        ``ContrastiveTD3(freeze_reward_encoder_at=...)`` adds one later instead (see :meth:`freeze_reward_encoder`).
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
        encoder_lr: float | None = None,
        contrastive_lr: float = 1e-3,
        reward_encoder_kwargs: dict[str, Any] | None = None,
        predict_with_target_actor: bool = False,
        env_id: str | None = None,
    ) -> None:
        if not normalize_images:
            raise ValueError("ContrastiveTD3Policy needs normalize_images=True (frames in [0, 1], as in training).")
        if not share_features_extractor:
            raise ValueError("ContrastiveTD3Policy always shares its encoder; leave share_features_extractor=True.")
        self.encoder_lr = encoder_lr
        self.contrastive_lr = contrastive_lr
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
        encoder_lr = initial_lr if self.encoder_lr is None else self.encoder_lr
        self.encoder.optimizer = self.optimizer_class(self.encoder.parameters(), lr=encoder_lr, **self.optimizer_kwargs)
        self.curl_head.optimizer = self.optimizer_class(
            self.curl_head.parameters(), lr=self.contrastive_lr, **self.optimizer_kwargs
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            encoder_lr=self.encoder_lr,
            contrastive_lr=self.contrastive_lr,
            # An encoder added by freeze_reward_encoder_at too, so that a policy saved alone loads its state dict.
            reward_encoder_kwargs=None if self.reward_encoder is None else self.reward_encoder.kwargs,
            predict_with_target_actor=self.predict_with_target_actor,
            env_id=self.env_id,
        )
        return data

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

    def setup_reward_encoder(self, path: str | None, freeze_at: int | None, n_updates: int) -> None:
        """
        Set up the reward encoder that ``ContrastiveTD3(reward_encoder=path, freeze_reward_encoder_at=freeze_at)`` asks
        for, once the policy is built (``load()`` then restores the saved weights).

        :param path: File of a frozen pretrained reward encoder (its weights are read if it still exists), or None.
        :param freeze_at: The update at which the online reward freezes, or None.
        :param n_updates: Updates done so far (restored already inside ``load()``).
        """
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
