import copy
import os

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_pixgoal.contrastive_td3.compat import upgrade_replay_buffer
from sb3_pixgoal.her.buffers import IMAGE_KEYS, EncoderHerReplayBuffer, EncoderHerSamples
from sb3_pixgoal.her.labellers import LatentRewardLabeller, RewardLabeller

SHAPE = (1, 4, 4)
GOAL_POS = 3  # true goal position of every episode in the crafted data
ACTION_SPACE = spaces.Box(-1, 1, (2,), np.float32)
# the encoder-reward test runs on the accelerator when there is one
DEVICE = "cuda" if th.cuda.is_available() else "cpu"


def _obs_space(shape=SHAPE) -> spaces.Dict:
    return spaces.Dict({key: spaces.Box(0, 255, shape, np.uint8) for key in IMAGE_KEYS})


def _frame(ep: int, t: int, kind: int = 0) -> np.ndarray:
    """A frame that encodes (episode id, time, kind) in its pixels; kind 1 is a goal frame."""
    frame = np.zeros(SHAPE, dtype=np.uint8)
    frame[0, 0, :] = [ep // 256, ep % 256, t, kind]
    # the goal frame shows the goal position as its "time" so a time-aware encoder sees where the goal is
    if kind == 1:
        frame[0, 0, 2] = GOAL_POS
    return frame


def _decode(frames: th.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pixels = frames[:, 0, 0, :].cpu().numpy().astype(np.int64)
    return pixels[:, 0] * 256 + pixels[:, 1], pixels[:, 2], pixels[:, 3]


def _time_encoder(frames: th.Tensor) -> th.Tensor:
    """One-hot of the frame's time (goal frames: of the goal position): cosine reward == 'same position'."""
    assert frames.dtype == th.uint8 and frames.dim() == 4
    return th.nn.functional.one_hot(frames[:, 0, 0, 2].long(), 256).float()


class CraftedFiller:
    """Feeds a buffer transitions whose frames encode (episode, t); the action is (episode, t)."""

    def __init__(self, buffer: EncoderHerReplayBuffer, n_envs: int, lengths: list[int] | None = None, seed: int = 0):
        self.buffer, self.n_envs = buffer, n_envs
        self.rng = np.random.default_rng(seed)
        self.lengths = lengths or [3, 4, 5, 7, 9, 12]
        self.next_ep = 0
        self.ep = np.zeros(n_envs, dtype=np.int64)
        self.t = np.zeros(n_envs, dtype=np.int64)
        self.length = np.zeros(n_envs, dtype=np.int64)
        self.ep_lengths: dict[int, int] = {}
        self.ep_truncated: dict[int, bool] = {}
        for env_idx in range(n_envs):
            self._new_episode(env_idx)

    def _new_episode(self, env_idx: int) -> None:
        self.ep[env_idx], self.t[env_idx] = self.next_ep, 0
        self.length[env_idx] = self.rng.choice(self.lengths)
        self.ep_lengths[self.next_ep] = int(self.length[env_idx])
        self.ep_truncated[self.next_ep] = bool(self.next_ep % 2)
        self.next_ep += 1

    def step(self) -> None:
        obs = {key: np.zeros((self.n_envs, *SHAPE), dtype=np.uint8) for key in IMAGE_KEYS}
        next_obs = copy.deepcopy(obs)
        done = self.t + 1 == self.length
        infos = []
        for env_idx in range(self.n_envs):
            ep, t = int(self.ep[env_idx]), int(self.t[env_idx])
            obs["observation"][env_idx] = obs["achieved_goal"][env_idx] = _frame(ep, t)
            next_obs["observation"][env_idx] = next_obs["achieved_goal"][env_idx] = _frame(ep, t + 1)
            obs["desired_goal"][env_idx] = next_obs["desired_goal"][env_idx] = _frame(ep, 0, kind=1)
            # true state of the next frame is its time; the goal state is GOAL_POS
            info = {"state": np.array([t + 1.0, 0.0]), "goal_state": np.array([float(GOAL_POS), 0.0])}
            if done[env_idx] and self.ep_truncated[ep]:
                info["TimeLimit.truncated"] = True
            infos.append(info)
        action = np.stack([self.ep, self.t], axis=1).astype(np.float32)
        self.buffer.add(obs, next_obs, action, -np.ones(self.n_envs), done, infos)
        self.t += 1
        for env_idx in np.flatnonzero(done):
            self._new_episode(int(env_idx))

    def run(self, n_steps: int) -> "CraftedFiller":
        for _ in range(n_steps):
            self.step()
        return self


def _make_buffer(buffer_size=120, n_envs=2, device="cpu", **kwargs) -> EncoderHerReplayBuffer:
    kwargs.setdefault("reward_fn", "cosine_sparse")
    return EncoderHerReplayBuffer(buffer_size, _obs_space(), ACTION_SPACE, env=None, device=device, n_envs=n_envs, **kwargs)


def _check_batch(samples: EncoderHerSamples, filler: CraftedFiller, n_real: int, strategy: str) -> None:
    ep, t, kind = _decode(samples.observations["observation"])
    next_ep, next_t, next_kind = _decode(samples.next_observations["observation"])
    goal_ep, goal_t, goal_kind = _decode(samples.observations["desired_goal"])
    lengths = np.array([filler.ep_lengths[e] for e in ep])
    # observation is frame t, next observation frame t + 1 of the same episode (the final frame at the end)
    assert (kind == 0).all() and (next_kind == 0).all()
    assert (next_ep == ep).all() and (next_t == t + 1).all() and (next_t <= lengths).all()
    assert th.equal(samples.observations["achieved_goal"], samples.observations["observation"])
    assert th.equal(samples.next_observations["achieved_goal"], samples.next_observations["observation"])
    assert th.equal(samples.next_observations["desired_goal"], samples.observations["desired_goal"])
    # actions (ep, t) line up with the frames
    np.testing.assert_array_equal(samples.actions.numpy(), np.stack([ep, t], axis=1))
    # every goal comes from the same episode: real ones the episode goal, relabelled ones a (future) frame
    assert (goal_ep == ep).all()
    assert (goal_kind[:n_real] == 1).all() and (goal_kind[n_real:] == 0).all()
    relabelled_t, lo = goal_t[n_real:], next_t[n_real:]
    if strategy == "future":
        assert (relabelled_t >= lo).all() and (relabelled_t <= lengths[n_real:]).all()
        assert (relabelled_t > lo).any() and (relabelled_t == lo).any()
    elif strategy == "final":
        assert (relabelled_t == lengths[n_real:]).all()
    else:
        assert (relabelled_t >= 1).all() and (relabelled_t <= lengths[n_real:]).all() and (relabelled_t < lo).any()
    # dones: done * (1 - timeout), truncated episodes bootstrap
    is_last = next_t == lengths
    truncated = np.array([filler.ep_truncated[e] for e in ep])
    np.testing.assert_array_equal(samples.dones.numpy().ravel(), (is_last & ~truncated).astype(np.float32))
    assert samples.rewards.shape == (len(ep), 1) and samples.rewards.dtype == th.float32


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
@pytest.mark.parametrize("n_envs", [1, 2])
def test_goals_and_next_obs_after_wrap(strategy, n_envs):
    buffer = _make_buffer(buffer_size=60 * n_envs, n_envs=n_envs, goal_selection_strategy=strategy)
    filler = CraftedFiller(buffer, n_envs)
    buffer.set_reward_latents(_time_encoder)
    np.random.seed(0)
    for n_steps in (30, 70, 45, 200, 31, 97, 53):  # before, across and long after the ring wraps
        filler.run(n_steps)
        samples = buffer.sample(500)
        n_real = 500 - int(buffer.her_ratio * 500)
        assert n_real == 100
        _check_batch(samples, filler, n_real, strategy)
        # only the episode being overwritten and the unfinished one (<= 12 steps each) are not sampleable
        if buffer.full:
            assert ((buffer.ep_length > 0).sum(axis=0) >= 60 - 2 * 12).all()
    assert buffer.full
    # live (sampleable) episodes fit in the ring: at most capacity / shortest length of them
    n_live = len({int(e) for e in _decode(buffer.sample(2000).observations["observation"])[0]})
    assert n_live <= 60 * n_envs // 3
    # slots are reused: live episodes + unfinished ones, with little slack
    assert len(buffer.goal_frames) <= 2 * (60 * n_envs // 3 + n_envs) + 8


def test_reward_from_encoder_and_agreement():
    buffer = _make_buffer(distance_threshold=0.5, device=DEVICE)
    CraftedFiller(buffer, 2).run(300)
    calls = []

    def encode(frames: th.Tensor) -> th.Tensor:
        calls.append((tuple(frames.shape), frames.dtype, frames.device.type, th.is_grad_enabled()))
        return _time_encoder(frames)

    buffer.set_reward_latents(encode)
    samples = buffer.sample(256)
    # one batched call on (next frames, goal frames), on the buffer's device, without grad
    assert calls == [((512, *SHAPE), th.uint8, DEVICE, False)]
    assert samples.rewards.device.type == DEVICE and samples.observations["observation"].device.type == DEVICE
    assert samples.next_latents.shape == (256, 256) and samples.goal_latents.shape == (256, 256)
    assert th.equal(samples.next_latents, _time_encoder(samples.next_observations["observation"]))
    assert th.equal(samples.goal_latents, _time_encoder(samples.observations["desired_goal"]))
    _, next_t, _ = _decode(samples.next_observations["observation"])
    _, goal_t, _ = _decode(samples.observations["desired_goal"])
    expected = (next_t == goal_t).astype(np.float32) - 1.0
    np.testing.assert_array_equal(samples.rewards.cpu().numpy().ravel(), expected)
    # the time encoder is a perfect reward here: it agrees with the true-state success
    stats = samples.reward_stats.as_dict()
    assert stats["encoder_reward_mean"] == pytest.approx(expected.mean())
    assert stats["reward_true_success_rate"] == pytest.approx((expected == 0).mean())
    assert stats["reward_correlation"] == pytest.approx(1.0)
    assert stats["reward_precision"] == 1.0 and stats["reward_recall"] == 1.0
    # a constant encoder: identical latents, every goal "reached"; agreement degrades, never nan
    buffer.set_reward_latents(lambda frames: th.ones(len(frames), 4))
    samples = buffer.sample(64)
    assert (samples.rewards == 0).all()
    assert samples.reward_stats.as_dict()["reward_precision"] < 1.0
    assert samples.reward_stats.as_dict()["reward_correlation"] == 0.0


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_sample_sends_uint8_frames_without_a_host_sync():
    buffer = _make_buffer(distance_threshold=0.5, device="cuda")
    CraftedFiller(buffer, 2).run(300)
    buffer.set_reward_latents(lambda frames: frames[:, 0, 0, :].float())
    buffer.sample(64)  # the first call allocates the pinned staging memory
    th.cuda.set_sync_debug_mode("error")  # any synchronizing CUDA call raises
    try:
        samples = buffer.sample(64)
    finally:
        th.cuda.set_sync_debug_mode("default")
    frames = [samples.observations["observation"], samples.observations["desired_goal"]]
    assert all(frame.is_cuda and frame.dtype == th.uint8 for frame in [*frames, samples.next_observations["observation"]])
    assert samples.actions.is_cuda and samples.dones.is_cuda and samples.rewards.is_cuda
    assert -1.0 <= samples.reward_stats.as_dict()["reward_mean"] <= 0.0  # read afterwards: the one sync


def test_oracle_reward():
    buffer = _make_buffer(reward_fn="oracle", distance_threshold=0.5)
    CraftedFiller(buffer, 2).run(300)
    samples = buffer.sample(400)  # no encoder needed
    assert samples.next_latents is None and samples.goal_latents is None
    _, next_t, _ = _decode(samples.next_observations["observation"])
    _, goal_t, goal_kind = _decode(samples.observations["desired_goal"])
    # true rule: 0 iff ||next_state - goal_state|| < threshold; states are the frame times
    goal_state = np.where(goal_kind == 1, GOAL_POS, goal_t)
    expected = (np.abs(next_t - goal_state) < 0.5).astype(np.float32) - 1.0
    assert (expected == 0).any() and (expected == -1).any()
    np.testing.assert_array_equal(samples.rewards.numpy().ravel(), expected)
    assert samples.reward_stats.as_dict()["reward_correlation"] == pytest.approx(1.0)
    assert "encoder_reward_mean" not in samples.reward_stats.as_dict()


def test_oracle_errors():
    with pytest.raises(ValueError, match="distance_threshold"):
        _make_buffer(reward_fn="oracle")
    frame = _frame(0, 0)[None]
    obs = {"observation": frame, "achieved_goal": frame, "desired_goal": frame}
    buffer = _make_buffer(n_envs=1, reward_fn="oracle", distance_threshold=0.5)
    buffer.add(obs, obs, np.zeros((1, 2)), np.zeros(1), np.ones(1), [{}])  # infos without states
    with pytest.raises(RuntimeError, match="true states"):
        buffer.sample(4)


def test_sample_errors():
    buffer = _make_buffer()
    with pytest.raises(RuntimeError, match="set_reward_latents"):
        buffer.sample(4)
    buffer.set_reward_latents(_time_encoder)
    with pytest.raises(RuntimeError, match="end of the first episode"):
        buffer.sample(4)
    with pytest.raises(ValueError, match="cosine_sparse"):
        _make_buffer(reward_fn="cosine")
    with pytest.raises(ValueError, match="goal selection strategy"):
        _make_buffer(goal_selection_strategy="past")
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        _make_buffer(optimize_memory_usage=True)


def test_memory_vs_sb3():
    shape, buffer_size, ep_len = (3, 64, 64), 5000, 50
    obs_space = _obs_space(shape)
    frame_nbytes = int(np.prod(shape))
    ratios = {}
    for length in (25, ep_len):
        buffer = EncoderHerReplayBuffer(buffer_size, obs_space, ACTION_SPACE, env=None, device="cpu")
        frames = [np.full((1, *shape), t, dtype=np.uint8) for t in range(length + 1)]
        for step in range(int(1.5 * buffer_size)):  # wrap once
            t = step % length
            obs = {"observation": frames[t], "achieved_goal": frames[t], "desired_goal": frames[0]}
            next_obs = {"observation": frames[t + 1], "achieved_goal": frames[t + 1], "desired_goal": frames[0]}
            buffer.add(obs, next_obs, np.zeros((1, 2)), np.zeros(1), np.array([t == length - 1]), [{}])
        ratios[length] = buffer.bytes_per_transition / frame_nbytes
        assert ratios[length] <= 1.1
    # SB3's HerReplayBuffer (np.zeros is lazy: nothing is touched here)
    sb3 = HerReplayBuffer(buffer_size, obs_space, ACTION_SPACE, env=None, device="cpu")
    arrays = [*sb3.observations.values(), *sb3.next_observations.values(), sb3.actions, sb3.rewards, sb3.dones]
    arrays += [sb3.timeouts, sb3.ep_start, sb3.ep_length, sb3.infos]
    sb3_per_transition = sum(arr.nbytes for arr in arrays) / buffer_size
    ours = ratios[ep_len] * frame_nbytes
    assert sb3_per_transition / ours > 5.5
    print(
        f"\nbytes/transition (3x64x64): ours {ours:.0f} ({ratios[ep_len]:.3f} frames, {ratios[25]:.3f} for 25-step "
        f"episodes), SB3 HerReplayBuffer {sb3_per_transition:.0f} ({sb3_per_transition / frame_nbytes:.2f} frames), "
        f"SB3/ours = {sb3_per_transition / ours:.2f}"
    )


@pytest.mark.parametrize("buffer_size", [120, 400])  # the ring wraps / is still filling
def test_pickle_round_trip(tmp_path, buffer_size):
    buffer = _make_buffer(buffer_size=buffer_size, distance_threshold=0.5)
    filler = CraftedFiller(buffer, 2).run(150)
    buffer.set_reward_latents(_time_encoder)
    np.random.seed(3)
    before = buffer.sample(64)
    path = os.path.join(tmp_path, "buffer.pkl")
    save_to_pkl(path, buffer)
    assert buffer.labeller.reward_latents is not None  # pickling did not detach it from the live buffer
    assert buffer.full == (buffer_size == 120)
    if not buffer.full:  # only the written part of the ring is saved
        assert all(len(buffer.__getstate__()[name]) == buffer.pos for name in ("frames", "actions", "next_states"))
    loaded = load_from_pkl(path)
    assert loaded.labeller.reward_latents is None and loaded.env is None
    for name in EncoderHerReplayBuffer._RING_ARRAYS:
        if getattr(buffer, name) is not None:
            assert getattr(loaded, name).shape == getattr(buffer, name).shape, name
            np.testing.assert_array_equal(getattr(loaded, name), getattr(buffer, name))
    np.testing.assert_array_equal(loaded.ep_length, buffer.ep_length)
    np.testing.assert_array_equal(loaded.goal_frames, buffer.goal_frames)
    with pytest.raises(RuntimeError, match="set_reward_latents"):
        loaded.sample(8)
    loaded.set_reward_latents(_time_encoder)
    np.random.seed(3)
    after = loaded.sample(64)
    for key in IMAGE_KEYS:
        assert th.equal(before.observations[key], after.observations[key])
        assert th.equal(before.next_observations[key], after.next_observations[key])
    assert th.equal(before.rewards, after.rewards)
    # the loaded buffer keeps filling correctly
    filler.buffer = loaded
    filler.run(100)
    _check_batch(loaded.sample(200), filler, 40, "future")


@pytest.mark.parametrize(
    "space, match",
    [
        (spaces.Box(0, 255, SHAPE, np.uint8), "Dict"),
        (spaces.Dict({"observation": spaces.Box(0, 255, SHAPE, np.uint8)}), "keys"),
        (
            spaces.Dict({**_obs_space().spaces, "desired_goal": spaces.Box(0, 255, (1, 8, 8), np.uint8)}),
            "same shape",
        ),
        (spaces.Dict({key: spaces.Box(-1, 1, (4,), np.float32) for key in IMAGE_KEYS}), "image Box"),
        (_obs_space((64, 64, 3)), "channel-first"),
    ],
)
def test_observation_space_errors(space, match):
    with pytest.raises(ValueError, match=match):
        EncoderHerReplayBuffer(10, space, ACTION_SPACE, env=None)


def test_add_errors_and_truncation():
    buffer = _make_buffer(n_envs=1)
    a, b, goal = _frame(0, 0), _frame(0, 1), _frame(0, 0, kind=1)

    def add(obs_frame, next_frame, goal_frame=goal, achieved=None, done=False):
        obs = {"observation": obs_frame[None], "achieved_goal": (obs_frame if achieved is None else achieved)[None]}
        next_obs = {"observation": next_frame[None], "achieved_goal": next_frame[None], "desired_goal": goal_frame[None]}
        buffer.add({**obs, "desired_goal": goal_frame[None]}, next_obs, np.zeros((1, 2)), np.zeros(1), np.array([done]), [{}])

    with pytest.raises(ValueError, match="achieved_goal"):
        add(a, b, achieved=b)
    add(a, b)
    with pytest.raises(ValueError, match="desired_goal changed"):
        add(b, a, goal_frame=_frame(1, 0, kind=1))
    # an obs that does not continue the last next_obs: an unannounced reset -> the episode is truncated
    with pytest.warns(UserWarning, match="truncating"):
        add(_frame(5, 0), _frame(5, 1))
    assert buffer.ep_length[0, 0] == 1 and buffer.dones[0, 0] == 1 and buffer.timeouts[0, 0] == 1
    # episodes must be shorter than the ring
    with pytest.raises(ValueError, match="shorter"):
        for t in range(1, 200):
            add(_frame(5, t), _frame(5, t + 1))


def test_truncate_last_trajectory():
    buffer = _make_buffer(reward_fn="oracle", distance_threshold=0.5)
    filler = CraftedFiller(buffer, 2, lengths=[20]).run(10)
    with pytest.raises(RuntimeError, match="end of the first episode"):
        buffer.sample(8)
    with pytest.warns(UserWarning, match="truncated"):
        buffer.truncate_last_trajectory()
    samples = buffer.sample(64)
    _, t, _ = _decode(samples.observations["observation"])
    _, next_t, _ = _decode(samples.next_observations["observation"])
    assert (next_t == t + 1).all() and t.max() == 9
    assert filler.next_ep == 2


def _fill_from_vec_env(buffer: EncoderHerReplayBuffer, vec_env: DummyVecEnv, n_steps: int) -> int:
    """Step with random actions and store transitions as SB3's off-policy algorithms do."""
    obs = vec_env.reset()
    n_done = 0
    for _ in range(n_steps):
        action = np.stack([vec_env.action_space.sample() for _ in range(vec_env.num_envs)])
        new_obs, reward, done, infos = vec_env.step(action)
        next_obs = copy.deepcopy(new_obs)
        for env_idx in np.flatnonzero(done):
            for key in next_obs:
                next_obs[key][env_idx] = infos[env_idx]["terminal_observation"][key]
        buffer.add(obs, next_obs, action, reward, done, infos)
        obs = new_obs
        n_done += int(done.sum())
    return n_done


def test_bit_flipping_env():
    vec_env = DummyVecEnv([lambda: BitFlippingEnv(n_bits=8, continuous=True, image_obs_space=True)] * 2)
    vec_env.seed(0)
    vec_env.action_space.seed(0)
    buffer = EncoderHerReplayBuffer(
        400, vec_env.observation_space, vec_env.action_space, vec_env, device="cpu", n_envs=2, reward_fn="cosine_dense"
    )

    def env_method(*args, **kwargs):
        raise AssertionError("compute_reward must not be called for encoder rewards")

    vec_env.env_method = env_method  # type: ignore[method-assign]
    assert _fill_from_vec_env(buffer, vec_env, 500) > 10
    lengths = buffer.ep_length[buffer.ep_length > 0]
    assert lengths.min() < 8 or lengths.max() == 8  # variable lengths (early success) or all time limits
    projection = th.randn(36 * 36, 16, generator=th.Generator().manual_seed(0))
    buffer.set_reward_latents(lambda frames: frames.flatten(1).float() @ projection)
    samples = buffer.sample(128)
    for key in IMAGE_KEYS:
        assert samples.observations[key].shape == (128, 1, 36, 36) and samples.observations[key].dtype == th.uint8
        assert samples.next_observations[key].shape == (128, 1, 36, 36)
    assert samples.actions.shape == (128, 8) and samples.dones.shape == (128, 1)
    assert samples.rewards.shape == (128, 1) and samples.rewards.min() >= -1 and samples.rewards.max() <= 0
    assert samples.next_latents.shape == (128, 16) and samples.goal_latents.shape == (128, 16)
    assert "reward_precision" not in samples.reward_stats.as_dict()  # BitFlippingEnv infos carry no state


def test_bit_flipping_env_reward():
    vec_env = DummyVecEnv([lambda: BitFlippingEnv(n_bits=8, continuous=True, image_obs_space=True)])
    vec_env.seed(1)
    buffer = EncoderHerReplayBuffer(300, vec_env.observation_space, vec_env.action_space, vec_env, reward_fn="env")
    _fill_from_vec_env(buffer, vec_env, 300)
    samples = buffer.sample(100)  # no encoder needed
    expected = vec_env.env_method(
        "compute_reward",
        samples.next_observations["achieved_goal"].numpy(),
        samples.observations["desired_goal"].numpy(),
        None,
        indices=[0],
    )[0]
    np.testing.assert_array_equal(samples.rewards.numpy().ravel(), expected)
    assert (samples.rewards == 0).any() and (samples.rewards == -1).any()


def test_labeller_is_the_one_reward_source():
    buffer = _make_buffer(distance_threshold=0.5)
    CraftedFiller(buffer, 2).run(300)
    assert isinstance(buffer.labeller, LatentRewardLabeller) and buffer.uses_encoder
    buffer.set_reward_latents(_time_encoder)
    assert buffer.labeller.reward_latents is _time_encoder
    samples = buffer.sample(64)
    # the statistics travel with the samples they describe
    assert samples.reward_stats.rewards is samples.rewards
    assert samples.reward_stats.as_dict()["reward_mean"] == pytest.approx(samples.rewards.mean().item())

    class HalfLabeller(RewardLabeller):
        def rewards(self, batch, buffer, env):
            return th.full((len(batch.batch_indices), 1), -0.5), None, None

    custom = _make_buffer(reward_fn=HalfLabeller())
    CraftedFiller(custom, 2).run(100)
    samples = custom.sample(16)  # no encoder needed
    assert (samples.rewards == -0.5).all() and samples.reward_stats.as_dict()["reward_mean"] == -0.5
    with pytest.raises(ValueError, match="does not use a reward encoder"):
        custom.set_reward_latents(_time_encoder)
    with pytest.raises(ValueError, match="reward_eps"):
        _make_buffer(reward_fn=HalfLabeller(), reward_eps=0.9)


def test_buffer_pickled_before_labellers_loads(tmp_path):
    buffer = _make_buffer(distance_threshold=0.5, reward_fn="cosine_sparse", reward_eps=0.9)
    CraftedFiller(buffer, 2).run(150)
    state = buffer.__getstate__()
    # the attributes such a file has in place of the labeller
    del state["labeller"]
    state.update(encode_fn=None, _last_rewards=None, decision_threshold=-0.5, _latent_reward=None)
    old = EncoderHerReplayBuffer.__new__(EncoderHerReplayBuffer)
    old.__setstate__(state)
    upgrade_replay_buffer(old)  # as ContrastiveTD3.load_replay_buffer does
    assert isinstance(old.labeller, LatentRewardLabeller) and old.labeller.reward_fn.keywords == {"eps": 0.9}
    old.set_reward_latents(_time_encoder)
    assert old.sample(8).rewards.shape == (8, 1)


def test_goal_mix_fractions_and_random_goals_in_sampled_batches():
    np.random.seed(0)
    buffer = _make_buffer(
        buffer_size=4000, reward_fn="oracle", distance_threshold=0.5, goal_mix=dict(current=0.2, future=0.5, random=0.3)
    )
    CraftedFiller(buffer, 2, lengths=[12]).run(1900)
    n_episodes = 2 * 1900 // 12
    counts = {"current": 0, "future": 0, "other": 0}
    expected_current, expected_future, n_relabelled = 0.0, 0.0, 0
    for _ in range(30):
        samples = buffer.sample(400)
        n_real = 400 - int(buffer.her_ratio * 400)
        ep, t, _ = _decode(samples.observations["observation"])
        goal_ep, goal_t, goal_kind = _decode(samples.observations["desired_goal"])
        ep, t, goal_ep, goal_t = ep[n_real:], t[n_real:], goal_ep[n_real:], goal_t[n_real:]
        assert (goal_kind[n_real:] == 0).all()  # every relabelled goal is a frame the agent reached
        counts["current"] += int(((goal_ep == ep) & (goal_t == t + 1)).sum())
        counts["future"] += int(((goal_ep == ep) & (goal_t > t + 1)).sum())
        counts["other"] += int((goal_ep != ep).sum())
        # A future goal is the next frame itself with probability 1 / (12 - t), a random one in the same episode
        # rarely.
        expected_current += float((0.2 + 0.5 / (12 - t) + 0.3 / n_episodes / 12).sum())
        expected_future += float((0.5 * (1 - 1 / (12 - t)) + 0.3 / n_episodes * (10 - t) / 12).sum())
        n_relabelled += len(ep)
        # The oracle scores the goal's own true state: 0 exactly where the next state (its time) is the goal's.
        rewards = samples.rewards.numpy().ravel()[n_real:]
        np.testing.assert_array_equal(rewards, -(goal_t != t + 1).astype(np.float32))
    assert counts["current"] / n_relabelled == pytest.approx(expected_current / n_relabelled, abs=0.015)
    assert counts["other"] / n_relabelled == pytest.approx(0.3 * (1 - 1 / n_episodes), abs=0.015)
    assert counts["future"] / n_relabelled == pytest.approx(expected_future / n_relabelled, abs=0.015)


@pytest.mark.parametrize("reward_fn", ["oracle", "cosine_sparse"])
def test_n_step_targets_against_a_hand_computation(reward_fn):
    np.random.seed(1)
    gamma, n = 0.9, 3
    kwargs = dict(distance_threshold=0.5) if reward_fn == "oracle" else {}
    buffer = _make_buffer(buffer_size=400, reward_fn=reward_fn, n_steps=n, gamma=gamma, **kwargs)
    if reward_fn != "oracle":
        buffer.set_reward_latents(_time_encoder)
    filler = CraftedFiller(buffer, 2).run(150)
    samples = buffer.sample(256)
    n_real = 256 - int(buffer.her_ratio * 256)
    ep, t, _ = _decode(samples.observations["observation"])
    next_ep, next_t, _ = _decode(samples.next_observations["observation"])
    _, goal_t, goal_kind = _decode(samples.observations["desired_goal"])
    lengths = np.array([filler.ep_lengths[e] for e in ep])
    steps = np.minimum(n, lengths - t)
    # the goal frame's "time" is the goal position: GOAL_POS for the episodes' own goals, the frame's time otherwise
    goal_time = np.where(goal_kind == 1, GOAL_POS, goal_t)
    expected = [sum(gamma**k * -float(t[i] + 1 + k != goal_time[i]) for k in range(steps[i])) for i in range(256)]
    np.testing.assert_allclose(samples.rewards.numpy().ravel(), expected, atol=1e-6)
    np.testing.assert_allclose(samples.discounts.numpy().ravel(), gamma**steps, rtol=1e-6)
    assert (next_ep == ep).all() and (next_t == t + steps).all()
    truncated = np.array([filler.ep_truncated[e] for e in ep])
    np.testing.assert_array_equal(samples.dones.numpy().ravel(), ((t + steps == lengths) & ~truncated).astype(np.float32))
    assert (goal_kind[:n_real] == 1).all()
    if reward_fn != "oracle":  # the critic's target reuses the latents of the window's last next frame
        np.testing.assert_array_equal(samples.next_latents.argmax(dim=1).numpy(), next_t)
    # the statistics describe the first step of each window
    assert samples.reward_stats.rewards.shape == (256, 1)


def test_one_step_buffer_returns_no_discounts():
    buffer = _make_buffer(reward_fn="oracle", distance_threshold=0.5)
    CraftedFiller(buffer, 2).run(60)
    assert buffer.sample(16).discounts is None
    with pytest.raises(ValueError, match="n_steps"):
        _make_buffer(n_steps=0)
    with pytest.raises(ValueError, match="goal_mix replaces"):
        _make_buffer(goal_mix=dict(random=1.0), goal_selection_strategy="final")
