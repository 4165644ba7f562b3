import numpy as np
import pytest
import torch as th

from sb3_pixgoal.data.goal_subsets import encode_frames, select_diverse_goals


def clustered_latents(n_clusters: int = 5, per_cluster: int = 20, dim: int = 8, seed: int = 0) -> tuple[th.Tensor, np.ndarray]:
    """Tight clusters around orthogonal directions, shuffled: any diverse set of n_clusters has one per cluster."""
    generator = th.Generator().manual_seed(seed)
    centres = th.eye(dim)[:n_clusters] * 5.0
    labels = th.arange(n_clusters).repeat_interleave(per_cluster)
    latents = centres[labels] + 0.05 * th.randn(len(labels), dim, generator=generator)
    order = th.randperm(len(labels), generator=generator)
    return latents[order], labels[order].numpy()


@pytest.mark.parametrize("first", [0, 17, 99])
def test_one_goal_per_cluster(first: int) -> None:
    latents, labels = clustered_latents()
    selected = select_diverse_goals(latents, 5, first=first)
    assert selected[0] == first
    assert sorted(labels[selected].tolist()) == [0, 1, 2, 3, 4]


def test_matches_naive_farthest_point() -> None:
    latents = th.randn(60, 6, generator=th.Generator().manual_seed(1))
    unit = th.nn.functional.normalize(latents, dim=1)
    similarity = unit @ unit.T
    expected = [3]
    while len(expected) < 10:
        scores = similarity[:, expected].max(dim=1).values
        scores[expected] = th.inf
        expected.append(int(scores.argmin()))
    assert select_diverse_goals(latents, 10, first=3) == expected


def test_never_duplicates_even_with_duplicate_frames() -> None:
    latents = th.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    selected = select_diverse_goals(latents, 4)
    assert sorted(selected) == [0, 1, 2, 3]
    assert selected[1] in (2, 3)  # the orthogonal frame comes before the duplicate


def test_k_equals_n_and_errors() -> None:
    latents = th.randn(7, 3)
    assert sorted(select_diverse_goals(latents, 7)) == list(range(7))
    with pytest.raises(ValueError, match="k=8"):
        select_diverse_goals(latents, 8)
    with pytest.raises(ValueError, match="k=0"):
        select_diverse_goals(latents, 0)
    with pytest.raises(ValueError, match="first"):
        select_diverse_goals(latents, 2, first=7)
    with pytest.raises(ValueError, match="shape"):
        select_diverse_goals(latents[0], 1)


def test_encode_frames_batches() -> None:
    frames = np.random.default_rng(0).integers(0, 256, (10, 3, 4, 4), dtype=np.uint8)

    def encode(batch: th.Tensor) -> th.Tensor:
        assert batch.dtype == th.uint8 and len(batch) <= 4
        return batch.float().flatten(1)[:, :2]

    latents = encode_frames(encode, frames, batch_size=4)
    assert latents.shape == (10, 2)
    np.testing.assert_allclose(latents.numpy(), frames.reshape(10, -1)[:, :2])
