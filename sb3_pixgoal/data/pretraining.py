"""Contrastive (CURL) pretraining of a :class:`PixelEncoder` alone, on offline frames (paper III.A, "pretrained")."""

import copy

import numpy as np
import torch as th
from stable_baselines3.common.utils import polyak_update
from tqdm.auto import tqdm

from sb3_pixgoal.common.augmentations import random_translate
from sb3_pixgoal.common.curl import CurlHead, duplicate_frames
from sb3_pixgoal.common.encoders import PixelEncoder


def pretrain_encoder(
    encoder: PixelEncoder,
    frames: np.ndarray,
    n_updates: int,
    batch_size: int = 128,
    learning_rate: float = 1e-3,
    contrastive_learning_rate: float = 1e-3,
    tau: float = 0.05,
    seed: int = 0,
    device: th.device | str = "cpu",
    progress_bar: bool = True,
) -> list[float]:
    """
    Train ``encoder`` in place with the CURL loss: anchors are online encodings of one random translation of each
    frame, positives the momentum (EMA) encodings of another translation; the other frames of the batch are the
    negatives. The bilinear head and the encoder have their own Adam optimizers; the EMA follows with rate ``tau``.

    :param encoder: The encoder to train (its ``augmentation_pad`` sets the translation).
    :param frames: ``(N, C, H, W)`` uint8 frames.
    :param n_updates: Gradient steps.
    :param batch_size: Frames per step (at most ``N``; sampled without replacement within a batch).
    :param learning_rate: Encoder learning rate.
    :param contrastive_learning_rate: Learning rate of the bilinear head ``W``.
    :param tau: EMA rate of the momentum encoder, every step.
    :param seed: Seed of the batch sampling and the translations.
    :param device: Torch device.
    :param progress_bar: Show a tqdm bar over updates.
    :return: The contrastive loss of every update.
    """
    if len(frames) < 2:
        raise ValueError(f"Contrastive pretraining needs at least 2 frames (one positive, one negative), got {len(frames)}.")
    batch_size = min(batch_size, len(frames))
    encoder = encoder.to(device).train()
    momentum_encoder = copy.deepcopy(encoder).requires_grad_(False)
    head = CurlHead(encoder.features_dim).to(device)
    encoder_optimizer = th.optim.Adam(encoder.parameters(), lr=learning_rate)
    head_optimizer = th.optim.Adam(head.parameters(), lr=contrastive_learning_rate)
    rng = np.random.default_rng(seed)
    generator = th.Generator(device=device).manual_seed(seed)
    all_frames = th.as_tensor(frames, device=device)
    pad = encoder.augmentation_pad
    losses = []
    for _ in tqdm(range(n_updates), desc="pretrain", unit="update", disable=not progress_bar):
        batch = all_frames[th.as_tensor(rng.choice(len(frames), batch_size, replace=False), device=device)]
        z_anchor = encoder(random_translate(batch, pad, generator))
        with th.no_grad():
            z_positive = momentum_encoder(random_translate(batch, pad, generator))
        loss = head.loss(z_anchor, z_positive, duplicate_frames(batch))  # e.g. a robot at rest in consecutive frames
        encoder_optimizer.zero_grad()
        head_optimizer.zero_grad()
        loss.backward()
        encoder_optimizer.step()
        head_optimizer.step()
        polyak_update(encoder.parameters(), momentum_encoder.parameters(), tau)
        losses.append(float(loss.detach()))
    encoder.eval()
    return losses
