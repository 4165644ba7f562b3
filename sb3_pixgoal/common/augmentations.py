"""Random translation (paper, Algorithm 1), batched on the device with no Python loop."""

import torch as th
import torch.nn.functional as F


def random_offsets(n: int, pad: int, device: th.device | str = "cpu", generator: th.Generator | None = None) -> th.Tensor:
    """
    Draw the canvas offsets of :func:`random_translate`.

    :param n: Number of images.
    :param pad: Maximum shift in pixels.
    :param device: Device of the offsets (that of the images).
    :param generator: Optional torch generator (defaults to the global RNG, seeded by SB3).
    :return: ``(2, n)`` row and column offsets, each in ``[0, 2 * pad]``.
    """
    return th.randint(0, 2 * pad + 1, (2, n), device=device, generator=generator)


def random_translate(
    images: th.Tensor, pad: int, generator: th.Generator | None = None, offsets: th.Tensor | None = None
) -> th.Tensor:
    """
    Place each image at an independent random offset inside a zero canvas ``pad`` pixels larger on every side.

    Unlike a random crop, no pixel of the image is lost, so a small moving part (the point mass) can never be cut out.
    The output is laid out channels-last in memory, the fast format for CPU convolutions.

    :param images: Batch of images ``(N, C, H, W)``, any dtype (uint8 stays uint8).
    :param pad: Maximum shift in pixels; the canvas is ``(H + 2 * pad, W + 2 * pad)``. ``0`` returns the input.
    :param generator: Optional torch generator for the offsets (defaults to the global RNG, seeded by SB3).
    :param offsets: ``(2, N)`` offsets from :func:`random_offsets` to use instead of drawing new ones (frames that
        must move together, e.g. a frame and its goal frame, get the same column).
    :return: Translated images ``(N, C, H + 2 * pad, W + 2 * pad)``.
    """
    if pad == 0:
        return images
    if offsets is None:
        offsets = random_offsets(images.shape[0], pad, images.device, generator)
    elif offsets.shape != (2, images.shape[0]) or bool(((offsets < 0) | (offsets > 2 * pad)).any()):
        # An offset above 2 * pad would index from the end of the windows: a wrong canvas, not an error.
        got = f"shape {tuple(offsets.shape)}"
        if offsets.shape == (2, images.shape[0]):
            got = f"values {offsets.min().item()}-{offsets.max().item()}"
        raise ValueError(
            f"offsets must be a (2, {images.shape[0]}) tensor of integers in [0, {2 * pad}] (one row and one column "
            f"shift per image, see random_offsets), got {got}."
        )
    return translate_by(images, pad, offsets)


def translate_by(images: th.Tensor, pad: int, offsets: th.Tensor) -> th.Tensor:
    """
    :func:`random_translate` with given offsets, unchecked: for offsets drawn by :func:`random_offsets` (checking
    them would cost a host sync on a GPU).

    :param images: Batch of images ``(N, C, H, W)``, any dtype.
    :param pad: Canvas margin in pixels, at least 1.
    :param offsets: ``(2, N)`` row and column offsets in ``[0, 2 * pad]``.
    :return: Translated images ``(N, C, H + 2 * pad, W + 2 * pad)``, channels-last in memory.
    """
    n, _, h, w = images.shape
    # A canvas at offset o is the window at 2 * pad - o of the frame padded by 2 * pad: one gather of whole windows,
    # 4-5x faster on the CPU than scattering pixels into the canvas with three broadcast index tensors.
    windows = _padded_channels_last(images, 2 * pad).unfold(1, h + 2 * pad, 1).unfold(2, w + 2 * pad, 1)
    # (N, 2p + 1, 2p + 1, C, H + 2p, W + 2p) -> (N, C, H + 2p, W + 2p), channels-last
    return windows[th.arange(n, device=images.device), 2 * pad - offsets[0], 2 * pad - offsets[1]]


def _padded_channels_last(images: th.Tensor, margin: int) -> th.Tensor:
    """
    :param images: ``(N, C, H, W)`` images.
    :param margin: Zero margin on every side.
    :return: ``(N, H + 2 * margin, W + 2 * margin, C)`` contiguous: the padded images, channels last.
    """
    if images.is_contiguous(memory_format=th.channels_last):
        return F.pad(images.permute(0, 2, 3, 1), (0, 0, margin, margin, margin, margin))
    padded = F.pad(images, (margin, margin, margin, margin))
    if images.dtype == th.uint8:
        # Transpose by stacking the channel planes: 2x faster than permute().contiguous() on the CPU for 3 uint8
        # channels (measured; not for float32 frames, which keep the plain copy).
        return th.stack(padded.unbind(1), dim=-1)
    return padded.permute(0, 2, 3, 1).contiguous()


def center_translate(images: th.Tensor, pad: int) -> th.Tensor:
    """
    Place each image at the centre of the zero canvas used by :func:`random_translate` (the un-augmented view).

    :param images: Batch of images ``(N, C, H, W)``.
    :param pad: Canvas margin in pixels.
    :return: Images ``(N, C, H + 2 * pad, W + 2 * pad)``, channels-last in memory (the encoder's layout).
    """
    if pad == 0:
        return images
    return _padded_channels_last(images, pad).permute(0, 3, 1, 2)
