"""
The previous frame as a third policy input beside the current and the goal frame, so that the policy can see
velocities (the paper leaves "concatenating the encodings of multiple frames" for when "the velocity information
becomes necessary"): the rows ``previous_frame-*`` of docs/ablations.md, without a measured gain.

:class:`PreviousFrameWrapper` adds the frame one step before ``observation`` to an env's observations;
:class:`PreviousFrameTD3` on such an env stores nothing more (:class:`PreviousFrameHerReplayBuffer` rebuilds the
previous frames from the ring) and encodes the three frames with one encoder (:class:`PreviousFrameEncoder`). On an
env without that frame, :class:`PreviousFrameTD3` trains exactly as :class:`~sb3_pixgoal.ContrastiveTD3`.
"""

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_pixgoal import ContrastiveTD3, EncoderHerReplayBuffer, GoalImageEncoder
from sb3_pixgoal.common.augmentations import random_offsets, translate_by
from sb3_pixgoal.her.buffers import EncoderHerSamples, Transitions
from sb3_pixgoal.her.labellers import RewardLabels

#: The frame before ``observation``, in the observations of a :class:`PreviousFrameWrapper`.
PREVIOUS_FRAME_KEY = "previous_observation"


class PreviousFrameWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    Add ``previous_observation`` to a pixel goal env's observations: the frame one step before ``observation``, or
    the first frame itself right after reset.

    :param env: A pixel goal env (``observation``, ``achieved_goal``, ``desired_goal``).
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        assert isinstance(env.observation_space, spaces.Dict)
        self.observation_space = spaces.Dict(
            {**env.observation_space.spaces, PREVIOUS_FRAME_KEY: env.observation_space["observation"]}
        )
        self._frame: np.ndarray | None = None

    def _with_previous(self, obs: dict[str, np.ndarray], previous: np.ndarray) -> dict[str, np.ndarray]:
        # A copy of its own: callers (buffers, wrappers) may keep or modify what they get.
        self._frame = np.array(obs["observation"])
        return {**obs, PREVIOUS_FRAME_KEY: np.array(previous)}

    def reset(self, **kwargs: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:  # type: ignore[override]
        obs, info = self.env.reset(**kwargs)
        return self._with_previous(obs, obs["observation"]), info

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:  # type: ignore[override]
        previous = self._frame
        if previous is None:
            raise gym.error.ResetNeeded("Cannot call env.step() before calling env.reset()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._with_previous(obs, previous), float(reward), terminated, truncated, info


def with_previous_frame(env: gym.Env, previous_frame: bool = True) -> gym.Env:
    """
    :param env: A pixel goal env.
    :param previous_frame: Whether to add the previous frame (a row's value, or whether a model takes it).
    :return: The env, in a :class:`PreviousFrameWrapper` if ``previous_frame``.
    """
    return PreviousFrameWrapper(env) if previous_frame else env


def takes_previous_frame(model: Any) -> bool:
    """
    :param model: A loaded model.
    :return: Whether its observations hold the previous frame (it needs an env in a :class:`PreviousFrameWrapper`).
    """
    return isinstance(model.observation_space, spaces.Dict) and PREVIOUS_FRAME_KEY in model.observation_space.spaces


class PreviousFrameHerReplayBuffer(EncoderHerReplayBuffer):
    """
    :class:`~sb3_pixgoal.EncoderHerReplayBuffer` for observations with ``previous_observation``: it stores nothing
    more, the previous frame being the ring's frame one step earlier, or the first frame itself at an episode's first
    step, which ``add()`` checks the env agrees with. Arguments as the parent's.
    """

    extra_image_keys: ClassVar[tuple[str, ...]] = (PREVIOUS_FRAME_KEY,)

    def __init__(self, buffer_size: int, observation_space: spaces.Dict, *args: Any, **kwargs: Any) -> None:
        if PREVIOUS_FRAME_KEY not in observation_space.spaces:
            raise ValueError(f"The observation space has no {PREVIOUS_FRAME_KEY!r}: wrap the env in PreviousFrameWrapper.")
        super().__init__(buffer_size, observation_space, *args, **kwargs)

    def _check_previous_frames(self, obs: dict[str, np.ndarray], next_obs: dict[str, np.ndarray]) -> None:
        """Check ``previous_observation`` is what :meth:`sample` rebuilds: the frame before, or the first frame."""
        frame = self._as_frames(obs, "observation", "obs")
        if not np.array_equal(self._as_frames(next_obs, PREVIOUS_FRAME_KEY, "next_obs"), frame):
            raise ValueError(
                f"next_obs[{PREVIOUS_FRAME_KEY!r}] differs from obs['observation']: it must be the frame one step "
                "before the next observation (the buffer rebuilds it from the stored frames)."
            )
        starting = self._current_slot < 0
        if not np.array_equal(self._as_frames(obs, PREVIOUS_FRAME_KEY, "obs")[starting], frame[starting]):
            raise ValueError(
                f"At the first step of an episode obs[{PREVIOUS_FRAME_KEY!r}] must be the first frame itself, as "
                "PreviousFrameWrapper makes it (there is no frame before it to store)."
            )

    def add(self, obs: dict[str, np.ndarray], next_obs: dict[str, np.ndarray], *args: Any) -> None:  # type: ignore[override]
        """
        :param obs: Current observations, with ``previous_observation``.
        :param next_obs: Next observations, with ``previous_observation``.
        :param args: The parent's other arguments (action, reward, done, infos).
        """
        self._check_previous_frames(obs, next_obs)
        super().add(obs, next_obs, *args)

    def _gather_extra_frames(self, idx: Transitions, out: np.ndarray) -> None:
        # The frame one ring row earlier, except at an episode's first step, whose previous frame is itself.
        rows = np.where(idx.t > 0, (idx.batch_indices - 1) % self.buffer_size, idx.batch_indices)
        flat = self.frames.reshape(-1, *self.frame_shape)
        np.take(flat, rows * self.n_envs + idx.env_indices, axis=0, out=out[0], mode="clip")

    def _assemble(self, idx: Transitions, frames: th.Tensor, labels: RewardLabels) -> EncoderHerSamples:
        samples = super()._assemble(idx, frames, labels)
        # The next step's previous frame is this step's frame.
        samples.observations[PREVIOUS_FRAME_KEY] = frames[3]
        samples.next_observations[PREVIOUS_FRAME_KEY] = samples.observations["observation"]
        return samples


class PreviousFrameEncoder(GoalImageEncoder):
    """
    :class:`~sb3_pixgoal.GoalImageEncoder` of the current, the previous and the goal frame: features
    ``[z_t, z_{t-1}, z_goal]``. A sample's previous frame shares the translation offset of its current frame: the
    motion between the two is the velocity signal, which independent offsets of up to ``2 * pad`` pixels would drown.
    Arguments as the parent's, on a space with ``previous_observation``.
    """

    policy_image_keys: ClassVar[tuple[str, ...]] = ("observation", PREVIOUS_FRAME_KEY, "desired_goal")

    def __init__(self, observation_space: spaces.Space, *args: Any, **kwargs: Any) -> None:
        if not isinstance(observation_space, spaces.Dict) or PREVIOUS_FRAME_KEY not in observation_space.spaces:
            raise ValueError(f"{observation_space} has no {PREVIOUS_FRAME_KEY!r}: wrap the env in PreviousFrameWrapper.")
        super().__init__(observation_space, *args, **kwargs)

    def translate(self, images: th.Tensor, pad: int, generator: th.Generator | None = None) -> th.Tensor:
        if pad == 0 or self.shared_translation:
            return super().translate(images, pad, generator)
        batch = images.shape[0] // 3
        current = random_offsets(batch, pad, images.device, generator)
        goal = random_offsets(batch, pad, images.device, generator)
        return translate_by(images, pad, th.cat([current, current, goal], dim=1))


class PreviousFrameTD3(ContrastiveTD3):
    """
    :class:`~sb3_pixgoal.ContrastiveTD3` that, on an env with ``previous_observation``, replays with
    :class:`PreviousFrameHerReplayBuffer` (in place of the default buffer) and encodes with
    :class:`PreviousFrameEncoder` (unless ``policy_kwargs`` names an encoder). Arguments as the parent's.
    """

    extra_image_keys: ClassVar[tuple[str, ...]] = (PREVIOUS_FRAME_KEY,)

    def _setup_model(self) -> None:
        if takes_previous_frame(self):
            if self.replay_buffer_class is EncoderHerReplayBuffer:
                self.replay_buffer_class = PreviousFrameHerReplayBuffer
            self.policy_kwargs.setdefault("features_extractor_class", PreviousFrameEncoder)
        super()._setup_model()

    def _next_features_from_latents(self, data: EncoderHerSamples) -> th.Tensor:
        if not isinstance(self.policy.encoder, PreviousFrameEncoder):
            return super()._next_features_from_latents(data)
        # The next step's previous frame is this step's frame: only its latent is not the buffer's.
        previous = self.policy.encoder_target.pixel_encoder(data.observations["observation"])
        return th.cat([data.next_latents, previous, data.goal_latents], dim=1)
