"""Inverse-model baseline (paper III.F): regress the action a_t from (o_t, o_{t+1}); act with the goal as o_{t+1}."""

import copy
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import get_device, polyak_update, set_random_seed
from torch import nn

from sb3_pixgoal.common.augmentations import random_translate
from sb3_pixgoal.common.curl import CurlHead, duplicate_frames
from sb3_pixgoal.common.encoders import GoalImageEncoder, check_goal_image_space, load_pixel_encoder
from sb3_pixgoal.data.datasets import load_dataset


def check_transitions(dataset: dict[str, Any], image_shape: tuple[int, ...], action_dim: int) -> None:
    """
    Check the ``frames`` and ``actions`` arrays of an offline dataset against the model's spaces.

    :param dataset: Dict with ``frames`` uint8 ``(E, T + 1, C, H, W)`` and ``actions`` ``(E, T, A)``.
    :param image_shape: The model's frame shape ``(C, H, W)``.
    :param action_dim: The model's action size ``A``.
    """
    for key in ("frames", "actions"):
        if key not in dataset:
            raise ValueError(f"The dataset has no '{key}' array; it needs 'frames' (E, T+1, C, H, W) and 'actions' (E, T, A).")
    frames, actions = np.asarray(dataset["frames"]), np.asarray(dataset["actions"])
    if frames.ndim != 5:
        raise ValueError(f"dataset['frames'] must be (E, T+1, C, H, W), got shape {frames.shape}.")
    if frames.shape[2:] != image_shape:
        if frames.shape[2:] == (*image_shape[1:], image_shape[0]):
            raise ValueError(
                f"dataset['frames'] holds channel-last frames {frames.shape[2:]}; the model expects channel-first "
                f"{image_shape}: use frames.transpose(0, 1, 4, 2, 3)."
            )
        raise ValueError(f"dataset['frames'] has frame shape {frames.shape[2:]}, the observation space {image_shape}.")
    if frames.dtype != np.uint8:
        raise ValueError(f"dataset['frames'] must be uint8 in [0, 255], got {frames.dtype}.")
    if frames.shape[0] == 0 or frames.shape[1] < 2:
        raise ValueError(f"The dataset is empty: frames {frames.shape} hold no (o_t, o_t+1) pair.")
    if actions.shape != (frames.shape[0], frames.shape[1] - 1, action_dim):
        raise ValueError(
            f"dataset['actions'] must be (E, T, A) = {(frames.shape[0], frames.shape[1] - 1, action_dim)} "
            f"for frames {frames.shape}, got {actions.shape}."
        )


class InverseModel:
    """
    Supervised inverse model ``(o_t, o_{t+1}) -> a_t`` trained with MSE on an offline dataset (paper III.F).

    Both frames go through ONE shared :class:`~sb3_pixgoal.common.encoders.PixelEncoder` (as in
    :class:`~sb3_pixgoal.common.encoders.GoalImageEncoder`), the two latents are concatenated and an MLP with a
    ``tanh`` output predicts the action, scaled to the action space. At test time the goal image
    (``obs["desired_goal"]``) takes the place of ``o_{t+1}``, so ``predict`` fits ``evaluate_goal_success``.

    :param observation_space: The pixel goal env's Dict observation space.
    :param action_space: The env's bounded ``Box`` action space.
    :param features_dim: Latent size per frame (ignored with ``pretrained_encoder``).
    :param net_arch: Hidden layer sizes of the action head.
    :param learning_rate: Adam learning rate of the encoder, head and contrastive head.
    :param contrastive_coef: Weight of a CURL loss on the frames (EMA key encoder); 0 trains the encoder by MSE only.
    :param pretrained_encoder: Path of an encoder saved by ``save_pixel_encoder`` (e.g. pretrained with CURL).
    :param augmentation_pad: Random-translation margin in pixels (ignored with ``pretrained_encoder``).
    :param device: Torch device.
    :param seed: Seed of torch, numpy and the batch sampler.
    :param freeze_encoder: Keep the encoder fixed; None freezes it exactly when ``pretrained_encoder`` is given.
    :param n_filters: Channels of each convolution (ignored with ``pretrained_encoder``).
    :param strides: Stride of each convolution (ignored with ``pretrained_encoder``).
    :param encoder_tau: EMA rate of the key encoder of the contrastive loss.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        features_dim: int = 50,
        net_arch: Sequence[int] = (256, 256),
        learning_rate: float = 1e-3,
        contrastive_coef: float = 0.0,
        pretrained_encoder: str | None = None,
        augmentation_pad: int = 2,
        device: th.device | str = "auto",
        seed: int | None = None,
        *,
        freeze_encoder: bool | None = None,
        n_filters: Sequence[int] = (16, 32, 32),
        strides: Sequence[int] = (2, 2, 2),
        encoder_tau: float = 0.05,
    ) -> None:
        self.image_shape = check_goal_image_space(observation_space)
        if not isinstance(action_space, spaces.Box) or not np.all(np.isfinite([action_space.low, action_space.high])):
            raise ValueError(f"The inverse model needs a bounded Box action space, got {action_space}.")
        self.freeze_encoder = pretrained_encoder is not None if freeze_encoder is None else freeze_encoder
        if self.freeze_encoder and contrastive_coef > 0:
            raise ValueError("contrastive_coef > 0 trains the encoder: pass freeze_encoder=False to fine-tune it.")
        self.observation_space, self.action_space = observation_space, action_space
        self.device = get_device(device)
        self.seed = seed
        if seed is not None:
            set_random_seed(seed)
        self._rng = np.random.default_rng(seed)
        self.encoder = GoalImageEncoder(observation_space, features_dim, n_filters, strides, augmentation_pad)
        if pretrained_encoder is not None:
            self.encoder.pixel_encoder = load_pixel_encoder(pretrained_encoder)
            if self.encoder.pixel_encoder.image_shape != self.image_shape:
                raise ValueError(
                    f"{pretrained_encoder} encodes frames {self.encoder.pixel_encoder.image_shape}, "
                    f"the observation space has {self.image_shape}."
                )
        # Keep the architecture actually built, so save/load needs no pretrained file.
        pixel_kwargs = self.encoder.pixel_encoder.kwargs
        self.kwargs: dict[str, Any] = dict(
            features_dim=pixel_kwargs["features_dim"],
            net_arch=tuple(net_arch),
            learning_rate=learning_rate,
            contrastive_coef=contrastive_coef,
            augmentation_pad=pixel_kwargs["augmentation_pad"],
            seed=seed,
            freeze_encoder=self.freeze_encoder,
            n_filters=pixel_kwargs["n_filters"],
            strides=pixel_kwargs["strides"],
            encoder_tau=encoder_tau,
        )
        self.augmentation_pad = pixel_kwargs["augmentation_pad"]
        self.contrastive_coef, self.encoder_tau = contrastive_coef, encoder_tau
        layers: list[nn.Module] = []
        in_dim = 2 * pixel_kwargs["features_dim"]
        for size in net_arch:
            layers += [nn.Linear(in_dim, size), nn.ReLU()]
            in_dim = size
        self.head = nn.Sequential(*layers, nn.Linear(in_dim, action_space.shape[0]), nn.Tanh())
        self.curl_head = CurlHead(pixel_kwargs["features_dim"])
        self.key_encoder = copy.deepcopy(self.encoder.pixel_encoder).requires_grad_(False)
        self.encoder.requires_grad_(not self.freeze_encoder)
        self.to(self.device)
        params = [*self.head.parameters()]
        if not self.freeze_encoder:
            params += [*self.encoder.parameters(), *self.curl_head.parameters()]
        self.optimizer = th.optim.Adam(params, lr=learning_rate)
        self._low = th.as_tensor(action_space.low, dtype=th.float32, device=self.device)
        self._high = th.as_tensor(action_space.high, dtype=th.float32, device=self.device)
        self.logger: Logger | None = None
        self.n_updates = 0

    def to(self, device: th.device | str) -> "InverseModel":
        """
        :param device: Where to move the networks.
        :return: self
        """
        for module in (self.encoder, self.head, self.curl_head, self.key_encoder):
            module.to(device)
        return self

    def set_logger(self, logger: Logger | None) -> None:
        """
        :param logger: SB3 logger that receives ``train/inverse_loss`` and ``train/contrastive_loss`` (None: no logs).
        """
        self.logger = logger

    def _features(self, frames: th.Tensor, next_frames: th.Tensor) -> th.Tensor:
        return self.encoder({"observation": frames, "desired_goal": next_frames})

    def fit(
        self,
        dataset: dict[str, Any] | str | os.PathLike,
        n_updates: int,
        batch_size: int = 128,
        progress_bar: bool = False,
        log_interval: int = 100,
    ) -> list[float]:
        """
        Train on uniformly sampled ``(o_t, o_{t+1}, a_t)`` transitions of an offline dataset.

        :param dataset: Dict with ``frames`` uint8 ``(E, T + 1, C, H, W)`` and ``actions`` ``(E, T, A)``
            (the ``sb3-pixgoal collect`` format), or the path of such an ``.npz``.
        :param n_updates: Gradient steps.
        :param batch_size: Transitions per step.
        :param progress_bar: Show a tqdm progress bar.
        :param log_interval: Dump the logger every this many updates.
        :return: The inverse (MSE) loss of every update, on actions scaled to [-1, 1].
        """
        if not isinstance(dataset, dict):
            dataset = load_dataset(str(dataset))
        check_transitions(dataset, self.image_shape, self.action_space.shape[0])
        frames = th.as_tensor(np.asarray(dataset["frames"]), device=self.device)
        actions = th.as_tensor(np.asarray(dataset["actions"], dtype=np.float32), device=self.device)
        targets = (2 * (actions - self._low) / (self._high - self._low) - 1).clamp(-1, 1)
        n_episodes, horizon = actions.shape[:2]
        steps = range(n_updates)
        if progress_bar:
            from tqdm.auto import tqdm

            steps = tqdm(steps)
        losses, contrastive_losses = [], []
        last_update = self.n_updates + n_updates
        for _ in steps:
            episode = th.as_tensor(self._rng.integers(n_episodes, size=batch_size), device=self.device)
            t = th.as_tensor(self._rng.integers(horizon, size=batch_size), device=self.device)
            pair = th.cat([frames[episode, t], frames[episode, t + 1]], dim=1)
            # CRUCIAL: one translation for both frames, so the shift between them (the action's effect) survives.
            shifted = random_translate(pair, self.augmentation_pad)
            current, following = shifted.chunk(2, dim=1)
            with th.set_grad_enabled(not self.freeze_encoder):
                latents = self.encoder.pixel_encoder(th.cat([current, following]))
            inverse_loss = F.mse_loss(self.head(self.encoder.merge_latents(latents)), targets[episode, t])
            loss = inverse_loss
            if self.contrastive_coef > 0:
                frames_t_t1 = th.cat(pair.chunk(2, dim=1))
                with th.no_grad():
                    positives = self.key_encoder(random_translate(frames_t_t1, self.augmentation_pad))
                # frame t+1 of one sample can be frame t of another: identical frames are not negatives
                contrastive_loss = self.curl_head.loss(latents, positives, duplicate_frames(frames_t_t1))
                loss = loss + self.contrastive_coef * contrastive_loss
                contrastive_losses.append(contrastive_loss.item())
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            if not self.freeze_encoder:
                polyak_update(self.encoder.pixel_encoder.parameters(), self.key_encoder.parameters(), self.encoder_tau)
            self.n_updates += 1
            losses.append(inverse_loss.item())
            if self.logger is not None and (self.n_updates % log_interval == 0 or self.n_updates == last_update):
                self.logger.record("train/inverse_loss", float(np.mean(losses[-log_interval:])))
                if contrastive_losses:
                    self.logger.record("train/contrastive_loss", float(np.mean(contrastive_losses[-log_interval:])))
                self.logger.record("train/n_updates", self.n_updates)
                self.logger.dump(self.n_updates)
        return losses

    def _as_batch(self, obs: dict[str, Any], key: str) -> tuple[np.ndarray, bool]:
        if not isinstance(obs, dict) or key not in obs:
            raise ValueError(f"predict() needs a goal observation dict with '{key}', got {type(obs).__name__}.")
        images = np.asarray(obs[key])
        single = images.shape == self.image_shape
        if single:
            images = images[None]
        if images.ndim != 4 or images.shape[1:] != self.image_shape:
            channel_last = (*self.image_shape[1:], self.image_shape[0])
            hint = "; these are channel-last frames, pass channel-first (C, H, W)" if images.shape[-3:] == channel_last else ""
            raise ValueError(f"obs['{key}'] has shape {images.shape}, expected {self.image_shape} or (N, *that){hint}.")
        return images, single

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """
        Action that moves the current frame towards the goal frame (the goal stands in for ``o_{t+1}``).

        :param observation: Goal observation dict, one ``(C, H, W)`` or a batch ``(N, C, H, W)`` per key.
        :param state: Unused (SB3 signature).
        :param episode_start: Unused (SB3 signature).
        :param deterministic: Unused: the model is deterministic.
        :return: Actions ``(A,)`` or ``(N, A)`` in the action space, and None.
        """
        frames, single = self._as_batch(observation, "observation")
        goals, _ = self._as_batch(observation, "desired_goal")
        if goals.shape != frames.shape:
            raise ValueError(f"observation {frames.shape} and desired_goal {goals.shape} batches differ.")
        with th.no_grad():
            frames_t, goals_t = (th.as_tensor(x, device=self.device) for x in (frames, goals))
            scaled = self.head(self._features(frames_t, goals_t))
            actions = (self._low + (scaled + 1) * (self._high - self._low) / 2).cpu().numpy()
        return (actions[0] if single else actions), None

    def save(self, path: str | os.PathLike) -> None:
        """
        Save spaces, constructor arguments and weights in one torch file.

        :param path: Output file (``.pt``).
        """
        modules = dict(encoder=self.encoder, head=self.head, curl_head=self.curl_head, key_encoder=self.key_encoder)
        th.save(
            dict(
                observation_space=self.observation_space,
                action_space=self.action_space,
                kwargs=self.kwargs,
                state_dicts={name: module.state_dict() for name, module in modules.items()},
                optimizer=self.optimizer.state_dict(),
                n_updates=self.n_updates,
            ),
            path,
        )

    @classmethod
    def load(cls, path: str | os.PathLike, device: th.device | str = "auto") -> "InverseModel":
        """
        Load a model written by :meth:`save`.

        :param path: The file.
        :param device: Torch device.
        :return: The model.
        """
        data = th.load(path, map_location="cpu", weights_only=False)
        if not isinstance(data, dict) or "state_dicts" not in data or "kwargs" not in data:
            raise ValueError(f"{path} is not a saved InverseModel; write one with InverseModel.save().")
        model = cls(data["observation_space"], data["action_space"], device=device, **data["kwargs"])
        for name, state_dict in data["state_dicts"].items():
            getattr(model, name).load_state_dict(state_dict)
        model.optimizer.load_state_dict(data["optimizer"])
        model.n_updates = data["n_updates"]
        return model
