"""ContrastiveTD3: TD3 + CURL on a shared goal-image encoder, rewarded by that encoder through HER (paper III.A-C)."""

import io
import pathlib
import warnings
from typing import Any, ClassVar, TypeVar

import torch as th
import torch.nn.functional as F
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import FloatSchedule, update_learning_rate

from sb3_pixgoal.common.curl import duplicate_frames
from sb3_pixgoal.common.encoders import save_pixel_encoder
from sb3_pixgoal.common.updates import foreach_polyak_update, step_optimizers
from sb3_pixgoal.contrastive_td3.arguments import check_arguments, check_encoder_gradients
from sb3_pixgoal.contrastive_td3.compat import adopt_saved_options, old_module_paths, upgrade_replay_buffer
from sb3_pixgoal.contrastive_td3.env_defaults import adopted_env_id, env_defaults
from sb3_pixgoal.contrastive_td3.policies import (
    CnnPolicy,
    ContrastiveTD3Policy,
    MultiInputPolicy,
    check_policy_kwargs,
    with_reward_encoder_kwargs,
)
from sb3_pixgoal.contrastive_td3.saved_models import OPTIMIZERS, PARAMETER_LISTS, buffer_mismatch, replay_buffer_without_env
from sb3_pixgoal.contrastive_td3.train_logs import LOGGED_STATS, TrainLogs, new_train_logs, record_train_logs
from sb3_pixgoal.diagnostics.saturation import SaturationMonitor, action_saturation, action_spread
from sb3_pixgoal.her.buffers import EncoderHerReplayBuffer, EncoderHerSamples

SelfContrastiveTD3 = TypeVar("SelfContrastiveTD3", bound="ContrastiveTD3")

__all__ = ["LOGGED_STATS", "ContrastiveTD3"]


class ContrastiveTD3(TD3):
    """
    TD3 on pixels with a CURL contrastive encoder that also labels the HER rewards by latent similarity.

    Paper: "Contrastive Learning Enables Pixel-Based Goal-Reaching"; CURL: https://arxiv.org/abs/2004.04136;
    TD3: https://arxiv.org/abs/1802.09477; HER: https://arxiv.org/abs/1707.01495.

    Every update: sample (HER-relabelled, encoder-rewarded) -> randomly translate obs and goal frames -> ONE batched
    pass of the shared encoder -> critic loss (+ contrastive loss) in one backward -> delayed actor update ->
    polyak heads by ``tau`` and the encoder by ``encoder_tau``. The target features come from the EMA encoder on
    un-augmented frames, the very latents the buffer already computed for the reward, so they are reused.

    Takes TD3's arguments (same order) with pixel-friendly defaults, then three keyword-only ones: the update step's
    options that no part of the policy holds. The parts the policy builds take theirs in ``policy_kwargs``, as SB3's
    ``net_arch``: the encoder's ``augmentation_pad``, ``shared_translation``, ``precision`` (its kwargs), ``encoder_lr``,
    ``contrastive_lr``, ``reward_encoder``, ``freeze_reward_encoder_at``, ``predict_with_target_actor``.

    :param encoder_tau: EMA rate of the target (momentum) encoder, applied every update.
    :param pre_tanh_coef: Weight of the mean squared pre-tanh output of the actor in its loss. Where the critic's
        gradient is small (a flat critic, or tanh saturated), it pulls the actor back from its bounds, where Adam
        would otherwise drive it on until tanh's gradient vanishes (reacher's measured config). 0 turns it off.
    :param encoder_gradients: Which losses train the encoder: one of ``ENCODER_GRADIENTS``.
        Default "critic": the critic loss alone trains the encoder (and so, through its EMA, the reward); the actor
        reads detached latents. "critic+contrastive" is CURL's routing (see docs/ablations.md, "Gradient routing").

    Other parameters are TD3's, with one gradient update per ``train_freq=2`` agent steps (reacher's measured
    config: an update costs far more than an agent step; over 3 seeds, two and four agent steps per update reached
    90% success after fewer updates than one, and between two and four the data do not choose; docs/benchmarks.md,
    "Agent steps per update"); when ``action_noise`` is None a
    Gaussian noise of std 0.1 is used, and when ``replay_buffer_class`` is None on a goal env the
    :class:`EncoderHerReplayBuffer` is used. The id of the training env (``env.spec.id``, None for an env made
    without ``gym.make``) is kept as ``env_id`` and saved with the model and with its policy, so that an evaluation
    can check the env it is given; ``load(path, env=...)`` and ``set_env`` refuse an env of another id unless
    ``adopt_env=True`` (see :meth:`set_env`).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {  # type: ignore[assignment]
        "MultiInputPolicy": MultiInputPolicy,
        "CnnPolicy": CnnPolicy,
    }
    policy: ContrastiveTD3Policy
    extra_image_keys: ClassVar[tuple[str, ...]] = ()  # env image keys beyond the goal env's that a subclass reads

    def __init__(
        self,
        policy: str | type[ContrastiveTD3Policy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 100_000,
        learning_starts: int = 1000,
        batch_size: int = 128,
        tau: float = 0.01,
        gamma: float = 0.95,
        train_freq: int | tuple[int, str] = 2,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        policy_delay: int = 2,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        *,
        encoder_tau: float = 0.05,
        pre_tanh_coef: float = 1e-3,
        encoder_gradients: str = "critic",
    ) -> None:
        check_arguments(batch_size, pre_tanh_coef, encoder_gradients)
        check_policy_kwargs(policy_kwargs)
        env, self.env_id, replay_buffer_class, action_noise = env_defaults(
            env, policy, verbose, replay_buffer_class, action_noise, self.extra_image_keys
        )
        self.encoder_tau = encoder_tau
        self.pre_tanh_coef = pre_tanh_coef
        self.encoder_gradients = encoder_gradients
        # Saved with the model (load() restores it over this one), so a resumed run warns at most once too.
        self.saturation_monitor = SaturationMonitor()
        super().__init__(  # TD3's arguments, in its order
            policy, env, learning_rate, buffer_size, learning_starts, batch_size, tau, gamma, train_freq, gradient_steps,
            action_noise, replay_buffer_class, replay_buffer_kwargs, optimize_memory_usage, n_steps, policy_delay,
            target_policy_noise, target_noise_clip, stats_window_size, tensorboard_log, policy_kwargs, verbose, seed,
            device, _init_setup_model=False,
        )  # fmt: skip
        self.policy_kwargs = with_reward_encoder_kwargs(self.policy_kwargs)
        if n_steps > 1 and self._buffer_takes_n_steps():
            self.replay_buffer_kwargs = {"n_steps": n_steps, "gamma": gamma, **self.replay_buffer_kwargs}
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        adopt_saved_options(self.__dict__)  # load() restored a saved model's attributes: move a 0.1.0 model's options
        if self.env is None and self.replay_buffer is None:
            self.replay_buffer = replay_buffer_without_env(self)
        with warnings.catch_warnings():
            if self._buffer_takes_n_steps():  # SB3 warns that a custom buffer ignores n_steps: this one takes it
                warnings.filterwarnings("ignore", message="`n_steps=", category=UserWarning)
            super()._setup_model()
        self.policy.env_id = self.env_id  # so that a policy saved alone names its env too
        encoder_lr = self.policy.encoder_lr
        self.encoder_lr_schedule = FloatSchedule(self.learning_rate if encoder_lr is None else encoder_lr)
        self.contrastive_lr_schedule = FloatSchedule(self.policy.contrastive_lr)
        self._encoder_params = list(self.policy.encoder.parameters())
        self._encoder_target_params = list(self.policy.encoder_target.parameters())
        # Heads move by tau and the shared encoder by encoder_tau, once each (no 2 * tau double update).
        self._head_params = [*self.actor.mu.parameters(), *(p for q in self.critic.q_networks for p in q.parameters())]
        self._head_target_params = [
            *self.actor_target.mu.parameters(),
            *(p for q in self.critic_target.q_networks for p in q.parameters()),
        ]
        self.policy.setup_reward_encoder(self._n_updates)
        self._attach_reward_encoder()

    def _buffer_takes_n_steps(self) -> bool:
        """:return: Whether the buffer class computes n-step returns itself (``EncoderHerReplayBuffer`` does)."""
        buffer_class = self.replay_buffer_class
        return isinstance(buffer_class, type) and issubclass(buffer_class, EncoderHerReplayBuffer)

    def _attach_reward_encoder(self) -> None:
        # The policy outlives set_parameters (state dicts load in place), and the buffer never pickles its encoder.
        if isinstance(self.replay_buffer, EncoderHerReplayBuffer) and self.replay_buffer.uses_encoder:
            self.replay_buffer.set_reward_latents(self.policy.reward_latents)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfContrastiveTD3],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        *,
        adopt_env: bool = False,
        **kwargs: Any,
    ) -> SelfContrastiveTD3:
        """
        SB3's ``load``; an ``env`` of another id than the saved ``env_id`` is refused unless ``adopt_env``.

        :param adopt_env: Train the model on ``env`` although it was trained on another env id: the model's
            ``env_id`` (and so the next save's) becomes ``env``'s.
        :return: The loaded model.
        :raises ValueError: If ``env``'s id is not the model's and ``adopt_env`` is False.
        """
        with old_module_paths():  # the module paths that earlier versions' files name
            model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        if env is not None:
            model.env_id = adopted_env_id(model.env_id, env, model.observation_space, model.action_space, adopt_env)
            model.policy.env_id = model.env_id
        return model

    def set_env(self, env: GymEnv, force_reset: bool = True, *, adopt_env: bool = False) -> None:
        """
        SB3's ``set_env``, with the checks of :func:`~sb3_pixgoal.contrastive_td3.env_defaults.adopted_env_id` first:
        the observation and action spaces (SB3's ``check_for_correct_spaces``), and the env id.

        :param env: The env to train on.
        :param force_reset: Reset the env before training.
        :param adopt_env: Train on an env of another id than ``env_id``, which then becomes ``env``'s. The replay
            buffer must be empty: another env's transitions (their true states) cannot be sampled with this one's.
        :raises ValueError: If the spaces differ, or the id does and ``adopt_env`` is False (or the buffer is not
            empty).
        """
        env_id = adopted_env_id(self.env_id, env, self.observation_space, self.action_space, adopt_env, self.replay_buffer)
        super().set_env(env, force_reset)
        self.env_id = self.policy.env_id = env_id

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        previous = self.replay_buffer
        with old_module_paths():
            super().load_replay_buffer(path, truncate_last_traj)
        assert self.replay_buffer is not None
        upgrade_replay_buffer(self.replay_buffer)
        if mismatch := buffer_mismatch(self.replay_buffer, self.observation_space, self.action_space, path):
            self.replay_buffer = previous
            raise ValueError(mismatch)
        self._attach_reward_encoder()

    def _update_learning_rates(self) -> None:
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        progress = self._current_progress_remaining
        update_learning_rate(self.policy.encoder.optimizer, self.encoder_lr_schedule(progress))
        update_learning_rate(self.policy.curl_head.optimizer, self.contrastive_lr_schedule(progress))
        self.logger.record("train/encoder_learning_rate", self.encoder_lr_schedule(progress))

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Gradient routing: the critic loss always trains the encoder, the contrastive loss only with CURL's
        # "critic+contrastive", and the actor loss never (it acts on detached latents: _actor_features).
        check_encoder_gradients(self.encoder_gradients)  # a model saved with an actor route cannot go on here
        contrastive_trains_encoder = self.encoder_gradients == "critic+contrastive"
        self.policy.set_training_mode(True)
        self._update_learning_rates()
        # Losses stay tensors until the end of the call (see record_train_logs).
        logs = new_train_logs()

        data = None
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            images = self.policy.encoder.stack_images(data.observations)
            target_q = self._critic_target(data)
            features = self._update_critic_and_encoder(data, images, target_q, contrastive_trains_encoder, logs)
            if self._n_updates % self.policy_delay == 0:
                self._update_actor(images, features, logs)
                foreach_polyak_update(self._head_params, self._head_target_params, self.tau)
            foreach_polyak_update(self._encoder_params, self._encoder_target_params, self.encoder_tau)
            if self._n_updates == self.policy.freeze_reward_encoder_at:
                self.policy.freeze_reward_encoder()

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/reward_encoder_frozen", float(self.policy.reward_encoder_frozen))
        record_train_logs(logs, self.logger, self.saturation_monitor)
        if isinstance(data, EncoderHerSamples) and data.reward_stats is not None:  # of the last batch
            for key, value in data.reward_stats.as_dict().items():
                self.logger.record(f"train/{key}", value)

    @th.no_grad()
    def _critic_target(self, data: EncoderHerSamples | ReplayBufferSamples) -> th.Tensor:
        """TD3's target: the target critics' minimum at the target actor's smoothed next action, from the EMA encoder."""
        if not self.policy.reward_encoder_frozen and getattr(data, "next_latents", None) is not None:
            # The buffer labelled the reward with these very EMA latents of (next frame, goal): reuse them.
            next_features = self._next_features_from_latents(data)
        else:
            next_features = self.policy.encoder_target(data.next_observations)
        noise = (th.randn_like(data.actions) * self.target_policy_noise).clamp(-self.target_noise_clip, self.target_noise_clip)
        next_actions = (self.actor_target.mu(next_features) + noise).clamp(-1, 1)
        next_q_input = th.cat([next_features, next_actions], dim=1)
        next_q = th.cat([q_net(next_q_input) for q_net in self.critic_target.q_networks], dim=1)
        next_q = next_q.min(dim=1, keepdim=True).values
        # n-step buffers (EncoderHerReplayBuffer, or SB3's for CnnPolicy) return summed rewards and their gamma ** k.
        discounts = data.discounts if getattr(data, "discounts", None) is not None else self.gamma
        return data.rewards + (1 - data.dones) * discounts * next_q

    def _next_features_from_latents(self, data: EncoderHerSamples) -> th.Tensor:
        """:return: The target features of the next observations, from the buffer's latents of (next frame, goal)."""
        return th.cat([data.next_latents, data.goal_latents], dim=1)

    def _update_critic_and_encoder(
        self,
        data: EncoderHerSamples | ReplayBufferSamples,
        images: th.Tensor,
        target_q: th.Tensor,
        contrastive: bool,
        logs: TrainLogs,
    ) -> th.Tensor:
        """
        One step of the critics, the encoder and the bilinear head on the critic loss (and the contrastive loss).

        :param contrastive: Add the contrastive loss (CURL's routing).

        :return: The features the critic saw, for the actor update.
        """
        encoder, encoder_target = self.policy.encoder, self.policy.encoder_target
        # CRUCIAL: obs and goal frames go through the shared encoder in ONE batched pass.
        latents = encoder.pixel_encoder(encoder.translate(images, encoder.augmentation_pad))
        features = encoder.merge_latents(latents)
        q_input = th.cat([features, data.actions], dim=1)
        q_values = [q_net(q_input) for q_net in self.critic.q_networks]
        critic_loss = sum(F.mse_loss(q, target_q) for q in q_values)
        assert isinstance(critic_loss, th.Tensor)
        loss = critic_loss
        if contrastive:
            with th.no_grad():
                positives = encoder_target.pixel_encoder(encoder.translate(images, encoder.augmentation_pad))
            contrastive_loss = self.policy.curl_head.loss(latents, positives, duplicate_frames(images))
            loss = loss + contrastive_loss
            logs["contrastive_loss"].append((self._n_updates, contrastive_loss.detach()))
        logs["critic_loss"].append((self._n_updates, critic_loss.detach()))
        logs["q_mean"].append((self._n_updates, q_values[0].detach().mean()))
        logs["target_q_mean"].append((self._n_updates, target_q.mean()))
        logs["latent_std"].append((self._n_updates, latents.detach().std(dim=0).mean()))

        step_optimizers(loss, [self.critic.optimizer, encoder.optimizer, self.policy.curl_head.optimizer])
        return features

    def _actor_features(self, images: th.Tensor, features: th.Tensor) -> th.Tensor:
        """
        :param images: The batch's stacked frames.
        :param features: The features the critic saw.
        :return: The features the actor acts on: detached, so that the actor loss never reaches the encoder.
        """
        return features.detach()

    def _actor_optimizers(self) -> list[th.optim.Optimizer]:
        """:return: The optimizers the actor loss steps: the actor's alone."""
        return [self.actor.optimizer]

    def _update_actor(self, images: th.Tensor, features: th.Tensor, logs: TrainLogs) -> None:
        """One step of :meth:`_actor_optimizers` on :meth:`_actor_loss` of :meth:`_actor_features`."""
        actor_features = self._actor_features(images, features)
        # mu ends in tanh (SB3's squash_output): run it in two parts to see the pre-tanh output, the same arithmetic.
        pre_tanh = self.actor.mu[:-1](actor_features)
        actions = self.actor.mu[-1](pre_tanh)
        actor_loss = self._actor_loss(actor_features, actions)
        if self.pre_tanh_coef > 0:
            actor_loss = actor_loss + self.pre_tanh_coef * pre_tanh.pow(2).mean()
        logs["actor_loss"].append((self._n_updates, actor_loss.detach()))
        logs["actor_pre_tanh_abs"].append((self._n_updates, pre_tanh.detach().abs().mean()))
        logs["actor_saturation"].append((self._n_updates, action_saturation(actions.detach())))
        logs["actor_spread"].append((self._n_updates, action_spread(actions.detach())))
        step_optimizers(actor_loss, self._actor_optimizers())

    def _actor_loss(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        TD3's actor loss; a subclass may add terms to it (experiments/knobs.py's penalties).

        :param features: The features the actor acted on.
        :param actions: The actor's actions for them, in ``[-1, 1]``.
        :return: Minus the first critic's mean value of those actions.
        """
        return -self.critic.q_networks[0](th.cat([features, actions], dim=1)).mean()

    def learn(
        self: SelfContrastiveTD3,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "ContrastiveTD3",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfContrastiveTD3:
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

    def save_encoder(self, path: str) -> None:
        """
        Save the online pixel encoder in the form ``policy_kwargs=dict(reward_encoder=path)`` loads.

        :param path: Output file.
        """
        save_pixel_encoder(self.policy.encoder.pixel_encoder, path)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), *PARAMETER_LISTS]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, *OPTIMIZERS], variables
