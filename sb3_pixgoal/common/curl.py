"""CURL's contrastive head (paper, Algorithm 2): a learned bilinear similarity between anchors and positives."""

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

    def loss(self, z_anchor: th.Tensor, z_positive: th.Tensor) -> th.Tensor:
        """
        :param z_anchor: ``(B, d)`` anchor latents.
        :param z_positive: ``(B, d)`` positive latents (no gradient needed).
        :return: Cross-entropy of the logits against ``arange(B)``: each anchor must pick out its own positive.
        """
        logits = self.logits(z_anchor, z_positive)
        return F.cross_entropy(logits, th.arange(logits.shape[0], device=logits.device))
