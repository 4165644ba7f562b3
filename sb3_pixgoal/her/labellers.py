"""
Reward labellers of :class:`~sb3_pixgoal.her.buffers.EncoderHerReplayBuffer`: one call per sampled batch returns
its rewards and their statistics.

- :class:`LatentRewardLabeller`: a latent reward (a name of :data:`~sb3_pixgoal.her.rewards.REWARD_FNS` or a
  callable) of the reward encoder's latents of (next frame, goal frame). The model hands the buffer that encoder
  with ``buffer.set_reward_latents(policy.reward_latents)``.
- :class:`OracleRewardLabeller`: 0 where the true states reach the goal by the env's own success, else -1.
- :class:`OracleDenseRewardLabeller`: minus the env's distance of the true states over ``distance_scale``, clipped
  to ``[-1, 0]``.
- :class:`EnvRewardLabeller`: the stored env rewards, and ``env.compute_reward`` for relabelled goals (SB3's HER).
"""

import copy
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from sb3_pixgoal.her.rewards import (
    REWARD_FNS,
    SPARSE_DECISION_THRESHOLD,
    RewardFn,
    get_reward_fn,
    reward_agreement,
    reward_decision_threshold,
)

#: ``uint8 (N, C, H, W) frames on the buffer's device -> (N, d) latents``
EncodeFn = Callable[[th.Tensor], th.Tensor]
#: Names of the labellers that do not use the encoder.
NON_ENCODER_REWARDS = ("oracle", "oracle_dense", "env")


class LabelledBuffer(Protocol):
    """What a labeller reads of :class:`~sb3_pixgoal.her.buffers.EncoderHerReplayBuffer`."""

    reward_fn: Any
    env: Any
    rewards: np.ndarray
    infos: np.ndarray
    copy_info_dict: bool
    next_states: np.ndarray | None
    distance_threshold: float | None
    distance_scale: float | None
    success_fn: Any

    def to_device(self, tensor: th.Tensor) -> th.Tensor: ...


class RewardBatch(NamedTuple):
    """
    A sampled batch, as a labeller reads it: its first ``n_real`` transitions keep their goal, the others are relabelled.

    :param frames: Next frames and goal frames, ``(2, B, C, H, W)`` uint8 on the buffer's device.
    :param host_frames: The host copy of ``[obs, next_obs, goal, ...]`` frames, ``(K, B, C, H, W)``.
    :param batch_indices: Ring indices of the transitions.
    :param env_indices: Env indices of the transitions.
    :param n_real: Number of transitions with their own goal.
    :param success: True-state success of reaching the goal (the env's own), None without true states.
    :param distance: The env's distance of the true states to the goal, None without true states.
    """

    frames: th.Tensor
    host_frames: np.ndarray
    batch_indices: np.ndarray
    env_indices: np.ndarray
    n_real: int
    success: np.ndarray | None
    distance: np.ndarray | None = None


class RewardStats(NamedTuple):
    """
    What the statistics of a batch's rewards are computed from, computed only when read (on a GPU, one host sync).

    :param rewards: Rewards ``(B, 1)``.
    :param success: True-state success, None without true states.
    :param threshold: Decision threshold of the agreement statistics (see ``reward_decision_threshold``).
    :param from_encoder: Whether the rewards come from the encoder.
    """

    rewards: th.Tensor
    success: np.ndarray | None
    threshold: float
    from_encoder: bool

    def as_dict(self) -> dict[str, float]:
        """
        :return: ``reward_mean``, ``reward_std`` (their spread over the batch; a reward that no longer tells
            transitions apart has none), ``encoder_reward_mean`` (for encoder rewards), plus, with true states,
            those of :func:`~sb3_pixgoal.her.rewards.reward_agreement`.
        """
        stats = {"reward_mean": self.rewards.mean().item(), "reward_std": self.rewards.std().item()}
        if self.from_encoder:
            stats["encoder_reward_mean"] = stats["reward_mean"]
        if self.success is not None:
            stats.update(reward_agreement(self.rewards, self.success, self.threshold))
        return stats


class RewardLabels(NamedTuple):
    """
    :param rewards: Rewards ``(B, 1)`` float32 on the buffer's device.
    :param stats: Their statistics.
    :param next_latents: Latents of the next frames the reward was computed from (None without the encoder).
    :param goal_latents: Latents of the goal frames (None without the encoder).
    """

    rewards: th.Tensor
    stats: RewardStats
    next_latents: th.Tensor | None = None
    goal_latents: th.Tensor | None = None


class RewardLabeller(ABC):
    """Labels the rewards of a sampled batch: :meth:`check` before sampling, then call it on the batch."""

    #: Whether it needs the reward encoder (``set_reward_latents``).
    uses_encoder: bool = False
    #: ``rewards >= decision_threshold`` is a predicted success, in the agreement statistics.
    decision_threshold: float = SPARSE_DECISION_THRESHOLD
    #: The reward encoder where ``uses_encoder``, attached by ``EncoderHerReplayBuffer.set_reward_latents``.
    reward_latents: EncodeFn | None = None

    def configure(self, buffer: LabelledBuffer) -> None:  # noqa: B027 (optional hook)
        """
        Configure and check itself from the buffer it labels, once, when the buffer is built (the buffer has read its
        env's ``distance_threshold``, ``distance_scale`` and ``success_fn`` by then).

        :param buffer: The buffer.
        :raises ValueError: If the buffer lacks what this labeller needs.
        """

    def check(self, buffer: LabelledBuffer) -> None:  # noqa: B027 (optional hook)
        """
        :param buffer: The buffer about to sample.
        :raises RuntimeError: If the labeller cannot label that buffer's batches yet.
        """

    def __call__(self, batch: RewardBatch, buffer: LabelledBuffer, env: VecNormalize | None = None) -> RewardLabels:
        """
        :param batch: The sampled batch.
        :param buffer: The buffer it comes from.
        :param env: Associated VecNormalize, to normalize env rewards.
        :return: Its rewards, their statistics and the latents they came from.
        """
        rewards, next_latents, goal_latents = self.rewards(batch, buffer, env)
        n = len(batch.batch_indices)
        if rewards.shape != (n, 1):
            raise ValueError(f"reward_fn must return {n} rewards, got shape {tuple(rewards.shape)}")
        stats = RewardStats(rewards, batch.success, self.decision_threshold, self.uses_encoder)
        return RewardLabels(rewards, stats, next_latents, goal_latents)

    @abstractmethod
    def rewards(
        self, batch: RewardBatch, buffer: LabelledBuffer, env: VecNormalize | None
    ) -> tuple[th.Tensor, th.Tensor | None, th.Tensor | None]:
        """
        :return: Rewards ``(B, 1)`` on the buffer's device, and the next and goal latents (or None).
        """


class LatentRewardLabeller(RewardLabeller):
    """
    A latent reward of the reward encoder's latents of (next frame, goal frame), in one batched call without grad.

    :param reward_fn: A name from :data:`~sb3_pixgoal.her.rewards.REWARD_FNS` or a callable
        ``(next_latents, goal_latents) -> rewards`` in ``[-1, 0]``.
    :param reward_eps: Threshold of a sparse latent reward (None: its default); also sets the decision threshold.
    """

    uses_encoder = True

    def __init__(self, reward_fn: str | RewardFn = "cosine_sqrt_dense", reward_eps: float | None = None) -> None:
        self.reward_fn = get_reward_fn(reward_fn, reward_eps)
        self.decision_threshold = reward_decision_threshold(reward_fn, reward_eps)
        self.reward_latents = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "reward_latents": None}  # it references the model

    def check(self, buffer: LabelledBuffer) -> None:
        if self.reward_latents is None:
            raise RuntimeError(
                f"reward_fn={buffer.reward_fn!r} needs the reward encoder: call set_reward_latents(encode) before "
                "sampling (again after loading: the encoder is not pickled)."
            )

    def rewards(
        self, batch: RewardBatch, buffer: LabelledBuffer, env: VecNormalize | None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        assert self.reward_latents is not None
        n = len(batch.batch_indices)
        with th.no_grad():
            latents = self.reward_latents(batch.frames.reshape(2 * n, *batch.frames.shape[2:]))
            next_latents, goal_latents = latents[:n], latents[n:]
            rewards = self.reward_fn(next_latents, goal_latents).reshape(-1, 1).float()
        return rewards, next_latents, goal_latents


class OracleRewardLabeller(RewardLabeller):
    """
    0 where the true next state reaches the goal state by the env's own success (as its ``info["is_success"]``:
    its ``success_fn``, else its distance below ``distance_threshold``), else -1.
    """

    #: The name of its ``reward_fn``, in errors.
    name = "oracle"

    def configure(self, buffer: LabelledBuffer) -> None:
        if buffer.distance_threshold is None and buffer.success_fn is None:
            raise ValueError(
                f"reward_fn={self.name!r} needs distance_threshold (none given and the env has no such attribute)"
            )

    def check(self, buffer: LabelledBuffer) -> None:
        if buffer.next_states is None:
            raise RuntimeError(f"reward_fn={self.name!r} needs true states: infos must carry 'state' and 'goal_state'")

    def rewards(self, batch: RewardBatch, buffer: LabelledBuffer, env: VecNormalize | None) -> tuple[th.Tensor, None, None]:
        assert batch.success is not None
        return buffer.to_device(th.from_numpy(batch.success.astype(np.float32).reshape(-1, 1) - 1.0)), None, None


class OracleDenseRewardLabeller(OracleRewardLabeller):
    """
    ``-min(distance / distance_scale, 1)``: minus the env's distance of the true next state to the goal state (on the
    pose envs the benchmark's largest joint error) over the buffer's ``distance_scale``, clipped to ``[-1, 0]``.
    Its decision threshold is ``-distance_threshold / distance_scale``, so that the agreement statistics count
    ``distance < distance_threshold`` as a predicted success.
    """

    name = "oracle_dense"

    def configure(self, buffer: LabelledBuffer) -> None:
        super().configure(buffer)
        if buffer.distance_scale is None:
            raise ValueError(
                "reward_fn='oracle_dense' needs distance_scale: pass replay_buffer_kwargs=dict(distance_scale=...) "
                "(the distance where the reward reaches -1), or use an env with a distance_scale"
            )
        if buffer.distance_threshold is not None:  # the agreement statistics' success: distance < distance_threshold
            self.decision_threshold = -buffer.distance_threshold / buffer.distance_scale

    def rewards(self, batch: RewardBatch, buffer: LabelledBuffer, env: VecNormalize | None) -> tuple[th.Tensor, None, None]:
        assert batch.distance is not None and buffer.distance_scale is not None
        rewards = -np.clip(batch.distance / buffer.distance_scale, 0.0, 1.0).astype(np.float32).reshape(-1, 1)
        return buffer.to_device(th.from_numpy(rewards)), None, None


class EnvRewardLabeller(RewardLabeller):
    """Stored env rewards for real transitions, ``env.compute_reward`` of the first env for relabelled ones (SB3's HER)."""

    def check(self, buffer: LabelledBuffer) -> None:
        if buffer.env is None:
            raise RuntimeError("reward_fn='env' needs the env: pass it to the buffer or call set_env() after loading")

    def rewards(self, batch: RewardBatch, buffer: LabelledBuffer, env: VecNormalize | None) -> tuple[th.Tensor, None, None]:
        assert buffer.env is not None
        batch_indices, env_indices, n_real = batch.batch_indices, batch.env_indices, batch.n_real
        rewards = np.empty(len(batch_indices), dtype=np.float32)
        rewards[:n_real] = buffer.rewards[batch_indices[:n_real], env_indices[:n_real]]
        if len(batch_indices) > n_real:
            if buffer.copy_info_dict:
                infos = copy.deepcopy(buffer.infos[batch_indices[n_real:], env_indices[n_real:]])
            else:
                infos = [{} for _ in range(len(batch_indices) - n_real)]
            # r_t = reward(next_achieved_goal, desired_goal), with the first env's method (envs assumed identical)
            frames = batch.host_frames
            virtual = buffer.env.env_method("compute_reward", frames[1, n_real:], frames[2, n_real:], infos, indices=[0])
            rewards[n_real:] = np.asarray(virtual[0], dtype=np.float32).reshape(-1)
        rewards = rewards.reshape(-1, 1)
        if env is not None:  # as SB3's buffers normalize rewards
            rewards = env.normalize_reward(rewards).astype(np.float32)
        return buffer.to_device(th.from_numpy(rewards)), None, None


def make_labeller(reward_fn: "str | RewardFn | RewardLabeller", reward_eps: float | None = None) -> RewardLabeller:
    """
    :param reward_fn: A labeller, ``"oracle"``, ``"oracle_dense"``, ``"env"``, a name from ``REWARD_FNS`` or a latent
        reward callable.
    :param reward_eps: Threshold of a sparse latent reward (None: its default).
    :return: The labeller.
    """
    if isinstance(reward_fn, RewardLabeller) or reward_fn in NON_ENCODER_REWARDS:
        if reward_eps is not None:
            raise ValueError(f"reward_eps is not used by reward_fn={reward_fn!r}")
        if isinstance(reward_fn, RewardLabeller):
            return reward_fn
        labellers = {"oracle": OracleRewardLabeller, "oracle_dense": OracleDenseRewardLabeller, "env": EnvRewardLabeller}
        return labellers[reward_fn]()
    valid = [*sorted(REWARD_FNS), *NON_ENCODER_REWARDS]
    if not callable(reward_fn) and reward_fn not in valid:
        raise ValueError(f"Unknown reward_fn {reward_fn!r}; valid names: {valid}, or a callable (x, y) -> rewards")
    return LatentRewardLabeller(reward_fn, reward_eps)
