"""Diverse goal subsets by encoder similarity (paper, Section V, Algorithm 4): greedy farthest-point selection."""

from collections.abc import Callable

import numpy as np
import torch as th
import torch.nn.functional as F
from tqdm.auto import tqdm


def select_diverse_goals(latents: th.Tensor, k: int, first: int = 0) -> list[int]:
    """
    Greedily pick ``k`` mutually dissimilar goals: start from ``first``, then repeatedly add the candidate whose
    maximum cosine similarity to the goals selected so far is smallest. ``O(N k)`` similarities, vectorised.

    :param latents: ``(N, d)`` latents of the candidate goal frames.
    :param k: Number of goals, ``1 <= k <= N``.
    :param first: Index of the first goal (the paper draws it at random).
    :return: ``k`` distinct indices into ``latents``, in selection order.
    """
    if latents.ndim != 2:
        raise ValueError(f"latents must have shape (N, d), got {tuple(latents.shape)}.")
    n = latents.shape[0]
    if not 1 <= k <= n:
        raise ValueError(f"Cannot select k={k} distinct goals from {n} candidates; need 1 <= k <= N.")
    if not 0 <= first < n:
        raise ValueError(f"first={first} is not an index of the {n} candidates.")
    unit = F.normalize(latents.detach().float(), dim=1)
    selected = [first]
    # Max similarity of each candidate to the selected set, updated with one (N,) product per new goal.
    max_similarity = unit @ unit[first]
    taken = th.zeros(n, dtype=th.bool, device=unit.device)
    taken[first] = True
    for _ in range(k - 1):
        # Already selected goals are masked out, so even duplicated frames never yield a duplicated index.
        index = int(th.argmin(max_similarity.masked_fill(taken, th.inf)))
        selected.append(index)
        taken[index] = True
        max_similarity = th.maximum(max_similarity, unit @ unit[index])
    return selected


def encode_frames(
    encode_fn: Callable[[th.Tensor], th.Tensor],
    frames: np.ndarray,
    batch_size: int = 256,
    device: th.device | str = "cpu",
    progress_bar: bool = False,
) -> th.Tensor:
    """
    Encode uint8 frames in batches, without gradients.

    :param encode_fn: Maps ``(B, C, H, W)`` uint8 frames to ``(B, d)`` latents (e.g. a ``PixelEncoder`` or
        ``model.policy.reward_latents``).
    :param frames: ``(N, C, H, W)`` uint8 frames.
    :param batch_size: Frames per call.
    :param device: Device the frames are moved to.
    :param progress_bar: Show a tqdm bar over batches.
    :return: ``(N, d)`` latents on the CPU.
    """
    latents = []
    starts = range(0, len(frames), batch_size)
    with th.no_grad():
        for start in tqdm(starts, desc="encode", unit="batch", disable=not progress_bar):
            batch = th.as_tensor(frames[start : start + batch_size], device=device)
            latents.append(encode_fn(batch).float().cpu())
    return th.cat(latents)
