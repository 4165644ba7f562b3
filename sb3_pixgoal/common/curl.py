"""CURL's contrastive head (paper, Algorithm 2): a learned bilinear similarity between anchors and positives."""

import functools

import torch as th
import torch.nn.functional as F
from torch import nn


class CurlHead(nn.Module):
    """
    Bilinear head ``logits = z_a W z_p^T`` of CURL / MoCo.

    The anchor ``z_a`` is the online encoding of one random translation of a frame, the positive ``z_p`` the
    momentum (EMA) encoding of another translation of the same frame; the other frames of the batch are negatives.

    :param features_dim: Latent size.
    """

    def __init__(self, features_dim: int) -> None:
        super().__init__()
        self.W = nn.Parameter(th.rand(features_dim, features_dim))

    def logits(self, z_anchor: th.Tensor, z_positive: th.Tensor) -> th.Tensor:
        """
        :param z_anchor: ``(B, d)`` anchor latents.
        :param z_positive: ``(B, d)`` positive latents.
        :return: ``(B, B)`` logits, each row shifted by its max for numerical stability.
        """
        logits = z_anchor @ (self.W @ z_positive.T)
        return logits - logits.max(dim=1, keepdim=True).values

    def loss(self, z_anchor: th.Tensor, z_positive: th.Tensor, duplicates: th.Tensor | None = None) -> th.Tensor:
        """
        :param z_anchor: ``(B, d)`` anchor latents.
        :param z_positive: ``(B, d)`` positive latents (no gradient needed).
        :param duplicates: Optional ``(B, B)`` mask of off-diagonal pairs that show the very same frame (see
            :func:`duplicate_frames`); those are no negatives and are left out of the softmax.
        :return: Cross-entropy of the logits against ``arange(B)``: each anchor must pick out its own positive.
        """
        logits = self.logits(z_anchor, z_positive)
        if duplicates is not None:
            logits = logits.masked_fill(duplicates, float("-inf"))
        return F.cross_entropy(logits, th.arange(logits.shape[0], device=logits.device))


def duplicate_frames(images: th.Tensor) -> th.Tensor:
    """
    Find pairs of identical frames in a batch, e.g. the goal frame shared by every sample of one episode.

    Pushing such a pair apart as "negatives" would fight the positive pair itself, so the loss masks them.
    Frames are compared through a fixed random projection of every other pixel (a quarter of the cost of all):
    equal frames always collide; different frames only if they agree on that pixel grid, which then merely drops
    one negative from the softmax.

    :param images: ``(N, C, H, W)`` frames.
    :return: ``(N, N)`` bool mask, True where two different batch entries hold the same frame.
    """
    flat = images[:, :, ::2, ::2].reshape(images.shape[0], -1).float()
    keys = flat @ _projection(flat.shape[1], images.device)
    same = (keys[:, None, :] == keys[None, :, :]).all(dim=2)
    return same & ~th.eye(len(images), dtype=th.bool, device=images.device)


@functools.cache
def _projection(n_features: int, device: th.device) -> th.Tensor:
    """The fixed random projection of :func:`duplicate_frames`, made once per size and device (no copy per update)."""
    generator = th.Generator(device="cpu").manual_seed(0)  # fixed: must not consume the training RNG
    return th.rand(n_features, 2, generator=generator).to(device)
