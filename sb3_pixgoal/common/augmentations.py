"""Random translation (paper, Algorithm 1), batched on the device with no Python loop."""

import torch as th


def random_translate(images: th.Tensor, pad: int, generator: th.Generator | None = None) -> th.Tensor:
    """
    Place each image at an independent random offset inside a zero canvas ``pad`` pixels larger on every side.

    Unlike a random crop, no pixel of the image is lost, so a small moving part (the point mass) can never be cut out.
    The output is laid out channels-last in memory, the fast format for CPU convolutions.

    :param images: Batch of images ``(N, C, H, W)``, any dtype (uint8 stays uint8).
    :param pad: Maximum shift in pixels; the canvas is ``(H + 2 * pad, W + 2 * pad)``. ``0`` returns the input.
    :param generator: Optional torch generator for the offsets (defaults to the global RNG, seeded by SB3).
    :return: Translated images ``(N, C, H + 2 * pad, W + 2 * pad)``.
    """
    if pad == 0:
        return images
    n, c, h, w = images.shape
    device = images.device
    offsets = th.randint(0, 2 * pad + 1, (2, n, 1), device=device, generator=generator)
    rows = (offsets[0] + th.arange(h, device=device))[:, :, None]  # (N, H, 1)
    cols = (offsets[1] + th.arange(w, device=device))[:, None, :]  # (N, 1, W)
    batch = th.arange(n, device=device)[:, None, None]
    canvas = images.new_zeros((n, h + 2 * pad, w + 2 * pad, c))
    canvas[batch, rows, cols] = images.permute(0, 2, 3, 1)
    return canvas.permute(0, 3, 1, 2)


def center_translate(images: th.Tensor, pad: int) -> th.Tensor:
    """
    Place each image at the centre of the zero canvas used by :func:`random_translate` (the un-augmented view).

    :param images: Batch of images ``(N, C, H, W)``.
    :param pad: Canvas margin in pixels.
    :return: Images ``(N, C, H + 2 * pad, W + 2 * pad)``.
    """
    if pad == 0:
        return images
    return th.nn.functional.pad(images, (pad, pad, pad, pad))
