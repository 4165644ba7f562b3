"""Save/load round trips of ContrastiveTD3, its replay buffer and a pretrained or frozen reward encoder."""

import copy

import numpy as np
import torch as th
from stable_baselines3.common.envs import BitFlippingEnv

from sb3_pixgoal import ContrastiveTD3, EncoderHerReplayBuffer
from sb3_pixgoal.common.encoders import load_pixel_encoder


def bitflip_env() -> BitFlippingEnv:
    return BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)


def make_model(policy_kwargs, **kwargs) -> ContrastiveTD3:
    return ContrastiveTD3(
        "MultiInputPolicy",
        bitflip_env(),
        buffer_size=500,
        learning_starts=20,
        batch_size=16,
        policy_kwargs=policy_kwargs,
        seed=0,
        device="cpu",
        **kwargs,
    )


def _same_weights(a: th.nn.Module, b: th.nn.Module) -> bool:
    return all(th.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True))


def _observations(n: int = 8) -> dict[str, np.ndarray]:
    env = bitflip_env()
    samples = [env.observation_space.sample() for _ in range(n)]
    return {key: np.stack([s[key] for s in samples]) for key in samples[0]}


def test_save_load_same_actions_and_continue(tmp_path, tiny_policy_kwargs):
    model = make_model(tiny_policy_kwargs, encoder_tau=0.1, pre_tanh_coef=0.5)
    model.learn(50)
    obs = _observations()
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")

    loaded = ContrastiveTD3.load(tmp_path / "model.zip", env=bitflip_env(), device="cpu")
    assert np.array_equal(actions, loaded.predict(obs, deterministic=True)[0])
    assert loaded.encoder_tau == 0.1 and loaded.pre_tanh_coef == 0.5
    assert _same_weights(model.policy, loaded.policy)
    # The optimizers come back too, and the shared encoder is still one module.
    assert loaded.policy.actor.features_extractor is loaded.policy.encoder
    assert loaded.policy.critic.features_extractor is loaded.policy.encoder
    loaded.learning_starts = loaded.num_timesteps + 10  # the replay buffer is not saved with the model
    loaded.learn(30, reset_num_timesteps=False)
    assert loaded._n_updates > model._n_updates


def test_replay_buffer_save_load_reattaches_reward(tmp_path, tiny_policy_kwargs):
    model = make_model(tiny_policy_kwargs)
    model.learn(40)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    model.save(tmp_path / "model.zip")

    loaded = ContrastiveTD3.load(tmp_path / "model.zip", env=bitflip_env(), device="cpu")
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert isinstance(loaded.replay_buffer, EncoderHerReplayBuffer)
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    samples = loaded.replay_buffer.sample(16)
    assert samples.rewards.shape == (16, 1)
    assert th.all((samples.rewards <= 0) & (samples.rewards >= -1))
    loaded.learn(20, reset_num_timesteps=False)


def test_pretrained_reward_encoder_is_frozen(tmp_path, tiny_policy_kwargs):
    donor = make_model(tiny_policy_kwargs)
    donor.learn(40)
    donor.save_encoder(str(tmp_path / "encoder.pt"))
    saved = load_pixel_encoder(str(tmp_path / "encoder.pt"))

    model = make_model({**tiny_policy_kwargs, "reward_encoder": str(tmp_path / "encoder.pt")})
    online_before = [p.detach().clone() for p in model.policy.encoder.parameters()]
    model.learn(60)
    assert model._n_updates > 0
    assert _same_weights(saved, model.policy.reward_encoder)
    # The actor/critic still train their own encoder (paper III.B).
    assert any(not th.equal(a, b) for a, b in zip(online_before, model.policy.encoder.parameters(), strict=True))

    model.save(tmp_path / "model.zip")
    loaded = ContrastiveTD3.load(tmp_path / "model.zip", env=bitflip_env(), device="cpu")
    assert _same_weights(saved, loaded.policy.reward_encoder)


def test_freeze_reward_encoder_at(tmp_path, tiny_policy_kwargs):
    probe = make_model(tiny_policy_kwargs)
    probe.learn(35)
    freeze_at = probe._n_updates  # the run below freezes at the very end of its first learn()
    assert freeze_at > 0

    model = make_model({**tiny_policy_kwargs, "freeze_reward_encoder_at": freeze_at})
    frames = th.as_tensor(_observations()["observation"])
    assert not model.policy.reward_encoder_frozen
    th.testing.assert_close(model.policy.reward_latents(frames), model.policy.encoder_target.pixel_encoder(frames))
    model.save(tmp_path / "online.zip")
    model.learn(35)
    assert model._n_updates == freeze_at and model.policy.reward_encoder_frozen
    # Up to the freeze it is the online run, update for update (the reward encoder's init draws no random numbers).
    assert _same_weights(model.policy.encoder, probe.policy.encoder)
    assert model.logger.name_to_value["train/reward_encoder_frozen"] == 1.0
    assert _same_weights(model.policy.reward_encoder, model.policy.encoder_target.pixel_encoder)
    frozen = copy.deepcopy(model.policy.reward_encoder)

    model.learn(20, reset_num_timesteps=False)
    assert model._n_updates > freeze_at
    # The EMA encoder moved on; the reward encoder did not, and it is the one that labels the rewards.
    assert _same_weights(model.policy.reward_encoder, frozen)
    assert not _same_weights(model.policy.encoder_target.pixel_encoder, frozen)
    th.testing.assert_close(model.policy.reward_latents(frames), frozen(frames))

    model.save(tmp_path / "frozen.zip")
    loaded = ContrastiveTD3.load(tmp_path / "frozen.zip", env=bitflip_env(), device="cpu")
    assert loaded.policy.reward_encoder_frozen and _same_weights(loaded.policy.reward_encoder, frozen)
    assert not ContrastiveTD3.load(tmp_path / "online.zip", device="cpu").policy.reward_encoder_frozen


def test_load_without_env_predicts(tmp_path, tiny_policy_kwargs):
    model = make_model(tiny_policy_kwargs)
    model.learn(30)
    model.save(tmp_path / "model.zip")
    obs = _observations()
    loaded = ContrastiveTD3.load(tmp_path / "model.zip", device="cpu")
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
