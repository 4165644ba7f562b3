import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.logger import configure

from sb3_pixgoal import PixelEncoder, save_pixel_encoder
from sb3_pixgoal.baselines import InverseModel
from sb3_pixgoal.data.datasets import collect_dataset, save_dataset
from sb3_pixgoal.training.callbacks import evaluate_goal_success
from sb3_pixgoal.training.eval_sets import make_eval_pairs

TINY = dict(features_dim=16, net_arch=(64, 64), n_filters=(8, 8), strides=(2, 1))
ENV_KWARGS = dict(image_size=36, episode_length=5)


def goal_space(shape: tuple[int, int, int]) -> spaces.Dict:
    image = spaces.Box(0, 255, shape, np.uint8)
    return spaces.Dict({"observation": image, "achieved_goal": image, "desired_goal": image})


def square_dataset(n_episodes: int, horizon: int, seed: int, size: int = 16) -> dict:
    """A bright 3x3 square on black that the action shifts by ``2 * action`` pixels: the action is a function of o_t, o_t+1."""
    rng = np.random.default_rng(seed)
    frames = np.zeros((n_episodes, horizon + 1, 1, size, size), np.uint8)
    actions = rng.integers(-2, 3, (n_episodes, horizon, 2)).astype(np.float32) / 2
    position = rng.integers(0, size - 2, (n_episodes, 2))
    for t in range(horizon + 1):
        for e in range(n_episodes):
            row, col = position[e]
            frames[e, t, 0, row : row + 3, col : col + 3] = 255
        if t < horizon:
            # Bounce off the border (flip the action) so every move happens in full.
            outside = (position + 2 * actions[:, t] < 0) | (position + 2 * actions[:, t] > size - 3)
            actions[:, t][outside] *= -1
            position = position + (2 * actions[:, t]).astype(int)
    return dict(frames=frames, actions=actions)


def test_learns_square_shift():
    train, held_out = square_dataset(64, 8, seed=0), square_dataset(16, 8, seed=1)
    model = InverseModel(goal_space((1, 16, 16)), spaces.Box(-1, 1, (2,)), augmentation_pad=1, seed=0, **TINY)
    losses = model.fit(train, n_updates=400, batch_size=64)
    variance = float(train["actions"].var())
    assert np.mean(losses[:10]) > 0.5 * variance
    assert np.mean(losses[-20:]) < 0.1 * variance

    frames, actions = held_out["frames"], held_out["actions"]
    obs = {"observation": frames[:, :-1].reshape(-1, 1, 16, 16), "desired_goal": frames[:, 1:].reshape(-1, 1, 16, 16)}
    predicted, state = model.predict(obs)
    assert state is None and predicted.shape == (16 * 8, 2)
    truth = actions.reshape(-1, 2)
    for dim in range(2):
        assert np.corrcoef(predicted[:, dim], truth[:, dim])[0, 1] > 0.9


def test_contrastive_and_pretrained_encoder(tmp_path):
    train = square_dataset(16, 4, seed=0)
    space, action_space = goal_space((1, 16, 16)), spaces.Box(-1, 1, (2,))
    model = InverseModel(space, action_space, contrastive_coef=1.0, seed=0, **TINY)
    logger = configure(str(tmp_path / "logs"), ["csv"])
    model.set_logger(logger)
    key_before = [p.clone() for p in model.key_encoder.parameters()]
    model.fit(train, n_updates=6, batch_size=16, log_interval=3)
    assert any(not th.equal(a, b) for a, b in zip(key_before, model.key_encoder.parameters(), strict=True))
    header = (tmp_path / "logs" / "progress.csv").read_text().splitlines()[0]
    assert "train/inverse_loss" in header and "train/contrastive_loss" in header

    encoder = PixelEncoder((1, 16, 16), features_dim=12, n_filters=(4,), strides=(2,), augmentation_pad=1)
    save_pixel_encoder(encoder, str(tmp_path / "encoder.pt"))
    frozen = InverseModel(space, action_space, net_arch=(16,), pretrained_encoder=str(tmp_path / "encoder.pt"))
    assert frozen.kwargs["features_dim"] == 12 and frozen.freeze_encoder
    weights = [p.clone() for p in frozen.encoder.parameters()]
    head = [p.clone() for p in frozen.head.parameters()]
    frozen.fit(train, n_updates=3, batch_size=8)
    assert all(th.equal(a, b) for a, b in zip(weights, frozen.encoder.parameters(), strict=True))
    assert any(not th.equal(a, b) for a, b in zip(head, frozen.head.parameters(), strict=True))

    tuned = InverseModel(space, action_space, pretrained_encoder=str(tmp_path / "encoder.pt"), freeze_encoder=False)
    tuned.fit(train, n_updates=3, batch_size=8)
    assert any(not th.equal(a, b) for a, b in zip(weights, tuned.encoder.parameters(), strict=True))
    with pytest.raises(ValueError, match="freeze_encoder=False"):
        InverseModel(space, action_space, pretrained_encoder=str(tmp_path / "encoder.pt"), contrastive_coef=1.0)


def test_env_dataset_end_to_end(tmp_path):
    env_id = "PixelGoalPointMass-v0"
    env = gym.make(env_id, **ENV_KWARGS)
    dataset = collect_dataset(env, n_episodes=4, seed=0, progress_bar=False)
    save_dataset(str(tmp_path / "data.npz"), **dataset)
    model = InverseModel(env.observation_space, env.action_space, seed=0, **TINY)
    losses = model.fit(tmp_path / "data.npz", n_updates=5, batch_size=8)
    assert len(losses) == 5 and np.isfinite(losses).all()

    obs, _ = env.reset(seed=3)
    action, _ = model.predict(obs)
    assert action.shape == env.action_space.shape and env.action_space.contains(action.astype(np.float32))
    envs = [env, gym.make(env_id, **ENV_KWARGS)]
    metrics = evaluate_goal_success(model, envs, make_eval_pairs(env, n_pairs=2))
    assert metrics["n_episodes"] == 2 and 0.0 <= metrics["success_rate"] <= 1.0

    model.save(tmp_path / "inverse.pt")
    loaded = InverseModel.load(tmp_path / "inverse.pt", device="cpu")
    batch = {key: np.stack([obs[key], obs[key]]) for key in obs}
    np.testing.assert_array_equal(loaded.predict(batch)[0], model.predict(batch)[0])
    assert loaded.n_updates == 5 and loaded.kwargs == model.kwargs
    loaded.fit(dataset, n_updates=2, batch_size=8)  # the optimizer state came back too


def test_bad_inputs(tmp_path):
    space, action_space = goal_space((1, 16, 16)), spaces.Box(-1, 1, (2,))
    model = InverseModel(space, action_space, **TINY)
    data = square_dataset(2, 3, seed=0)
    with pytest.raises(ValueError, match="channel-last"):
        model.fit(dict(frames=data["frames"].transpose(0, 1, 3, 4, 2), actions=data["actions"]), 1)
    with pytest.raises(ValueError, match="empty"):
        model.fit(dict(frames=data["frames"][:0], actions=data["actions"][:0]), 1)
    with pytest.raises(ValueError, match="frame shape"):
        model.fit(dict(frames=data["frames"][..., :8], actions=data["actions"]), 1)
    with pytest.raises(ValueError, match="actions"):
        model.fit(dict(frames=data["frames"], actions=data["actions"][:, :, :1]), 1)
    with pytest.raises(ValueError, match="'actions'"):
        model.fit(dict(frames=data["frames"]), 1)
    with pytest.raises(ValueError, match="uint8"):
        model.fit(dict(frames=data["frames"].astype(np.float32), actions=data["actions"]), 1)

    frame = data["frames"][0, 0]
    with pytest.raises(ValueError, match="channel-last"):
        model.predict({"observation": frame.transpose(1, 2, 0), "desired_goal": frame.transpose(1, 2, 0)})
    with pytest.raises(ValueError, match="expected"):
        model.predict({"observation": frame[:, :8], "desired_goal": frame})
    with pytest.raises(ValueError, match="differ"):
        model.predict({"observation": frame, "desired_goal": np.stack([frame, frame])})
    with pytest.raises(ValueError, match="same shape"):
        InverseModel(spaces.Dict({**space.spaces, "desired_goal": spaces.Box(0, 255, (1, 8, 8), np.uint8)}), action_space)
    with pytest.raises(ValueError, match="bounded Box"):
        InverseModel(space, spaces.Discrete(3))
    th.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a saved InverseModel"):
        InverseModel.load(tmp_path / "other.pt")
