"""The learner's options: the goal mix, n-step returns, commanded goals, the noise schedule, and the true-state control."""

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal.common.noise import LinearNormalActionNoise
from sb3_pixgoal.envs.true_state import TrueStateGoalEnv
from sb3_pixgoal.her.goal_mix import GoalMix, make_goal_mix
from sb3_pixgoal.her.n_step import n_step_return, n_step_window
from sb3_pixgoal.her.state_buffer import StateHerReplayBuffer
from sb3_pixgoal.training.callbacks import evaluate_goal_success
from sb3_pixgoal.training.commanded_goals import ReplayGoalsCallback
from sb3_pixgoal.training.curriculum import GoalPoolWrapper
from sb3_pixgoal.training.eval_sets import make_eval_pairs

EPISODE = 6


def state_env(episode_length: int = EPISODE, reward: str = "sparse", **kwargs) -> TrueStateGoalEnv:
    return TrueStateGoalEnv(gym.make("PixelGoalReacher-v0", image_size=36, episode_length=episode_length, **kwargs), reward)


def filled_buffer(n_episodes: int, seed: int = 0, **kwargs) -> tuple[StateHerReplayBuffer, DummyVecEnv]:
    """A buffer of ``n_episodes`` random-action episodes of the reacher's true-state control."""
    vec_env = DummyVecEnv([state_env])
    vec_env.seed(seed)
    env = vec_env.envs[0]
    buffer = StateHerReplayBuffer(10_000, env.observation_space, env.action_space, vec_env, **kwargs)
    obs = vec_env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(n_episodes * EPISODE):
        action = rng.uniform(-1, 1, (1, *env.action_space.shape)).astype(np.float32)
        next_obs, reward, done, infos = vec_env.step(action)
        real_next = (
            {key: np.stack([info["terminal_observation"][key] for info in infos]) for key in obs} if done[0] else next_obs
        )
        buffer.add(obs, real_next, action, reward, done, infos)
        obs = next_obs
    return buffer, vec_env


def test_goal_mix_fractions_on_positions():
    np.random.seed(0)
    n = 200_000
    t, ep_length = np.zeros(n, np.int64), np.full(n, 10_000, np.int64)
    goal_t, is_random = GoalMix(current=0.2, future=0.5, random=0.3).sample(t, ep_length)
    assert is_random.mean() == pytest.approx(0.3, abs=0.005)
    # A uniform future goal lands on t itself once in 10,000 draws: the rest of goal_t == t are the current goals.
    assert ((goal_t == t) & ~is_random).mean() == pytest.approx(0.2, abs=0.005)
    assert ((goal_t > t) & ~is_random).mean() == pytest.approx(0.5, abs=0.005)
    assert np.all(goal_t < ep_length)


def test_geometric_future_goals_have_the_discount_mean():
    np.random.seed(1)
    n = 200_000
    t, ep_length = np.full(n, 5, np.int64), np.full(n, 100_000, np.int64)
    goal_t, is_random = GoalMix(future_discount=0.99).sample(t, ep_length)
    assert not is_random.any()
    # goal_t - t + 1 ~ Geometric(0.01): mean 1 / (1 - 0.99) = 100, never below 1
    assert (goal_t - t + 1).min() == 1
    assert (goal_t - t + 1).mean() == pytest.approx(100, rel=0.02)
    # ... clipped at the episode's last transition
    goal_t, _ = GoalMix(future_discount=0.99).sample(np.full(1000, 5), np.full(1000, 8))
    assert goal_t.max() == 7 and goal_t.min() >= 5


def test_default_goal_mix_draws_as_her_future():
    t, ep_length = np.arange(50), np.full(50, 60)
    np.random.seed(3)
    expected = np.random.randint(t, ep_length)
    np.random.seed(3)
    goal_t, is_random = GoalMix().sample(t, ep_length)
    np.testing.assert_array_equal(goal_t, expected)
    assert not is_random.any()


@pytest.mark.parametrize(
    "value, message",
    [
        (dict(current=0.5, future=0.6), "sum to 1"),
        (dict(future=1.0, future_discount=1.0), "future_discount"),
        (dict(futur=1.0), "Unknown goal_mix key"),
    ],
)
def test_goal_mix_refuses_bad_fractions(value, message):
    with pytest.raises(ValueError, match=message):
        make_goal_mix(value)


def test_goal_mix_fractions_measured_on_sampled_batches():
    np.random.seed(0)
    buffer, _ = filled_buffer(40, goal_mix=dict(current=0.2, future=0.5, random=0.3), n_sampled_goal=4)
    next_achieved = buffer.next_observations["achieved_goal"][: buffer.pos, 0]
    episode_of = np.arange(buffer.pos) // EPISODE
    kinds = {"current": 0, "future": 0, "other_episode": 0}
    n_relabelled = 0
    for _ in range(40):
        samples = buffer.sample(500)
        n_real = 500 - int(buffer.her_ratio * 500)
        obs = samples.observations["observation"].numpy()
        goals = samples.observations["desired_goal"].numpy()
        for row in range(n_real, 500):
            index = int(np.flatnonzero((buffer.observations["observation"][: buffer.pos, 0] == obs[row]).all(axis=1))[0])
            goal_index = int(np.flatnonzero((next_achieved == goals[row]).all(axis=1))[0])
            if goal_index == index:
                kinds["current"] += 1
            elif episode_of[goal_index] == episode_of[index] and goal_index > index:
                kinds["future"] += 1
            elif episode_of[goal_index] != episode_of[index]:
                kinds["other_episode"] += 1
            n_relabelled += 1
    # A future goal is the transition's own next state with probability E[1 / (EPISODE - t)] ~ 0.41, and a random one
    # lies in the same episode once in 40.
    p_future_self = np.mean([1 / (EPISODE - t) for t in range(EPISODE)])
    assert kinds["current"] / n_relabelled == pytest.approx(0.2 + 0.5 * p_future_self + 0.3 / 40 / EPISODE, abs=0.02)
    assert kinds["other_episode"] / n_relabelled == pytest.approx(0.3 * 39 / 40, abs=0.02)
    assert kinds["future"] / n_relabelled == pytest.approx(0.5 * (1 - p_future_self), abs=0.02)


def test_n_step_window_and_return_by_hand():
    window = n_step_window(np.array([0, 3, 4]), np.array([5, 5, 5]), 3)
    np.testing.assert_array_equal(window.positions, [[0, 1, 2], [3, 4, 4], [4, 4, 4]])
    np.testing.assert_array_equal(window.n_valid, [3, 2, 1])
    np.testing.assert_array_equal(window.positions[:, -1], [2, 4, 4])
    rewards = np.array([[-1.0, -1.0, 0.0], [-1.0, 0.0, -7.0], [0.0, -7.0, -7.0]])
    returns, discounts = n_step_return(rewards, window, gamma=0.9)
    np.testing.assert_allclose(returns, [-1 - 0.9, -1.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(discounts, [0.9**3, 0.9**2, 0.9], rtol=1e-6)
    with pytest.raises(ValueError, match="n_steps"):
        n_step_window(np.array([0]), np.array([5]), 0)


@pytest.mark.parametrize("n_sampled_goal", [0, 4])
def test_n_step_targets_against_a_hand_computation(n_sampled_goal):
    np.random.seed(2)
    gamma, n = 0.9, 3
    buffer, vec_env = filled_buffer(5, n_steps=n, gamma=gamma, n_sampled_goal=n_sampled_goal)
    env = vec_env.envs[0]
    stored = buffer.observations["observation"][: buffer.pos, 0]
    samples = buffer.sample(64)
    assert samples.discounts is not None
    for row in range(64):
        index = int(np.flatnonzero((stored == samples.observations["observation"][row].numpy()).all(axis=1))[0])
        t = index % EPISODE
        goal = samples.observations["desired_goal"][row].numpy()
        steps = min(n, EPISODE - t)
        rewards = [env.compute_reward(buffer.next_observations["achieved_goal"][index + k, 0], goal, {}) for k in range(steps)]
        assert samples.rewards[row, 0].item() == pytest.approx(sum(gamma**k * r for k, r in enumerate(rewards)), abs=1e-5)
        assert samples.discounts[row, 0].item() == pytest.approx(gamma**steps, rel=1e-6)
        last = index + steps - 1
        np.testing.assert_array_equal(
            samples.next_observations["observation"][row].numpy(), buffer.next_observations["observation"][last, 0]
        )
        np.testing.assert_array_equal(samples.next_observations["desired_goal"][row].numpy(), goal)
        assert samples.dones[row, 0].item() == 0.0  # time limits bootstrap


def test_one_step_samples_keep_td3_discount():
    buffer, _ = filled_buffer(2)
    assert buffer.sample(8).discounts is None


class RecordGoals(BaseCallback):
    """Records the goal of each episode that starts after the warm-up, and the achieved goals stored at that time."""

    def __init__(self) -> None:
        super().__init__()
        self.checked = 0

    def _on_step(self) -> bool:
        if self.locals["dones"][0] and self.model.num_timesteps > self.model.learning_starts + EPISODE:
            goal = self.locals["new_obs"]["desired_goal"][0]
            buffer = self.model.replay_buffer
            reached = buffer.next_observations["achieved_goal"][: buffer.size(), 0]
            assert (reached == goal).all(axis=1).any(), "a commanded goal is no state the buffer holds"
            self.checked += 1
        return True


def test_commanded_goals_are_reached_states_of_the_buffer():
    # point_mass: its state is its qpos, which the env sets exactly (reacher's fingertip positions go through IK)
    env = TrueStateGoalEnv(GoalPoolWrapper(gym.make("PixelGoalPointMass-v0", image_size=36, episode_length=EPISODE), 1.0))
    model = TD3(
        "MultiInputPolicy",
        env,
        replay_buffer_class=StateHerReplayBuffer,
        learning_starts=3 * EPISODE,
        train_freq=EPISODE,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
    )
    record = RecordGoals()
    model.learn(15 * EPISODE, callback=[ReplayGoalsCallback(pool_size=8, refresh_freq=EPISODE), record])
    assert record.checked >= 10


def test_replay_goals_callback_needs_the_pool_wrapper():
    model = TD3("MultiInputPolicy", state_env(), replay_buffer_class=StateHerReplayBuffer, policy_kwargs=dict(net_arch=[8]))
    with pytest.raises(TypeError, match="GoalPoolWrapper"):
        model.learn(2, callback=ReplayGoalsCallback())


def test_linear_noise_decays_and_resumes():
    noise = LinearNormalActionNoise(np.zeros(2), np.ones(2), 0.1 * np.ones(2), decay_steps=100)
    np.testing.assert_allclose(noise.sigma, [1.0, 1.0])
    np.random.seed(0)
    first = np.stack([noise() for _ in range(50)])
    np.testing.assert_allclose(noise.sigma, [0.55, 0.55])
    copy = pickle.loads(pickle.dumps(noise))
    np.testing.assert_allclose(copy.sigma, [0.55, 0.55])
    for _ in range(100):
        noise()
    np.testing.assert_allclose(noise.sigma, [0.1, 0.1])
    np.random.seed(0)
    late = np.stack([noise() for _ in range(2000)])
    assert late.std() == pytest.approx(0.1, rel=0.05)
    assert first.std() > 0.5


def test_state_reward_is_the_env_success_vectorised():
    env = state_env(reward="sparse")
    obs, info = env.reset(seed=0)
    states, goals, success = [], [], []
    for _ in range(EPISODE):
        obs, reward, _, _, info = env.step(env.action_space.sample())
        assert reward == float(info["is_success"]) - 1.0
        np.testing.assert_array_equal(obs["achieved_goal"], np.float32(info["state"]))
        states.append(obs["achieved_goal"])
        goals.append(obs["desired_goal"])
        success.append(info["is_success"])
    states[0] = goals[0]  # one pair that reaches its goal
    success[0] = True
    np.testing.assert_array_equal(env.compute_reward(np.stack(states), np.stack(goals), None), np.float32(success) - 1.0)
    with pytest.raises(ValueError, match="distance_scale"):
        state_env(reward="dense")


def test_state_env_refuses_other_envs():
    with pytest.raises(TypeError, match="PixelGoalEnv"):
        TrueStateGoalEnv(gym.make("Pendulum-v1"))


def test_state_control_is_scored_by_the_pixel_evaluation():
    env = state_env()
    model = TD3("MultiInputPolicy", env, replay_buffer_class=StateHerReplayBuffer, policy_kwargs=dict(net_arch=[8]), seed=0)
    pixel_env = gym.make("PixelGoalReacher-v0", image_size=36, episode_length=EPISODE)
    pairs = make_eval_pairs(pixel_env, eval_set="dev", n_pairs=4)
    result = evaluate_goal_success(model, [state_env() for _ in range(2)], pairs)
    assert result["n_episodes"] == 4 and 0.0 <= result["success_rate"] <= 1.0
    # the same pairs, so the same starts: the state env starts where the pixel env does
    obs, info = env.reset(options={"start_state": pairs[0][0], "goal_state": pairs[0][1]})
    _, pixel_info = pixel_env.reset(options={"start_state": pairs[0][0], "goal_state": pairs[0][1]})
    np.testing.assert_allclose(info["state"], pixel_info["state"])
    np.testing.assert_allclose(obs["desired_goal"], np.float32(pixel_info["goal_state"]))


def test_contrastive_td3_passes_n_steps_to_its_buffer(tiny_policy_kwargs, recwarn):
    from sb3_pixgoal import ContrastiveTD3

    env = gym.make("PixelGoalReacher-v0", image_size=36, episode_length=5)
    model = ContrastiveTD3(
        "MultiInputPolicy", env, n_steps=3, gamma=0.9, buffer_size=200, learning_starts=10, policy_kwargs=tiny_policy_kwargs
    )
    assert not [w for w in recwarn if "n_steps" in str(w.message)]
    assert (model.replay_buffer.n_steps, model.replay_buffer.gamma) == (3, 0.9)
    model.learn(14)
    samples = model.replay_buffer.sample(8)
    assert samples.discounts is not None
    discounts = samples.discounts.numpy().ravel().astype(np.float64)
    assert np.isclose(discounts[:, None], [0.9, 0.81, 0.729]).any(axis=1).all()


def test_eval_scores_a_state_control_on_its_true_state(tmp_path, capsys):
    import json

    from sb3_pixgoal.cli import main

    model = TD3("MultiInputPolicy", state_env(), replay_buffer_class=StateHerReplayBuffer, policy_kwargs=dict(net_arch=[8]))
    model.policy.save(tmp_path / "policy.zip")
    args = ["--n-pairs", "3", "--episode-length", str(EPISODE), "--no-progress", "--output", str(tmp_path / "eval.json")]
    main(["eval", str(tmp_path / "policy.zip"), "--algo", "td3", "--env", "PixelGoalReacher-v0", *args])
    summary = json.loads((tmp_path / "eval.json").read_text())
    assert summary["n_episodes"] == 3 and summary["image_size"] == 64  # the pixel env's own size: nothing is drawn
    assert json.loads(capsys.readouterr().out)["success_rate"] == summary["success_rate"]


def test_train_observation_state_trains_resumes_and_summarises(tmp_path, capsys):
    import json

    from sb3_pixgoal.cli import main

    out = tmp_path / "state"
    flags = ["--episode-length", str(EPISODE), "--learning-starts", "12", "--n-eval", "2", "--log-formats", "csv"]
    main(
        ["train", "--env", "PixelGoalReacher-v0", "--observation", "state", "--timesteps", "24", "--output", str(out), *flags]
    )
    main(["train", "--resume", str(out), "--timesteps", "30", "--no-progress"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["num_timesteps"] == 30 and 0.0 <= summary["success_rate"] <= 1.0
    assert not list(out.glob("*.png"))  # it renders no frame to draw
    assert json.loads((out / "args.json").read_text())["observation"] == "state"
    capsys.readouterr()
    scored = ["--n-pairs", "2", *flags[:2], "--output", str(tmp_path / "eval.json")]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the model names its env: no "records no env id" warning
        main(["eval", str(out / "model.zip"), "--algo", "td3", *scored])
    result = json.loads(capsys.readouterr().out)
    assert result["n_episodes"] == 2 and result["env"] == "PixelGoalReacher-v0"


def test_reached_fraction_is_the_share_of_sampled_goals_already_reached():
    np.random.seed(4)
    buffer, vec_env = filled_buffer(4, goal_mix=dict(current=0.5, future=0.5))
    env = vec_env.envs[0]
    shares = []
    for _ in range(2):
        samples = buffer.sample(64)
        reached = env.compute_success(
            samples.next_observations["achieved_goal"].numpy(), samples.observations["desired_goal"].numpy()
        )
        shares.append(reached.mean())
    assert shares[0] > 0.3  # half the relabelled goals are the transitions' own next states
    assert buffer.pop_reached_fraction() == pytest.approx(np.mean(shares))
    assert buffer.pop_reached_fraction() is None
