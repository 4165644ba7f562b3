"""ContrastiveTD3: runs, gradient routing, EMA, errors, determinism."""

import copy
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import polyak_update

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3, EncoderHerReplayBuffer
from sb3_pixgoal.common.updates import foreach_polyak_update
from sb3_pixgoal.contrastive_td3.arguments import ENCODER_GRADIENTS
from sb3_pixgoal.her.rewards import cosine_dense
from sb3_pixgoal.zoo.config import merge_kwargs


def bitflip_env() -> BitFlippingEnv:
    return BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)


def make_model(env, policy_kwargs, encoder=None, **kwargs) -> ContrastiveTD3:
    """:param encoder: Encoder options, on top of ``policy_kwargs["features_extractor_kwargs"]``."""
    # One update per agent step (the default is one per 2), so that a few steps give many updates.
    defaults = dict(buffer_size=500, learning_starts=20, batch_size=16, train_freq=1, seed=0, device="cpu")
    defaults.update(kwargs)
    policy_kwargs = merge_kwargs(policy_kwargs, dict(features_extractor_kwargs=encoder or {}))
    return ContrastiveTD3("MultiInputPolicy", env, policy_kwargs=policy_kwargs, **defaults)


def make_cnn_model(policy_kwargs, encoder=None, **kwargs) -> ContrastiveTD3:
    """CnnPolicy on a plain image env with an env reward (the paper's CURL baseline setting)."""
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=3, discrete=False, channel_first=True)
    defaults = dict(buffer_size=200, learning_starts=10, batch_size=8, seed=0, device="cpu")
    policy_kwargs = merge_kwargs(policy_kwargs, dict(features_extractor_kwargs=encoder or {}))
    return ContrastiveTD3("CnnPolicy", env, policy_kwargs=policy_kwargs, **{**defaults, **kwargs})


def test_learn_bitflipping_defaults_to_encoder_buffer(tiny_policy_kwargs):
    model = make_model(bitflip_env(), tiny_policy_kwargs)
    assert isinstance(model.replay_buffer, EncoderHerReplayBuffer)
    model.learn(60)
    assert model._n_updates > 0
    # The defaults: the critic loss alone trains the encoder, and the reward is cosine_sqrt_dense.
    assert "train/critic_loss" in model.logger.name_to_value and "train/contrastive_loss" not in model.logger.name_to_value
    assert model.encoder_gradients == "critic" and model.replay_buffer.reward_fn == "cosine_sqrt_dense"
    assert -1.0 <= model.logger.name_to_value["train/encoder_reward_mean"] <= 0.0


def capture_critic_batches(model: ContrastiveTD3) -> list[Any]:
    """
    :return: The batches whose rewards the critic's TD targets use, appended as ``train()`` runs, each with the reward
        encoder's latents of its (next frame, goal frame) at that update (None for batches without goal frames).
    """
    batches: list[Any] = []
    critic_target = model._critic_target

    def spy(data):
        latents = None
        if isinstance(data.observations, dict) and hasattr(model.policy, "reward_latents"):
            frames = (data.next_observations["observation"], data.observations["desired_goal"])
            latents = tuple(model.policy.reward_latents(frame) for frame in frames)
        batches.append((data, latents))
        return critic_target(data)

    model._critic_target = spy  # type: ignore[method-assign]
    return batches


@pytest.mark.parametrize("env_id", ["PixelGoalReacher-v0", "PixelGoalPointMass-v0", "PixelGoalFetchReach-v0"])
def test_learn_pixel_goal_envs(env_id, tiny_policy_kwargs):
    env = gym.make(env_id, image_size=36, episode_length=5)
    model = make_model(env, tiny_policy_kwargs, learning_starts=10, replay_buffer_kwargs=dict(reward_fn="cosine_dense"))
    batches = capture_critic_batches(model)
    model.learn(16)
    assert len(batches) == model._n_updates > 0
    # The critic learns from cosine_dense of the reward encoder's latents of (next frame, goal frame).
    for data, (next_latents, goal_latents) in batches:
        th.testing.assert_close(data.rewards.ravel(), cosine_dense(next_latents, goal_latents))
    data = batches[-1][0]
    assert model.logger.name_to_value["train/reward_mean"] == pytest.approx(data.rewards.mean().item())


def test_learn_stock_her_buffer(tiny_policy_kwargs):
    model = make_model(bitflip_env(), tiny_policy_kwargs, replay_buffer_class=HerReplayBuffer)
    batches = capture_critic_batches(model)
    model.learn(40)
    assert len(batches) == model._n_updates > 0
    # SB3's buffer labels with the env's compute_reward, which the critic then learns from.
    data = batches[-1][0]
    expected = model.get_env().env_method(
        "compute_reward",
        data.next_observations["achieved_goal"].numpy(),
        data.observations["desired_goal"].numpy(),
        None,
        indices=[0],
    )[0]
    np.testing.assert_array_equal(data.rewards.numpy().ravel(), expected)
    assert set(np.unique(expected)) <= {-1.0, 0.0}


class _StepReward(gym.Wrapper):
    """Rewards each step with minus a tenth of its index in the episode: a reward the critic can be checked against."""

    def reset(self, **kwargs):
        self.t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        self.t += 1
        return obs, -0.1 * self.t, terminated, truncated, info


def test_cnn_policy_env_reward(tiny_policy_kwargs):
    env = _StepReward(FakeImageEnv(screen_height=36, screen_width=36, n_channels=3, discrete=False, channel_first=True))
    model = ContrastiveTD3(
        "CnnPolicy", env, policy_kwargs=tiny_policy_kwargs, buffer_size=200, learning_starts=10, batch_size=8, seed=0
    )
    assert type(model.replay_buffer).__name__ == "ReplayBuffer"  # no goals: SB3's buffer, the env's reward
    batches = capture_critic_batches(model)
    model.learn(20)
    assert len(batches) == model._n_updates > 0
    stored = model.replay_buffer.rewards[: model.replay_buffer.size()].ravel()
    for data, _ in batches:
        rewards = data.rewards.numpy().ravel()
        assert np.isin(rewards, stored).all() and (rewards < 0).all()


def test_n_envs(tiny_policy_kwargs):
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(bitflip_env, n_envs=2)
    model = make_model(env, tiny_policy_kwargs)
    batches = capture_critic_batches(model)
    model.learn(60)
    buffer = model.replay_buffer
    assert buffer.n_envs == 2 and model._n_updates > 0
    # Both envs' episodes are stored, each in its own column, and the batches draw from both.
    assert (buffer.ep_length[:, 0] > 0).any() and (buffer.ep_length[:, 1] > 0).any()
    columns = [buffer.frames[: buffer.pos, env_idx].reshape(buffer.pos, -1) for env_idx in range(2)]
    sampled = th.cat([data.observations["observation"] for data, _ in batches]).flatten(1).numpy()
    in_column = [(sampled[:, None] == column[None]).all(-1).any(-1) for column in columns]
    assert (in_column[0] | in_column[1]).all()
    assert (in_column[0] & ~in_column[1]).any() and (in_column[1] & ~in_column[0]).any()


def _grad_calls(model: ContrastiveTD3) -> list[int]:
    calls: list[int] = []
    conv = model.policy.encoder.pixel_encoder.convs[0].weight
    conv.register_hook(lambda grad: calls.append(1) or grad)
    return calls


@pytest.mark.parametrize("encoder_gradients", ENCODER_GRADIENTS)
def test_gradient_routing(encoder_gradients, tiny_policy_kwargs):
    model = make_model(bitflip_env(), tiny_policy_kwargs, policy_delay=1, encoder_gradients=encoder_gradients)
    model.learn(30)  # fill the buffer past one episode
    policy = model.policy
    encoder_ids = {id(p) for p in policy.encoder.parameters()}
    # No optimizer but the encoder's may step the encoder; the actor/critic optimizers hold their heads only.
    for optimizer in (policy.actor.optimizer, policy.critic.optimizer, policy.curl_head.optimizer):
        assert not encoder_ids & {id(p) for group in optimizer.param_groups for p in group["params"]}

    w_before = policy.curl_head.W.detach().clone()
    q_before = [p.detach().clone() for q in policy.critic.q_networks for p in q.parameters()]
    mu_before = [p.detach().clone() for p in policy.actor.mu.parameters()]
    calls = _grad_calls(model)
    model.train(gradient_steps=1, batch_size=16)

    # One backward pass reaches the encoder: critic (+contrastive) together; the actor's latents are detached.
    assert len(calls) == 1
    assert (not th.equal(w_before, policy.curl_head.W)) == ("contrastive" in encoder_gradients)
    assert all(
        not th.equal(a, b)
        for a, b in zip(q_before, (p for q in policy.critic.q_networks for p in q.parameters()), strict=True)
    )
    assert any(not th.equal(a, b) for a, b in zip(mu_before, policy.actor.mu.parameters(), strict=True))


def test_contrastive_loss_reaches_encoder(tiny_policy_kwargs):
    """The same update with and without the contrastive term moves the encoder differently."""
    deltas = []
    for encoder_gradients in ("critic", "critic+contrastive"):
        model = make_model(bitflip_env(), tiny_policy_kwargs, encoder_gradients=encoder_gradients)
        model.learn(30)
        th.manual_seed(1)
        np.random.seed(1)
        before = [p.detach().clone() for p in model.policy.encoder.parameters()]
        model.train(gradient_steps=1, batch_size=16)
        deltas.append(th.cat([(p - b).flatten() for p, b in zip(model.policy.encoder.parameters(), before, strict=True)]))
    assert not th.allclose(deltas[0], deltas[1])


def test_encoder_ema_moves_by_encoder_tau(tiny_policy_kwargs):
    model = make_model(bitflip_env(), tiny_policy_kwargs, encoder_tau=0.2)
    model.learn(30)
    target_before = [p.detach().clone() for p in model.policy.encoder_target.parameters()]
    model.train(gradient_steps=1, batch_size=16)
    for target_old, online, target in zip(
        target_before, model.policy.encoder.parameters(), model.policy.encoder_target.parameters(), strict=False
    ):
        assert th.allclose(target, 0.8 * target_old + 0.2 * online.detach(), atol=1e-6)
    assert all(not p.requires_grad for p in model.policy.encoder_target.parameters())


def _loss_trace(policy_kwargs) -> list[tuple[str, float]]:
    model = make_model(bitflip_env(), policy_kwargs, seed=3)
    model.set_logger(configure(None, []))
    trace: list[tuple[str, float]] = []
    record = model.logger.record

    def spy(key, value, exclude=None):
        if key in ("train/critic_loss", "train/actor_loss", "train/contrastive_loss"):
            trace.append((key, value))
        record(key, value, exclude)

    model.logger.record = spy
    model.learn(40)
    return trace


def test_determinism_same_seed(tiny_policy_kwargs):
    first, second = _loss_trace(tiny_policy_kwargs), _loss_trace(tiny_policy_kwargs)
    assert len(first) >= 30
    assert first == second


def _trained_state(policy_kwargs, seed: int = 5, **kwargs) -> list[th.Tensor]:
    model = make_model(bitflip_env(), policy_kwargs, seed=seed, **kwargs)
    model.learn(60)
    optimizers = [model.actor.optimizer, model.critic.optimizer, model.policy.encoder.optimizer]
    optimizers.append(model.policy.curl_head.optimizer)
    moments = [value for o in optimizers for state in o.state.values() for value in state.values()]
    return [*model.policy.state_dict().values(), *moments]


@pytest.mark.parametrize("kwargs", [{}, dict(encoder=dict(shared_translation=True), encoder_gradients="critic+contrastive")])
def test_same_seed_gives_bitwise_identical_weights(tiny_policy_kwargs, kwargs):
    """CPU float32 training is bitwise reproducible: weights, EMA targets and Adam moments after 40 updates."""
    first, second = _trained_state(tiny_policy_kwargs, **kwargs), _trained_state(tiny_policy_kwargs, **kwargs)
    assert len(first) == len(second) > 50
    assert all(th.equal(a, b) for a, b in zip(first, second, strict=True))
    other_seed = _trained_state(tiny_policy_kwargs, seed=6, **kwargs)
    assert not all(th.equal(a, b) for a, b in zip(first, other_seed, strict=True))


def test_foreach_polyak_update_is_bitwise_sb3s():
    generator = th.Generator().manual_seed(0)
    params = [th.randn(shape, generator=generator) for shape in [(50, 1568), (50,), (3, 3), ()]]
    targets = [th.randn(p.shape, generator=generator) for p in params]
    expected = [t.clone() for t in targets]
    polyak_update(params, expected, 0.05)
    foreach_polyak_update(params, targets, 0.05)
    assert all(th.equal(a, b) for a, b in zip(targets, expected, strict=True))
    with pytest.raises(ValueError, match="2 parameters for 1 targets"):
        foreach_polyak_update(params[:2], targets[:1], 0.05)


def test_optimizers_default_to_foreach(tiny_policy_kwargs):
    model = make_model(bitflip_env(), tiny_policy_kwargs)
    assert all(o.defaults["foreach"] is True for o in (model.actor.optimizer, model.policy.encoder.optimizer))
    kwargs = {**tiny_policy_kwargs, "optimizer_kwargs": dict(foreach=False)}
    assert make_model(bitflip_env(), kwargs).critic.optimizer.defaults["foreach"] is False


def test_non_finite_loss_raises_with_update_number(tiny_policy_kwargs):
    model = make_model(bitflip_env(), tiny_policy_kwargs)
    model.learn(30)
    with th.no_grad():
        model.policy.critic.q_networks[0][0].weight.fill_(float("nan"))
    # Checked once per train() call; the message names the first update whose loss was not finite.
    first = model._n_updates + 1
    with pytest.raises(FloatingPointError, match=rf"critic_loss became nan at update {first};"):
        model.train(gradient_steps=3, batch_size=16)


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_updates_sync_with_the_host_once_per_train_call(tiny_policy_kwargs):
    model = make_model(bitflip_env(), tiny_policy_kwargs, device="cuda")
    model.learn(40)
    assert model.policy.encoder.pixel_encoder.head[0].weight.is_cuda

    def syncs(gradient_steps: int) -> int:
        th.cuda.set_sync_debug_mode("warn")
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                model.train(gradient_steps=gradient_steps, batch_size=16)
        finally:
            th.cuda.set_sync_debug_mode("default")
        return sum("synchroniz" in str(warning.message) for warning in caught)

    syncs(2)  # warm-up: first-call allocations
    assert syncs(2) == syncs(8)  # the logging at the end of the call, not once per update
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])


class _SpaceEnv(gym.Env):
    def __init__(self, observation_space: spaces.Space) -> None:
        self.observation_space = observation_space
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def _image(shape=(3, 36, 36)) -> spaces.Box:
    return spaces.Box(0, 255, shape, np.uint8)


@pytest.mark.parametrize(
    ("observation_space", "match"),
    [
        (_image(), "Dict observation space"),
        (spaces.Dict(observation=_image(), desired_goal=_image()), "missing keys"),
        (spaces.Dict(observation=_image(), achieved_goal=_image(), desired_goal=_image((3, 40, 40))), "same shape"),
        (
            spaces.Dict(observation=_image((36, 36, 3)), achieved_goal=_image((36, 36, 3)), desired_goal=_image((36, 36, 3))),
            "channel-last",
        ),
        (spaces.Dict(observation=spaces.Box(-1, 1, (4,)), achieved_goal=_image(), desired_goal=_image()), "image Box"),
    ],
)
def test_bad_observation_spaces(observation_space, match):
    with pytest.raises(ValueError, match=match):
        ContrastiveTD3("MultiInputPolicy", _SpaceEnv(observation_space), buffer_size=100, device="cpu")


def test_bad_options():
    with pytest.raises(ValueError, match="encoder_gradients"):
        ContrastiveTD3("MultiInputPolicy", bitflip_env(), encoder_gradients="actor", device="cpu")
    with pytest.raises(ValueError, match="channel-last"):
        ContrastiveTD3("CnnPolicy", _SpaceEnv(_image((36, 36, 3))), buffer_size=100, device="cpu")
    with pytest.raises(ValueError, match="freeze_reward_encoder_at=0"):
        ContrastiveTD3("MultiInputPolicy", bitflip_env(), policy_kwargs=dict(freeze_reward_encoder_at=0), device="cpu")
    with pytest.raises(ValueError, match="pass only one of them"):
        both = dict(freeze_reward_encoder_at=5, reward_encoder="encoder.pt")
        ContrastiveTD3("MultiInputPolicy", bitflip_env(), policy_kwargs=both, device="cpu")


def test_bfloat16_precision_learns_with_float32_heads(tiny_policy_kwargs):
    model = make_model(bitflip_env(), tiny_policy_kwargs, encoder=dict(precision="bfloat16"))
    assert model.policy.encoder.pixel_encoder.conv_dtype == th.bfloat16
    conv_outputs = []
    conv = next(m for m in model.policy.encoder.pixel_encoder.modules() if isinstance(m, th.nn.Conv2d))
    conv.register_forward_hook(lambda module, inputs, output: conv_outputs.append(output.dtype))
    before = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    model.learn(40)
    assert model._n_updates > 0
    assert conv_outputs and set(conv_outputs) == {th.bfloat16}  # the convolutions ran in bfloat16
    assert all(p.dtype == th.float32 for p in model.policy.parameters())  # the weights stay float32
    # it learned: the encoder, the critic and the actor heads all moved
    moved = {name.split(".")[0] for name, p in model.policy.named_parameters() if not th.equal(p, before[name])}
    assert {"encoder", "critic", "actor"} <= moved, moved
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])


def train_once_on_seen_batch(model: ContrastiveTD3, edit: Callable[[Any], Any] = lambda data: data) -> tuple[Any, Any]:
    """
    One gradient step whose batch the test sees (after ``edit``, which may also check it).

    :return: The batch trained on, and a copy of the policy from before the step.
    """
    seen = []
    sample = model.replay_buffer.sample

    def spy(*args, **kwargs):
        seen.append(edit(sample(*args, **kwargs)))
        return seen[-1]

    model.replay_buffer.sample = spy
    before = copy.deepcopy(model.policy)
    model.train(gradient_steps=1, batch_size=8)
    return seen[0], before


def expected_critic_loss(policy: Any, data: Any, target: th.Tensor) -> float:
    """The summed MSE of every critic head of ``policy`` against ``target`` on unaugmented frames."""
    with th.no_grad():
        q_input = th.cat([policy.encoder(data.observations), data.actions], dim=1)
        return sum(float(((q_net(q_input) - target) ** 2).mean()) for q_net in policy.critic.q_networks)


def test_n_step_returns_use_the_buffer_discounts(tiny_policy_kwargs):
    """With rewards 0 and the buffer's discounts forced to 0 the TD target is 0: the loss is then mean(Q^2)."""
    model = make_cnn_model(tiny_policy_kwargs, encoder=dict(augmentation_pad=0), n_steps=3)
    model.learn(20)

    def zero_target(data):
        assert data.discounts is not None and th.any(data.discounts < model.gamma)  # gamma ** k, k up to 3
        return data._replace(rewards=th.zeros_like(data.rewards), discounts=th.zeros_like(data.discounts))

    data, before = train_once_on_seen_batch(model, zero_target)
    expected = expected_critic_loss(before, data, th.zeros_like(data.rewards))
    assert model.logger.name_to_value["train/critic_loss"] == pytest.approx(expected, rel=1e-5)


def test_target_takes_the_minimum_over_all_critics(tiny_policy_kwargs):
    """n_critics=3: every head regresses on r + gamma * min of the three target heads (no smoothing noise here)."""
    model = make_cnn_model({**tiny_policy_kwargs, "n_critics": 3}, encoder=dict(augmentation_pad=0), target_policy_noise=0.0)
    model.learn(20)
    assert len(model.critic.q_networks) == len(model.critic_target.q_networks) == 3
    with th.no_grad():  # make the third target head the lowest, so a twin minimum would give another target
        model.critic_target.q_networks[2][-1].bias.sub_(1.0)
    data, before = train_once_on_seen_batch(model)
    with th.no_grad():
        next_features = before.encoder_target(data.next_observations)
        next_input = th.cat([next_features, before.actor_target.mu(next_features)], dim=1)
        next_q = th.cat([q_net(next_input) for q_net in before.critic_target.q_networks], dim=1)
        assert not th.allclose(next_q.min(dim=1).values, next_q[:, :2].min(dim=1).values)  # the third head counts
        target = data.rewards + (1 - data.dones) * model.gamma * next_q.min(dim=1, keepdim=True).values
    expected = expected_critic_loss(before, data, target)
    assert model.logger.name_to_value["train/critic_loss"] == pytest.approx(expected, rel=1e-5)


def test_normalize_images_must_stay_on(tiny_policy_kwargs):
    with pytest.raises(ValueError, match="normalize_images"):
        make_model(bitflip_env(), {**tiny_policy_kwargs, "normalize_images": False})


def test_shared_translation_reaches_the_extractor(tiny_policy_kwargs, tmp_path):
    model = make_model(bitflip_env(), tiny_policy_kwargs, encoder=dict(shared_translation=True))
    model.learn(40)
    assert model.policy.encoder.shared_translation and model._n_updates > 0
    model.save(tmp_path / "model")
    assert ContrastiveTD3.load(tmp_path / "model", device="cpu").policy.encoder.shared_translation


def test_predict_with_target_actor(tiny_policy_kwargs, tmp_path):
    model = make_model(bitflip_env(), {**tiny_policy_kwargs, "predict_with_target_actor": True})
    model.learn(60)
    policy = model.policy
    obs = model.env.reset()
    obs_tensor, _ = policy.obs_to_tensor(obs)
    with th.no_grad():
        online, target = policy.actor(obs_tensor).numpy(), policy.actor_target(obs_tensor).numpy()
    assert not np.allclose(online, target)  # after 40 updates the Polyak average lags the online actor
    # predict rescales [-1, 1] to the action space, which is [-1, 1] here
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], target, atol=1e-6)
    policy.predict_with_target_actor = False
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], online, atol=1e-6)
    policy.predict_with_target_actor = True
    model.save(tmp_path / "model")
    assert ContrastiveTD3.load(tmp_path / "model", device="cpu").policy.predict_with_target_actor
    assert not make_model(bitflip_env(), tiny_policy_kwargs).policy.predict_with_target_actor
