import math

import numpy as np
import pytest
import torch as th

from sb3_pixgoal.her.rewards import (
    DEFAULT_L2_EPS,
    REWARD_FNS,
    cosine_dense,
    cosine_sparse,
    cosine_sqrt_dense,
    exp_l2_dense,
    get_reward_fn,
    l2_sparse,
    reward_agreement,
    reward_decision_threshold,
)


def _unit(angle: float) -> th.Tensor:
    return th.tensor([[math.cos(angle), math.sin(angle), 0.0]])


@pytest.mark.parametrize("name", sorted(REWARD_FNS))
def test_identical_latents_give_zero(name):
    x = th.randn(16, 8)
    rewards = get_reward_fn(name)(x, x.clone())
    assert rewards.shape == (16,)
    assert th.allclose(rewards, th.zeros(16), atol=1e-6)


@pytest.mark.parametrize("name", sorted(REWARD_FNS))
def test_range(name):
    th.manual_seed(0)
    x, y = th.randn(1000, 8), th.randn(1000, 8)
    # include anti-aligned and far-away pairs
    x, y = th.cat([x, y[:10]]), th.cat([y, -y[:10] * 100])
    rewards = get_reward_fn(name)(x, y)
    assert rewards.min() >= -1.0 and rewards.max() <= 0.0


def test_cosine():
    x = _unit(0.0)
    assert cosine_dense(x, _unit(math.pi / 2)).item() == pytest.approx(-1.0, abs=1e-6)  # orthogonal
    assert cosine_dense(x, _unit(math.pi)).item() == pytest.approx(-1.0, abs=1e-6)  # anti-aligned is clamped
    assert cosine_dense(x, _unit(math.pi / 3)).item() == pytest.approx(-0.5, abs=1e-6)
    assert cosine_sparse(x, _unit(math.pi / 2)).item() == -1.0
    assert cosine_sparse(x, _unit(math.acos(0.96))).item() == 0.0
    assert cosine_sparse(x, _unit(math.acos(0.94))).item() == -1.0
    assert get_reward_fn("cosine_sparse", eps=0.9)(x, _unit(math.acos(0.94))).item() == 0.0
    assert cosine_sparse(th.zeros(1, 3), th.zeros(1, 3)).item() == -1.0  # zero latents: no nan


def test_cosine_sqrt_is_linear_in_a_small_angle():
    x = _unit(0.0)
    assert cosine_sqrt_dense(x, x).item() == 0.0
    assert cosine_sqrt_dense(x, _unit(math.pi / 2)).item() == pytest.approx(-1.0, abs=1e-6)
    assert cosine_sqrt_dense(x, _unit(math.pi)).item() == pytest.approx(-1.0, abs=1e-6)  # clamped like cosine_dense
    assert cosine_sqrt_dense(x, _unit(math.pi / 3)).item() == pytest.approx(-math.sqrt(0.5), abs=1e-6)
    # halving a small offset halves the reward (cosine_dense would quarter it)
    small, half = cosine_sqrt_dense(x, _unit(0.02)).item(), cosine_sqrt_dense(x, _unit(0.01)).item()
    assert half / small == pytest.approx(0.5, rel=1e-3)
    assert cosine_dense(x, _unit(0.01)).item() / cosine_dense(x, _unit(0.02)).item() == pytest.approx(0.25, rel=1e-2)
    assert cosine_sqrt_dense(th.zeros(1, 3), th.zeros(1, 3)).item() == -1.0  # zero latents: not reached, no nan
    # the gradient stays finite at the goal
    y = _unit(0.0).requires_grad_(True)
    cosine_sqrt_dense(x, y).sum().backward()
    assert th.isfinite(y.grad).all()


def test_l2():
    x = th.zeros(1, 2)
    assert l2_sparse(x, th.tensor([[0.5, 0.0]])).item() == 0.0
    assert l2_sparse(x, th.tensor([[0.8, 0.0]])).item() == -1.0
    assert get_reward_fn("l2_sparse", eps=1.0)(x, th.tensor([[0.8, 0.0]])).item() == 0.0
    assert exp_l2_dense(x, th.tensor([[3.0, 4.0]])).item() == pytest.approx(math.exp(-5.0) - 1.0)
    assert DEFAULT_L2_EPS == pytest.approx(math.log(2))


def test_lookup_errors_and_callables():
    with pytest.raises(ValueError, match="cosine_sparse"):
        get_reward_fn("cosine")

    def custom(x, y):
        return -th.ones(len(x))

    assert get_reward_fn(custom) is custom
    with pytest.raises(ValueError, match="callable"):
        get_reward_fn(custom, eps=0.5)


@pytest.mark.parametrize(
    "dense, sparse", [("cosine_dense", "cosine_sparse"), ("cosine_sqrt_dense", "cosine_sparse"), ("exp_l2_dense", "l2_sparse")]
)
def test_dense_decision_matches_sparse(dense, sparse):
    th.manual_seed(1)
    x = th.randn(2000, 3)
    y = x + 0.4 * th.randn(2000, 3)
    threshold = reward_decision_threshold(dense)
    assert th.equal(get_reward_fn(dense)(x, y) >= threshold, get_reward_fn(sparse)(x, y) == 0)
    assert reward_decision_threshold(sparse) == -0.5
    assert reward_decision_threshold("cosine_dense") == pytest.approx(-0.05)
    assert reward_decision_threshold("exp_l2_dense") == pytest.approx(-0.5)
    assert reward_decision_threshold("cosine_dense", eps=0.8) == pytest.approx(-0.2)


def test_reward_agreement():
    success = np.array([1, 1, 0, 0, 0, 1], dtype=bool)
    perfect = reward_agreement(success.astype(np.float32) - 1.0, success)
    assert perfect == pytest.approx(
        {"reward_correlation": 1.0, "reward_precision": 1.0, "reward_recall": 1.0, "reward_true_success_rate": 0.5}
    )
    # predicted: 0, 2, 3 -> one hit out of three predictions, one of three true successes
    rewards = th.tensor([[0.0], [-1.0], [0.0], [0.0], [-1.0], [-1.0]])
    stats = reward_agreement(rewards, th.from_numpy(success))
    assert all(type(value) is float for value in stats.values())
    assert stats["reward_precision"] == pytest.approx(1 / 3)
    assert stats["reward_recall"] == pytest.approx(1 / 3)
    assert stats["reward_correlation"] == pytest.approx(np.corrcoef(rewards.numpy().ravel(), success)[0, 1])
    # dense threshold
    stats = reward_agreement(np.array([-0.01, -0.2, -0.9]), np.array([1, 1, 0]), threshold=-0.05)
    assert stats["reward_precision"] == 1.0 and stats["reward_recall"] == 0.5
    # constant inputs: no nan
    constant = reward_agreement(-np.ones(4), np.zeros(4))
    assert constant == {
        "reward_correlation": 0.0,
        "reward_precision": 0.0,
        "reward_recall": 0.0,
        "reward_true_success_rate": 0.0,
    }
    with pytest.raises(ValueError):
        reward_agreement(np.zeros(3), np.zeros(4))
