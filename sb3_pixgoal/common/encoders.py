"""The paper's pixel encoder (conv + LayerNorm) and the goal-image features extractor that shares it."""

from collections.abc import Sequence
from typing import Any, ClassVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_pixgoal.common.augmentations import center_translate, random_offsets, random_translate, translate_by
from sb3_pixgoal.common.observation_keys import GOAL_KEYS, POLICY_IMAGE_KEYS

PRECISIONS = {"float32": th.float32, "bfloat16": th.bfloat16}


def check_image_space(space: spaces.Space, name: str) -> tuple[int, int, int]:
    """
    Check that ``space`` is a channel-first uint8 image ``Box(0, 255, (C, H, W))``.

    :param space: The space to check.
    :param name: Its name, for the error message.
    :return: Its shape.
    """
    if not isinstance(space, spaces.Box) or len(space.shape) != 3:
        raise ValueError(f"{name} must be an image Box of shape (C, H, W), got {space}.")
    if not is_image_space(space, check_channels=False, normalized_image=False):
        raise ValueError(f"{name} must be a uint8 image Box(0, 255), got {space}; cast frames to uint8 in the env.")
    if not is_image_space_channels_first(space):
        raise ValueError(
            f"{name} holds channel-last images {space.shape}; emit channel-first (C, H, W) frames, "
            "e.g. `frame.transpose(2, 0, 1)` in the env or gymnasium.wrappers.TransformObservation."
        )
    return space.shape  # type: ignore[return-value]


def check_goal_image_space(observation_space: spaces.Space, extra_keys: Sequence[str] = ()) -> tuple[int, int, int]:
    """
    Check a pixel goal-env observation space: a Dict of same-shape channel-first uint8 images, with the keys
    :data:`GOAL_KEYS` and no others but ``extra_keys``.

    :param observation_space: The env's observation space.
    :param extra_keys: Further image keys the caller reads where the space has them (a subclass's frames).
    :return: The common image shape ``(C, H, W)``.
    """
    if not isinstance(observation_space, spaces.Dict):
        raise ValueError(
            f"Pixel goal-reaching needs a Dict observation space with keys {GOAL_KEYS}, got {observation_space}. "
            "Use a PixelGoal* env, or the 'CnnPolicy' for plain image tasks with an env reward."
        )
    missing = [key for key in GOAL_KEYS if key not in observation_space.spaces]
    if missing:
        raise ValueError(f"Observation space is missing keys {missing}; a goal env provides {GOAL_KEYS}.")
    keys = [*GOAL_KEYS, *(key for key in extra_keys if key in observation_space.spaces)]
    unknown = sorted(set(observation_space.spaces) - set(keys))
    if unknown:
        raise ValueError(
            f"Observation space has keys {unknown} the policy would not use; it takes {(*GOAL_KEYS, *extra_keys)}. "
            "Drop them (e.g. gymnasium.wrappers.FilterObservation)."
        )
    shapes = {key: check_image_space(observation_space[key], f"observation_space['{key}']") for key in keys}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"Goal and observation images must have the same shape, got {shapes}; render them at one size.")
    return shapes["observation"]


def check_frames_fit_convs(image_shape: Sequence[int], strides: Sequence[int], augmentation_pad: int) -> None:
    """
    Check that frames leave at least one output pixel after the encoder's 3x3 convolutions.

    :param image_shape: Shape ``(C, H, W)`` of the un-augmented frames.
    :param strides: Stride of each convolution.
    :param augmentation_pad: Margin of the random-translation canvas, in pixels.
    :raises ValueError: Naming the smallest frame size that fits.
    """
    if any(int(stride) != stride or stride < 1 for stride in strides):
        raise ValueError(f"strides {tuple(strides)} must be whole numbers >= 1.")
    needed = 1  # canvas side that leaves one output pixel, computed back from the last convolution
    for stride in reversed(strides):
        needed = (needed - 1) * stride + 3
    smallest = max(needed - 2 * augmentation_pad, 1)
    if min(image_shape[1:]) + 2 * augmentation_pad < needed:
        raise ValueError(
            f"{image_shape[1]}x{image_shape[2]} frames are too small for 3x3 convolutions with strides {tuple(strides)} "
            f"(augmentation_pad={augmentation_pad}): they need at least {smallest}x{smallest}; render larger frames "
            "(image_size) or use fewer or smaller strides."
        )


class PixelEncoder(nn.Module):
    """
    Convolutional encoder of single frames with a LayerNorm on the output features (paper III.A, after CURL).

    Frames smaller than the augmentation canvas are centred in it first, so augmented and plain frames share weights.

    :param image_shape: Shape ``(C, H, W)`` of the un-augmented frames.
    :param features_dim: Size of the latent (50 in CURL and the paper).
    :param n_filters: Output channels of each 3x3 convolution.
    :param strides: Stride of each convolution.
    :param augmentation_pad: Margin of the random-translation canvas, in pixels.
    :param precision: ``"float32"`` or ``"bfloat16"``: the arithmetic of the convolutions (autocast). The linear
        head and LayerNorm, and so the latents, the rewards and everything downstream, always stay float32.
    """

    def __init__(
        self,
        image_shape: Sequence[int],
        features_dim: int = 50,
        n_filters: Sequence[int] = (16, 32, 32),
        strides: Sequence[int] = (2, 2, 2),
        augmentation_pad: int = 2,
        precision: str = "float32",
    ) -> None:
        super().__init__()
        if len(n_filters) != len(strides):
            raise ValueError(f"n_filters {n_filters} and strides {strides} must have the same length.")
        if precision not in PRECISIONS:
            raise ValueError(f"precision={precision!r}; choose one of {tuple(PRECISIONS)}.")
        if int(augmentation_pad) != augmentation_pad or augmentation_pad < 0:
            raise ValueError(
                f"augmentation_pad={augmentation_pad!r}: the random-translation margin is a whole number of pixels >= 0 "
                "(0 turns the augmentation off)."
            )
        check_frames_fit_convs(image_shape, strides, augmentation_pad)
        self.kwargs: dict[str, Any] = dict(
            image_shape=tuple(image_shape),
            features_dim=features_dim,
            n_filters=tuple(n_filters),
            strides=tuple(strides),
            augmentation_pad=augmentation_pad,
            precision=precision,
        )
        self.conv_dtype = PRECISIONS[precision]
        self.image_shape = tuple(image_shape)
        self.augmentation_pad = augmentation_pad
        self.features_dim = features_dim
        layers: list[nn.Module] = []
        in_channels = image_shape[0]
        for out_channels, stride in zip(n_filters, strides, strict=True):
            # In place: a conv's backward needs its input, not its output, and the activations are the bulk of
            # an update's memory traffic.
            layers += [nn.Conv2d(in_channels, out_channels, 3, stride=stride), nn.ReLU(inplace=True)]
            in_channels = out_channels
        self.convs = nn.Sequential(*layers, nn.Flatten())
        canvas = th.zeros(1, image_shape[0], image_shape[1] + 2 * augmentation_pad, image_shape[2] + 2 * augmentation_pad)
        with th.no_grad():
            n_flatten = self.convs(canvas).shape[1]
        self.head = nn.Sequential(nn.Linear(n_flatten, features_dim), nn.LayerNorm(features_dim))

    def forward(self, images: th.Tensor) -> th.Tensor:
        """
        :param images: ``(N, C, H, W)`` frames, uint8 in [0, 255] or float in [0, 1] (SB3's preprocessing),
            either un-augmented or already on the translation canvas.
        :return: Latents ``(N, features_dim)``.
        """
        if images.shape[-2:] == self.image_shape[1:]:
            images = center_translate(images, self.augmentation_pad)
        if images.dtype == th.uint8:
            images = images.float().div_(255.0)  # the canvas stays uint8 up to here: a quarter of the bytes to move
        images = images.contiguous(memory_format=th.channels_last)  # a no-op on the canvases of the translations
        if self.conv_dtype == th.float32:
            return self.head(self.convs(images))
        with th.autocast(device_type=images.device.type, dtype=self.conv_dtype):
            hidden = self.convs(images)
        return self.head(hidden.float())


class GoalImageEncoder(BaseFeaturesExtractor):
    """
    Features extractor that embeds the current frame and the goal frame with ONE shared :class:`PixelEncoder`,
    in a single batched pass, and concatenates the two latents. ``achieved_goal`` is not a policy input; a subclass
    encodes more frames of the space by setting :attr:`policy_image_keys`.

    On a plain image ``Box`` space (the ``CnnPolicy``) it embeds the single frame.

    :param observation_space: Dict goal space of images, or an image Box.
    :param features_dim: Latent size per frame.
    :param n_filters: Output channels of each convolution.
    :param strides: Stride of each convolution.
    :param augmentation_pad: Margin of the random-translation canvas, in pixels.
    :param precision: Arithmetic of the convolutions, see :class:`PixelEncoder`.
    :param shared_translation: Translate all frames of a sample (current, goal) by one offset instead of
        one offset each (the paper's Algorithm 1). Where the goal is, relative to the current frame, is what the
        policy acts on; independent offsets blur it by up to ``2 * pad`` pixels, about the success radius.
    """

    #: The frames of a Dict space that the policy encodes, in the order of the features.
    policy_image_keys: ClassVar[tuple[str, ...]] = POLICY_IMAGE_KEYS

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        n_filters: Sequence[int] = (16, 32, 32),
        strides: Sequence[int] = (2, 2, 2),
        augmentation_pad: int = 2,
        precision: str = "float32",
        shared_translation: bool = False,
    ) -> None:
        if shared_translation and not isinstance(observation_space, spaces.Dict):
            raise ValueError(
                "shared_translation=True translates a frame together with its goal frame, but this observation space "
                f"has no goal ({observation_space}): use a Dict goal space (MultiInputPolicy) or leave it False."
            )
        self.shared_translation = shared_translation
        if isinstance(observation_space, spaces.Dict):
            image_shape = check_goal_image_space(observation_space, [k for k in self.policy_image_keys if k not in GOAL_KEYS])
            self.image_keys: tuple[str, ...] | None = self.policy_image_keys
        else:
            image_shape = check_image_space(observation_space, "observation_space")
            self.image_keys = None
        n_images = 1 if self.image_keys is None else len(self.image_keys)
        super().__init__(observation_space, features_dim * n_images)
        self.latent_dim = features_dim
        self.pixel_encoder = PixelEncoder(image_shape, features_dim, n_filters, strides, augmentation_pad, precision)

    @property
    def augmentation_pad(self) -> int:
        """The random-translation margin of :attr:`pixel_encoder`, in pixels."""
        return self.pixel_encoder.augmentation_pad

    def stack_images(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
        """
        :param observations: A batch of observations (dict or tensor).
        :return: The policy's frames stacked on the batch dimension, ``(K * B, C, H, W)``: all observation frames,
            then all goal frames.
        """
        if self.image_keys is None:
            assert isinstance(observations, th.Tensor)
            return observations
        assert isinstance(observations, dict)
        return th.cat([observations[key] for key in self.image_keys])

    def merge_latents(self, latents: th.Tensor) -> th.Tensor:
        """
        :param latents: ``(K * B, d)`` latents in the order of :meth:`stack_images`.
        :return: ``(B, K * d)`` features: the K latents of each sample side by side.
        """
        if self.image_keys is None:
            return latents
        return th.cat(latents.chunk(len(self.image_keys)), dim=1)

    def translate(self, images: th.Tensor, pad: int, generator: th.Generator | None = None) -> th.Tensor:
        """
        Random translation (paper Algorithm 1) of frames stacked by :meth:`stack_images`: each frame gets its own
        offset, or with ``shared_translation`` all frames of a sample share one.

        :param images: ``(K * B, C, H, W)`` frames in the order of :meth:`stack_images`.
        :param pad: Maximum shift in pixels.
        :param generator: Optional torch generator for the offsets.
        :return: ``(K * B, C, H + 2 * pad, W + 2 * pad)`` translated frames, same order.
        """
        if self.image_keys is None or pad == 0 or not self.shared_translation:
            return random_translate(images, pad, generator)
        n_frames = len(self.image_keys)
        offsets = random_offsets(images.shape[0] // n_frames, pad, images.device, generator).repeat(1, n_frames)
        return translate_by(images, pad, offsets)

    def forward(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
        return self.merge_latents(self.pixel_encoder(self.stack_images(observations)))


def save_pixel_encoder(encoder: PixelEncoder, path: str) -> None:
    """
    Save a :class:`PixelEncoder` (architecture and weights) in the form that
    ``ContrastiveTD3(policy_kwargs=dict(reward_encoder=path))`` loads as a frozen, pretrained reward encoder.

    :param encoder: The encoder.
    :param path: Output file (``.pt``).
    """
    th.save({"kwargs": encoder.kwargs, "state_dict": encoder.state_dict()}, path)


def load_pixel_encoder(path: str, device: th.device | str = "cpu") -> PixelEncoder:
    """
    Load a :class:`PixelEncoder` saved by :func:`save_pixel_encoder`.

    :param path: The file.
    :param device: Where to put it.
    :return: The encoder, in eval mode.
    """
    data = th.load(path, map_location=device, weights_only=False)
    if not isinstance(data, dict) or "kwargs" not in data or "state_dict" not in data:
        raise ValueError(f"{path} is not a saved PixelEncoder; write one with sb3_pixgoal.save_pixel_encoder().")
    encoder = PixelEncoder(**data["kwargs"]).to(device)
    encoder.load_state_dict(data["state_dict"])
    return encoder.eval()
