"""experiments/: the options of ActionPenaltyTD3, the wall-band goals, and the rows and scripts that use them."""

import importlib
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import BitFlippingEnv

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3

ROOT = Path(__file__).resolve().parents[1]  # experiments/ is not installed: pytest's pythonpath adds the root
from experiments.actor_routes import ActorRoutedTD3  # noqa: E402
from experiments.collapse_probe import first_crossings, record_every_update  # noqa: E402
from experiments.collapse_table import collapse_row  # noqa: E402
from experiments.knobs import ActionPenaltyTD3  # noqa: E402
from experiments.reference_policies import reference_scores  # noqa: E402
from experiments.wall_goals import WallBandGoalWrapper, stop_lines, wall_distance  # noqa: E402

ENV_KWARGS = dict(image_size=36, episode_length=5)
PROBES = [
    "collapse_probe",
    "collapse_table",
    "final_step_diagnostics",
    "pose_final_states",
    "pose_reward_probe",
    "pose_success_frames",
    "reward_near_goals",
    "reward_profile",
    "value_landscape",
    "wall_occupancy",
]


def bitflip_env() -> BitFlippingEnv:
    return BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)


def make_model(policy_kwargs: dict, algo_class: type[ContrastiveTD3] = ActionPenaltyTD3, **kwargs) -> ContrastiveTD3:
    # One update per agent step (the default is one per 2), so that a few steps give many updates.
    defaults = dict(buffer_size=500, learning_starts=20, batch_size=16, train_freq=1, seed=0, device="cpu")
    return algo_class("MultiInputPolicy", bitflip_env(), policy_kwargs=policy_kwargs, **{**defaults, **kwargs})


def _mean_abs_action(model: ContrastiveTD3) -> float:
    observations = model.replay_buffer.sample(64).observations  # type: ignore[union-attr]
    with th.no_grad():
        return model.actor(observations).abs().mean().item()


def test_with_its_options_off_it_trains_as_contrastive_td3(tiny_policy_kwargs):
    # One after the other: the seed is global (torch, numpy), and each model reseeds it when it is built.
    plain = make_model(tiny_policy_kwargs, ContrastiveTD3, policy_delay=1).learn(60)
    off = make_model(tiny_policy_kwargs, policy_delay=1).learn(60)
    for (name, expected), actual in zip(plain.policy.state_dict().items(), off.policy.state_dict().values(), strict=True):
        assert th.equal(expected, actual), name
    with pytest.raises(TypeError, match="action_l2"):  # the package itself has no such option
        make_model(tiny_policy_kwargs, ContrastiveTD3, action_l2=0.1)


@pytest.mark.parametrize("encoder_gradients", ["critic", "critic+contrastive"])
def test_actor_route_trains_the_encoder_with_the_actor_loss(tiny_policy_kwargs, encoder_gradients):
    off = make_model(tiny_policy_kwargs, ActorRoutedTD3, policy_delay=1, encoder_gradients=encoder_gradients).learn(60)
    plain = make_model(tiny_policy_kwargs, ContrastiveTD3, policy_delay=1, encoder_gradients=encoder_gradients).learn(60)
    pairs = zip(off.policy.state_dict().values(), plain.policy.state_dict().values(), strict=True)
    assert all(th.equal(a, b) for a, b in pairs)
    model = make_model(
        tiny_policy_kwargs, ActorRoutedTD3, policy_delay=1, encoder_gradients=encoder_gradients, actor_trains_encoder=True
    ).learn(30)
    calls: list[int] = []
    model.policy.encoder.pixel_encoder.convs[0].weight.register_hook(lambda grad: calls.append(1) or grad)
    model.train(gradient_steps=1, batch_size=16)
    assert len(calls) == 2  # the critic's backward pass and the actor's own
    assert model.policy.encoder.optimizer in model._actor_optimizers()
    with pytest.raises(ValueError, match="ActorRoutedTD3"):
        ContrastiveTD3("MultiInputPolicy", bitflip_env(), encoder_gradients="critic+actor")


def test_action_l2_shrinks_actions_and_is_logged(tiny_policy_kwargs, tmp_path):
    plain = make_model(tiny_policy_kwargs, seed=1, policy_delay=1)
    penalised = make_model(tiny_policy_kwargs, seed=1, policy_delay=1, action_l2=50.0)
    plain.learn(120)
    penalised.learn(120)
    assert "train/action_l2_loss" not in plain.logger.name_to_value
    assert 0.0 <= penalised.logger.name_to_value["train/action_l2_loss"] <= 1.0
    assert penalised.logger.name_to_value["train/action_l2_weight"] == 50.0
    assert _mean_abs_action(penalised) < 0.5 * _mean_abs_action(plain)
    penalised.save(tmp_path / "model")
    assert ActionPenaltyTD3.load(tmp_path / "model", device="cpu").action_l2 == 50.0


def test_negative_action_l2_is_an_error(tiny_policy_kwargs):
    with pytest.raises(ValueError, match=r"action_l2=-1\.0 is negative"):
        make_model(tiny_policy_kwargs, action_l2=-1.0)


def test_action_l2_until_fades_the_weight_to_zero(tiny_policy_kwargs):
    model = make_model(tiny_policy_kwargs, seed=1, policy_delay=1, action_l2=0.5, action_l2_until=100)
    model.learn(90)  # learning_starts of make_model leaves fewer than 100 updates: the weight is still positive
    n_updates = model._n_updates
    assert 0 < n_updates < 100
    assert model._action_l2_weight() == pytest.approx(0.5 * (1 - n_updates / 100))
    assert 0 < model.logger.name_to_value["train/action_l2_weight"] < 0.5
    model.learn(200, reset_num_timesteps=False)
    assert model._n_updates >= 100
    assert model._action_l2_weight() == 0.0
    assert "train/action_l2_loss" not in model.logger.name_to_value


def test_action_l2_until_needs_a_penalty(tiny_policy_kwargs):
    with pytest.raises(ValueError, match=r"action_l2_until=10 with action_l2=0\.0"):
        make_model(tiny_policy_kwargs, action_l2_until=10)
    with pytest.raises(ValueError, match=r"action_l2_until=0 with action_l2=0\.1"):
        make_model(tiny_policy_kwargs, action_l2=0.1, action_l2_until=0)


def test_random_action_prob_replaces_the_noisy_policy_action(tiny_policy_kwargs):
    def buffer_actions(random_action_prob: float) -> np.ndarray:
        model = make_model(tiny_policy_kwargs, random_action_prob=random_action_prob)
        model.learn(60)  # past learning_starts (20), so the policy and its noise act
        return np.stack([model._sample_action(model.learning_starts)[1] for _ in range(400)])

    noisy, mixed, random = buffer_actions(0.0), buffer_actions(0.5), buffer_actions(1.0)
    # Policy actions sit still up to the 0.1 noise; random ones cover [-1, 1] uniformly (std 0.577).
    assert noisy.std(axis=0).max() < 0.2
    assert random.std(axis=0).min() > 0.5 and np.abs(random).max() <= 1.0
    moved = (np.abs(mixed - np.median(mixed, axis=0)) > 0.5).any(axis=-1).mean()
    assert 0.25 < moved < 0.75


def test_random_action_prob_must_be_a_probability(tiny_policy_kwargs):
    with pytest.raises(ValueError, match=r"random_action_prob=1\.5 is not a probability"):
        make_model(tiny_policy_kwargs, random_action_prob=1.5)


def distance_to_wall(env: WallBandGoalWrapper, state: np.ndarray) -> float:
    return float(np.minimum(state - env.low, env.high - state).min())


def test_every_goal_lies_in_the_band_and_its_frame_shows_it():
    env = WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), ratio=1.0, band=(0.002, 0.03))
    obs, info = env.reset(seed=0)
    goals = [info["goal_state"]]
    for _ in range(30):
        obs, info = env.reset()
        goals.append(info["goal_state"])
    distances = [distance_to_wall(env, goal) for goal in goals]
    assert min(distances) >= 0.002 and max(distances) < 0.03
    # All four walls get goals (30 draws, each side a quarter of the band).
    sides = {int(np.argmin(np.concatenate([goal - env.low, env.high - goal]))) for goal in goals}
    assert sides == {0, 1, 2, 3}
    # The goal frame is a rendering of the goal state: starting there, the current frame equals it.
    obs, _ = env.reset(options={"goal_state": info["goal_state"], "start_state": info["goal_state"]})
    assert np.array_equal(obs["achieved_goal"], obs["desired_goal"])


def test_seeded_and_mixed_with_the_envs_own_goals():
    def goals(ratio: float, seed: int) -> np.ndarray:
        env = WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), ratio=ratio)
        first = env.reset(seed=seed)[1]["goal_state"]
        return np.array([first] + [env.reset()[1]["goal_state"] for _ in range(39)])

    assert np.array_equal(goals(0.5, 3), goals(0.5, 3))
    # ratio 0 leaves the env's own goals untouched.
    unwrapped = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    own = [unwrapped.reset(seed=3)[1]["goal_state"]] + [unwrapped.reset()[1]["goal_state"] for _ in range(39)]
    assert np.array_equal(goals(0.0, 3), np.array(own))
    # Half of 40 resets from the band, plus the env's own goals that land there (18% by area).
    env = WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS))
    in_band = np.mean([distance_to_wall(env, goal) < 0.03 for goal in goals(0.5, 3)])
    assert 0.35 < in_band < 0.85


def test_explicit_goal_wins_and_bad_arguments_are_refused():
    env = WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), ratio=1.0)
    _, info = env.reset(seed=0, options={"goal_state": np.array([0.05, -0.1])})
    assert np.allclose(info["goal_state"], [0.05, -0.1])
    with pytest.raises(ValueError, match="ratio"):
        WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), ratio=1.5)
    with pytest.raises(ValueError, match="band"):
        WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), band=(0.03, 0.01))
    with pytest.raises(TypeError, match="PixelGoalPointMass-v0"):
        WallBandGoalWrapper(gym.make("PixelGoalReacher-v0", **ENV_KWARGS))


def test_stop_lines_and_wall_distance():
    low, high = stop_lines(WallBandGoalWrapper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)))
    assert np.allclose(low, [-0.29, -0.29]) and np.allclose(high, [0.29, 0.29])  # point_mass.xml's joint ranges
    states = np.array([[0.0, 0.0], [0.28, 0.1], [-0.1, -0.285], [0.29, 0.29]])
    assert np.allclose(wall_distance(states, low, high), [0.29, 0.01, 0.005, 0.0])
    assert np.isclose(wall_distance(states[1], low, high), 0.01)  # one state, no batch
    with pytest.raises(TypeError, match="PixelGoalPointMass-v0"):
        stop_lines(gym.make("PixelGoalReacher-v0", **ENV_KWARGS))


def test_the_experiment_rows_are_their_own_and_listed(capsys):
    from benchmarks.reproduce import ROWS as BENCHMARK_ROWS
    from experiments.reproduce import ENV_WRAPPERS, ROWS, main

    assert not set(ROWS) & set(BENCHMARK_ROWS)
    options = {"env", "action_l2", "action_l2_until", "random_action_prob", "actor_trains_encoder"}
    options |= set(ENV_WRAPPERS)
    options |= {"encoder_gradients", "pretrained", "policy_kwargs", "pre_tanh_coef", "train_freq"}
    assert all(set(row) <= options for row in ROWS.values())
    main(["--list"])
    assert capsys.readouterr().out.split() == list(ROWS)


def test_the_collapse_probe_records_every_update_and_finds_the_first_crossings(tiny_policy_kwargs):
    model = make_model(tiny_policy_kwargs, ContrastiveTD3, policy_delay=2)
    rows: list[dict] = []
    record_every_update(model, rows)
    model.learn(model.learning_starts + 6)
    updated = [row for row in rows if row["n_updates"] > 0]
    assert [row["n_updates"] for row in updated] == [1, 2, 3, 4, 5, 6]
    assert all(row["latent_std"] > 0 and np.isfinite(row["critic_loss"]) for row in updated)
    # the actor steps every policy_delay updates, so its statistics are missing in between
    assert np.isnan(updated[0]["actor_saturation"]) and 0 <= updated[1]["actor_saturation"] <= 1

    row = dict(latent_std=1.0, reward_std=1.0, actor_pre_tanh_abs=0.5, actor_saturation=0.0, actor_spread=0.5)
    synthetic = [
        dict(row, n_updates=1),
        dict(row, n_updates=2, latent_std=0.1),
        dict(row, n_updates=3, latent_std=0.1, reward_std=0.1, actor_pre_tanh_abs=3.0),
        dict(row, n_updates=4, latent_std=0.1, reward_std=0.1, actor_pre_tanh_abs=4.0, actor_saturation=1.0, actor_spread=0.3),
        dict(row, n_updates=5, latent_std=0.1, reward_std=0.1, actor_pre_tanh_abs=5.0, actor_saturation=1.0, actor_spread=0.0),
    ]
    assert first_crossings(synthetic) == {
        "latent_std_below_fifth": 2,
        "reward_std_below_fifth": 3,
        "actor_pre_tanh_abs_above_2.65": 3,
        "actor_collapsed": 5,
    }
    assert first_crossings(synthetic[:1])["actor_collapsed"] is None


def test_the_collapse_table_reads_a_run_folder(tmp_path):
    rows = [(199, 0.006), (399, 0.005), (599, 0.7), (799, 0.02), (999, 0.75)]
    (tmp_path / "progress.csv").write_text("train/n_updates,train/latent_std\n" + "".join(f"{n},{s}\n" for n, s in rows))
    evaluations = [(0, 0.0, 0.0, 0.01), (500, 0.0, 1.0, 0.0), (999, 0.3, 0.1, 0.4), (1000, 0.4, 0.1, 0.4)]
    lines = [dict(n_updates=n, success_rate=r, action_saturation=a, action_spread=b) for n, r, a, b in evaluations]
    (tmp_path / "evaluations.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    row = collapse_row(tmp_path)
    assert row["latents_collapsed_until"] == 799 and row["actor_collapsed_at"] == [500]
    assert row["success_rate"] == 0.4 and row["last_three"] == pytest.approx(0.7 / 3)
    early = collapse_row(tmp_path, until=600)
    assert early["latents_collapsed_until"] == 399 and early["actor_collapsed_at"] == [500]
    assert early["success_rate"] == 0.0 and early["last_three"] == 0.0


@pytest.mark.parametrize("name", PROBES)
def test_the_probe_scripts_import(name, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(ROOT / "experiments"))  # they import the scripts beside them
    module = importlib.import_module(name)
    # Imported, its command line is built: --help prints the script's own description and options, and exits 0
    monkeypatch.setattr(sys, "argv", [f"{name}.py", "--help"])
    with pytest.raises(SystemExit) as stopped:
        module.main()
    assert stopped.value.code == 0
    usage = capsys.readouterr().out
    assert usage.startswith(f"usage: {name}.py") and "--" in usage.split("options:", 1)[1]
    assert module.__doc__.strip().splitlines()[0] in usage


def test_reference_policies_on_the_eval_pairs():
    result = reference_scores("PixelGoalPointMass-v0", "dev", "pairs", 1, 3, 3, env_kwargs=ENV_KWARGS)
    assert result["zero"]["n_episodes"] == result["random"]["n_episodes"] == 3
    # A point mass at rest that is never pushed stays where it starts; random pushes move it.
    assert result["zero"]["final_distance"] == pytest.approx(result["start_distance"], abs=1e-6)
    assert abs(result["random"]["final_distance"] - result["start_distance"]) > 1e-3


def test_the_pose_rows_take_the_benchmark_protocol_and_only_they(capsys, tmp_path):
    from benchmarks.reproduce import main

    for argv, message in (
        (["main-reacher", "--eval-protocol", "benchmark"], "needs an env with benchmark goals"),
        (["main-walker_pose", "--eval-protocol", "pairs"], "drop --eval-protocol or pass benchmark"),
    ):
        with pytest.raises(SystemExit):
            main([*argv, "--output", str(tmp_path)])
        assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before the run folder is made


def test_the_pose_reward_probe_judges_states_as_the_env_does(tiny_policy_kwargs):
    from experiments.pose_reward_probe import score_goal, states_around
    from sb3_pixgoal.envs.pose import POSE_THRESHOLD
    from sb3_pixgoal.her.rewards import get_reward_fn

    env = gym.make("PixelGoalWalkerPose-v0", image_size=36, episode_length=5)
    goal = env.unwrapped.benchmark_goals[5]  # stand up
    rows = states_around(env, goal, 24, np.random.default_rng(0))
    success = np.array([row["success"] for row in rows])
    assert all(row["success"] == (row["distance"] < POSE_THRESHOLD) for row in rows)
    assert rows[0]["distance"] == 0.0 and np.array_equal(rows[0]["frame"], rows[0]["goal_frame"])  # the goal itself
    assert success.any() and not success.all()  # mixed towards random starts, some states reach the goal
    assert all(not np.array_equal(row["frame"], row["goal_frame"]) for row in rows if not row["success"])

    model = ContrastiveTD3("MultiInputPolicy", env, policy_kwargs=tiny_policy_kwargs, buffer_size=100, device="cpu")
    score = score_goal(rows, model.policy.reward_latents, get_reward_fn("cosine_sqrt_dense"), -0.2)
    assert score["true_success"] == pytest.approx(success.mean(), abs=1e-3)
    assert 0.0 <= score["precision"] <= 1.0 and 0.0 <= score["recall"] <= 1.0
    assert score["rewards"].shape == (24,) and np.all(score["rewards"] <= 0.0)
    assert score["goal_reward"] == pytest.approx(0.0, abs=1e-3)  # a frame against itself


def test_the_pose_reward_probe_refuses_what_it_cannot_probe(tmp_path, monkeypatch):
    import experiments.pose_reward_probe as probe

    for config, message in (
        (None, "has no config.json"),
        (dict(env="PixelGoalWalkerPose-v0", replay_buffer_kwargs=dict(reward_fn="oracle")), "not with its encoder"),
        (dict(env="PixelGoalPointMass-v0", env_kwargs=ENV_KWARGS), "has no benchmark_goals"),
    ):
        if config is not None:
            (tmp_path / "config.json").write_text(json.dumps(config))
        monkeypatch.setattr("sys.argv", ["pose_reward_probe.py", str(tmp_path)])
        with pytest.raises(SystemExit, match=message):
            probe.main()


def test_pose_final_states_of_a_policy_that_never_acts():
    from experiments.pose_final_states import distances_to_goals
    from experiments.reference_policies import ConstantPolicy
    from sb3_pixgoal.training.callbacks import evaluate_goal_success

    envs = [gym.make("PixelGoalWalkerPose-v0", image_size=36, episode_length=5) for _ in range(2)]
    goals = envs[0].unwrapped.benchmark_goals
    start = envs[0].reset(seed=3)[1]["state"]
    never_acts = ConstantPolicy(np.zeros(envs[0].action_space.shape, np.float32))
    pairs = [(start, goals[0]), (start, goals[5]), (start, goals[9])]
    ends = evaluate_goal_success(never_acts, envs, pairs, keep_final_states=True)["final_states"]
    # The goal does not move a body that is never pushed: the same start ends in the same state, wherever it fell.
    np.testing.assert_allclose(ends[1], ends[0])
    np.testing.assert_allclose(ends[2], ends[0])
    assert not np.allclose(ends[0], start)
    to_goals = distances_to_goals(envs[0], ends, goals)
    assert to_goals.shape == (3, len(goals))
    for k in (0, 5, 11):
        np.testing.assert_allclose(to_goals[:, k], envs[0].unwrapped.compute_distance(ends, np.repeat(goals[k : k + 1], 3, 0)))


def test_pose_success_frames_draws_the_successes_of_a_state_control(tmp_path, monkeypatch, capsys):
    from stable_baselines3 import TD3

    import experiments.pose_success_frames as frames
    from sb3_pixgoal.envs.true_state import TrueStateGoalEnv
    from sb3_pixgoal.her.state_buffer import StateHerReplayBuffer

    env = TrueStateGoalEnv(gym.make("PixelGoalWalkerPose-v0", image_size=36, episode_length=3))
    TD3("MultiInputPolicy", env, replay_buffer_class=StateHerReplayBuffer, policy_kwargs=dict(net_arch=[8])).policy.save(
        tmp_path / "policy.zip"
    )
    output = tmp_path / "frames.png"
    argv = [str(tmp_path / "policy.zip"), "PixelGoalWalkerPose-v0", "--algo", "td3", "--n-starts", "1", "--n-parallel", "4"]
    argv += ["--env-kwargs", '{"image_size": 36, "episode_length": 3}', "--output", str(output)]
    monkeypatch.setattr("sys.argv", ["pose_success_frames.py", *argv])
    frames.main()
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["n_episodes"] == 12 and result["n_success"] == len(result["successes"]) and output.stat().st_size > 0
