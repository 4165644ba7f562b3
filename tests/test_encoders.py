"""Random translation, the pixel encoder, the goal-image extractor and the CURL head."""

import numpy as np
import pytest
import torch as th
import torch.nn.functional as F
from gymnasium import spaces

from sb3_pixgoal.common.augmentations import center_translate, random_offsets, random_translate
from sb3_pixgoal.common.curl import CurlHead, duplicate_frames
from sb3_pixgoal.common.encoders import GoalImageEncoder, PixelEncoder, load_pixel_encoder, save_pixel_encoder
from sb3_pixgoal.data.pretraining import pretrain_encoder


def _offset(canvas: th.Tensor, image: th.Tensor, pad: int) -> list[tuple[int, int]]:
    h, w = image.shape[-2:]
    return [
        (dy, dx)
        for dy in range(2 * pad + 1)
        for dx in range(2 * pad + 1)
        if th.equal(canvas[:, dy : dy + h, dx : dx + w], image)
    ]


def test_random_translate_keeps_every_pixel_on_a_zero_canvas():
    th.manual_seed(0)
    images = th.randint(1, 256, (64, 3, 10, 12), dtype=th.uint8)
    out = random_translate(images, pad=3)
    assert out.shape == (64, 3, 16, 18) and out.dtype == th.uint8
    assert out.is_contiguous(memory_format=th.channels_last)  # the fast layout for CPU convolutions
    offsets = []
    for canvas, image in zip(out, images, strict=True):
        found = _offset(canvas, image, 3)
        assert len(found) == 1  # the image is there, whole, once
        offsets.append(found[0])
        # Everything else is the zero canvas: the pixel sums match exactly.
        assert canvas.long().sum() == image.long().sum()
    # Offsets are independent per image and cover the range (not a random crop, not one shift for the batch).
    assert len(set(offsets)) > 20
    assert {dy for dy, _ in offsets} == set(range(7))
    assert th.equal(random_translate(images, 0), images)
    # Given offsets: images that share a column of offsets move together.
    offsets = random_offsets(32, 3).repeat(1, 2)
    first, second = random_translate(images, 3, offsets=offsets).chunk(2)
    assert all(_offset(a, i, 3) == _offset(b, j, 3) for a, b, i, j in zip(first, second, *images.chunk(2), strict=True))
    with pytest.raises(ValueError, match=r"offsets must be a \(2, 64\) tensor of integers in \[0, 6\]"):
        random_translate(images, 3, offsets=random_offsets(32, 3))
    with pytest.raises(ValueError, match="offsets must be"):
        random_translate(images, 3, offsets=offsets + 7)


def test_center_translate_is_the_unshifted_view():
    images = th.randint(1, 256, (2, 3, 8, 8), dtype=th.uint8)
    out = center_translate(images, 2)
    assert out.shape == (2, 3, 12, 12)
    assert all(_offset(c, i, 2) == [(2, 2)] for c, i in zip(out, images, strict=True))
    # channels-last, so that the encoder converts it to float without a layout copy; from either input layout
    assert out.is_contiguous(memory_format=th.channels_last)
    assert th.equal(center_translate(images.contiguous(memory_format=th.channels_last), 2), out)
    assert th.equal(out, th.nn.functional.pad(images, (2, 2, 2, 2)))


def test_pixel_encoder_centres_plain_frames_and_scales_uint8():
    encoder = PixelEncoder((3, 36, 36), features_dim=8, n_filters=(4, 4), strides=(2, 2), augmentation_pad=2)
    frames = th.randint(0, 256, (5, 3, 36, 36), dtype=th.uint8)
    latents = encoder(frames)
    assert latents.shape == (5, 8) and latents.dtype == th.float32
    assert th.allclose(latents, encoder(center_translate(frames, 2)))
    assert th.allclose(latents, encoder(frames.float() / 255.0), atol=1e-5)
    # LayerNorm on the output: zero mean, unit variance per latent (up to its affine init of 1 and 0).
    assert th.allclose(latents.mean(dim=1), th.zeros(5), atol=1e-5)


def test_bfloat16_convolutions_keep_float32_latents():
    encoder = PixelEncoder((3, 36, 36), features_dim=8, n_filters=(4, 4), strides=(2, 2), precision="bfloat16")
    reference = PixelEncoder((3, 36, 36), features_dim=8, n_filters=(4, 4), strides=(2, 2))
    reference.load_state_dict(encoder.state_dict())
    frames = th.randint(0, 256, (5, 3, 36, 36), dtype=th.uint8)
    latents = encoder(frames)
    assert latents.dtype == th.float32
    assert th.allclose(latents, reference(frames), atol=0.1)
    with pytest.raises(ValueError, match="precision"):
        PixelEncoder((3, 36, 36), precision="float16")


def test_goal_image_encoder_one_shared_pass():
    image = spaces.Box(0, 255, (3, 36, 36), np.uint8)
    space = spaces.Dict(observation=image, achieved_goal=image, desired_goal=image)
    extractor = GoalImageEncoder(space, features_dim=8, n_filters=(4, 4), strides=(2, 2))
    assert extractor.features_dim == 16
    obs = {key: th.randint(0, 256, (4, 3, 36, 36), dtype=th.uint8) for key in space.spaces}
    calls = []
    extractor.pixel_encoder.register_forward_hook(lambda module, inputs, output: calls.append(inputs[0].shape[0]))
    features = extractor(obs)
    assert calls == [8]  # observation and goal frames in one batch of 2B
    encode = extractor.pixel_encoder
    assert th.allclose(features, th.cat([encode(obs["observation"]), encode(obs["desired_goal"])], dim=1))
    # achieved_goal is not a policy input.
    obs["achieved_goal"] = th.zeros_like(obs["achieved_goal"])
    assert th.allclose(features, extractor(obs))


@pytest.mark.parametrize("shared", [False, True])
def test_shared_translation_moves_frame_and_goal_together(shared):
    image = spaces.Box(0, 255, (3, 12, 12), np.uint8)
    space = spaces.Dict(observation=image, achieved_goal=image, desired_goal=image)
    extractor = GoalImageEncoder(space, features_dim=4, n_filters=(4,), strides=(2,), shared_translation=shared)
    frames = th.randint(1, 256, (64, 3, 12, 12), dtype=th.uint8)  # no zero pixel: the offset is unambiguous
    goals = th.randint(1, 256, (64, 3, 12, 12), dtype=th.uint8)
    current, goal = extractor.translate(th.cat([frames, goals]), 2).chunk(2)
    same = [_offset(current[k], frames[k], 2) == _offset(goal[k], goals[k], 2) for k in range(64)]
    assert all(same) if shared else not all(same)


def test_shared_translation_needs_a_goal_space():
    with pytest.raises(ValueError, match="shared_translation=True translates a frame together with its goal"):
        GoalImageEncoder(spaces.Box(0, 255, (3, 36, 36), np.uint8), shared_translation=True)


def test_save_and_load_pixel_encoder(tmp_path):
    encoder = PixelEncoder((3, 36, 36), features_dim=8, n_filters=(4, 4), strides=(2, 2), augmentation_pad=1)
    save_pixel_encoder(encoder, str(tmp_path / "encoder.pt"))
    loaded = load_pixel_encoder(str(tmp_path / "encoder.pt"))
    frames = th.randint(0, 256, (3, 3, 36, 36), dtype=th.uint8)
    assert loaded.kwargs == encoder.kwargs
    assert th.equal(loaded(frames), encoder(frames))
    th.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a saved PixelEncoder"):
        load_pixel_encoder(str(tmp_path / "other.pt"))


def test_curl_head_logits_and_loss():
    head = CurlHead(3)
    with th.no_grad():
        head.W.copy_(th.eye(3))
    z = th.eye(3) * 10
    logits = head.logits(z, z)
    assert th.allclose(logits.max(dim=1).values, th.zeros(3))  # row max subtracted
    assert th.allclose(logits, z @ z.T - 100)
    assert head.loss(z, z) < 1e-3  # each anchor picks its own positive
    assert th.isclose(head.loss(z, z.roll(1, dims=0)), F.cross_entropy(z @ z.roll(1, 0).T, th.arange(3)))
    assert th.isclose(head.loss(th.zeros(4, 3), th.zeros(4, 3)), th.log(th.tensor(4.0)))


def test_duplicate_frames_are_not_negatives():
    th.manual_seed(0)
    images = th.randint(0, 256, (6, 3, 36, 36), dtype=th.uint8)
    images[4] = images[1]  # e.g. one episode's goal frame, sampled twice
    mask = duplicate_frames(images)
    expected = th.zeros(6, 6, dtype=th.bool)
    expected[1, 4] = expected[4, 1] = True
    assert th.equal(mask, expected)
    head = CurlHead(4)
    z_anchor, z_positive = th.randn(6, 4), th.randn(6, 4)
    logits = head.logits(z_anchor, z_positive)
    logits[1, 4] = logits[4, 1] = float("-inf")
    assert th.isclose(head.loss(z_anchor, z_positive, mask), F.cross_entropy(logits, th.arange(6)))
    assert not th.isclose(head.loss(z_anchor, z_positive, mask), head.loss(z_anchor, z_positive))


def test_pretraining_does_not_push_apart_copies_of_one_frame():
    # 2 distinct frames, 8 copies each: unmasked, the 7 copies would be negatives and hold the loss above log(8)
    frames = np.random.default_rng(0).integers(0, 256, (2, 3, 36, 36), dtype=np.uint8).repeat(8, axis=0)
    encoder = PixelEncoder((3, 36, 36), features_dim=8, n_filters=(4, 4), strides=(2, 2), augmentation_pad=1)
    losses = pretrain_encoder(
        encoder, frames, n_updates=100, batch_size=16, learning_rate=1e-2, contrastive_learning_rate=1e-2, progress_bar=False
    )
    assert np.mean(losses[-10:]) < 0.5 * np.log(8), losses[-10:]
