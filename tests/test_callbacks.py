"""GoalSuccessEvalCallback: fixed evaluation set, true-state success, logging, best model, video."""

import csv
import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.training.callbacks import (
    ONLINE_ACTOR_KEYS,
    GoalSuccessEvalCallback,
    critic_at_goals,
    evaluate_goal_success,
)
from sb3_pixgoal.training.eval_sets import EVAL_SETS, SET_SEEDS, distinct_goals, eval_set_seeds, make_eval_pairs

ENV_KWARGS = dict(image_size=36, episode_length=4)


def paper(env, n_starts, n_goals, seed):
    return make_eval_pairs(env, seed, "paper", n_starts=n_starts, n_goals=n_goals)


def test_eval_set_is_fixed_and_seeded():
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    first = paper(env, 3, 2, seed=7)
    env.reset(seed=99)  # whatever the env did in between
    second = paper(gym.make("PixelGoalPointMass-v0", **ENV_KWARGS), 3, 2, seed=7)
    assert len(first) == 6 and len(distinct_goals(first)) == 2
    for (s1, g1), (s2, g2) in zip(first, second, strict=True):
        assert np.array_equal(s1, s2) and np.array_equal(g1, g2)
    assert not np.array_equal(paper(env, 3, 2, seed=8)[0][1], first[0][1])
    # The default: every pair with its own goal and start, one reset seed each.
    dev = make_eval_pairs(env, n_pairs=120)
    assert len(dev) == 120 and len(distinct_goals(dev)) == 120
    assert all(not np.array_equal(start, goal) for start, goal in dev)
    assert all(
        np.array_equal(a, b)
        for pair, again in zip(dev, make_eval_pairs(env, n_pairs=120), strict=True)
        for a, b in zip(pair, again, strict=True)
    )


def test_dev_and_test_sets_are_disjoint():
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    # Each named set owns its own range of reset seeds, whatever the protocol and size asked for.
    owned = {name: range(first, first + SET_SEEDS) for name, first in EVAL_SETS.items()}
    assert not set(owned["dev"]) & set(owned["test"])
    for name in EVAL_SETS:
        for kwargs in (dict(protocol="pairs", n_pairs=SET_SEEDS), dict(protocol="paper", n_goals=1000, n_starts=1000)):
            seeds = eval_set_seeds(name, **kwargs)
            assert all(seed in owned[name] for seeds_range in seeds for seed in (seeds_range[0], seeds_range[-1]))
    with pytest.raises(ValueError, match="has 1000000 seeds"):
        eval_set_seeds("dev", n_pairs=SET_SEEDS + 1)
    with pytest.raises(ValueError, match="choose one of"):
        eval_set_seeds("train")
    dev, test = (make_eval_pairs(env, name, n_pairs=100) for name in ("dev", "test"))
    assert not any(np.array_equal(a, b) for _, a in dev for _, b in test)  # and so no goal is in both


class _GoalStatePolicy:
    """Not a learner: checks the evaluation judges by the true state, via start == goal pairs."""

    def __init__(self, push: float = 0.0) -> None:
        self.push = push

    def predict(self, obs, deterministic=True):
        return np.full((len(obs["observation"]), 2), self.push, np.float32), None


def test_success_from_true_state():
    envs = [gym.make("PixelGoalPointMass-v0", **ENV_KWARGS) for _ in range(2)]
    pairs = paper(envs[0], 2, 2, seed=0)
    reached = [(goal, goal) for _, goal in pairs]  # start at the goal, do nothing: the mass stays there
    assert evaluate_goal_success(_GoalStatePolicy(), envs, reached)["success_rate"] == 1.0
    far = evaluate_goal_success(_GoalStatePolicy(), envs, pairs)
    assert far["final_distance"] > 0.03 and far["n_episodes"] == 4
    # Goal 0 from its own state (reached), goal 1 from the random starts (missed): success is told per goal.
    mixed = [reached[0], reached[1], *pairs[2:]]
    by_goal = evaluate_goal_success(_GoalStatePolicy(), envs, mixed)
    assert by_goal["success_by_goal"] == by_goal["success_any_by_goal"] == [1.0, 0.0]
    assert by_goal["final_distance_by_goal"][0] < 0.03 < by_goal["final_distance_by_goal"][1]
    # Pushed off the goal it starts on: reached at the first step, missed at the last.
    pushed = evaluate_goal_success(_GoalStatePolicy(push=1.0), envs, reached)
    assert pushed["success_any_by_goal"] == [1.0, 1.0] and pushed["success_by_goal"] == [0.0, 0.0]


def test_callback_logs_saves_and_records(tmp_path, tiny_policy_kwargs):
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    model = ContrastiveTD3(
        "MultiInputPolicy",
        env,
        buffer_size=200,
        learning_starts=8,
        batch_size=8,
        train_freq=1,  # one update per agent step: the resumes below stop at the steps they name
        policy_kwargs=tiny_policy_kwargs,
        seed=0,
        device="cpu",
    )
    callback = GoalSuccessEvalCallback(
        "PixelGoalPointMass-v0",
        eval_freq=6,
        n_pairs=2,
        env_kwargs=ENV_KWARGS,
        best_model_save_path=str(tmp_path),
        log_path=str(tmp_path),
        video_path=str(tmp_path / "videos"),
        critic_probes=True,
        verbose=0,
    )
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    pairs = [(s.copy(), g.copy()) for s, g in callback.pairs]
    model.learn(12, callback=callback)
    assert len(callback.evaluations) == 2
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(pairs, callback.pairs, strict=True))
    lines = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert [line["timesteps"] for line in lines] == [6, 12]
    assert all(line["eval_set"] == "dev" and line["protocol"] == "pairs" and len(line["eval_pairs"]) == 16 for line in lines)
    assert all(0.0 <= line["success_rate"] <= line["success_any"] <= 1.0 for line in lines)
    with open(tmp_path / "log" / "progress.csv") as file_handler:
        rows = [row for row in csv.DictReader(file_handler) if row["eval/success_rate"] != ""]
    assert [float(row["eval/success_rate"]) for row in rows] == [line["success_rate"] for line in lines]
    for name in ("rest", "act"):  # the critic at rest on each of the 2 goals, its mean in the logger
        assert [len(line["critic_at_goal"][name]) for line in lines] == [2, 2]
        logged = [float(row[f"eval/q_{name}_at_goal"]) for row in rows]
        assert np.allclose(logged, [np.mean(line["critic_at_goal"][name]) for line in lines])
    assert (tmp_path / "best_model.zip").exists()
    assert len(list((tmp_path / "videos").glob("*.mp4"))) == 2
    assert all(p.stat().st_size > 1000 for p in (tmp_path / "videos").glob("*.mp4"))
    # resumed (num_timesteps > 0): the history is kept, so only a better model may replace best_model.zip
    history = [lines[0], dict(lines[1], success_rate=1.0, success_any=1.0)]
    (tmp_path / "evaluations.jsonl").write_text("".join(json.dumps(line) + "\n" for line in history))
    best = (tmp_path / "best_model.zip").read_bytes()
    resumed = GoalSuccessEvalCallback(
        "PixelGoalPointMass-v0", eval_freq=6, n_pairs=2, env_kwargs=ENV_KWARGS,
        best_model_save_path=str(tmp_path), log_path=str(tmp_path), verbose=0,
    )  # fmt: skip
    model.learn(6, callback=resumed, reset_num_timesteps=False)
    assert [e["timesteps"] for e in resumed.evaluations] == [6, 12, 18]
    assert resumed.best_success_rate == 1.0
    assert (tmp_path / "best_model.zip").read_bytes() == best
    # resumed between two evaluations (at 22 steps, to 28): the next one comes at 24, as in an uninterrupted run
    model.learn(4, reset_num_timesteps=False)
    between = GoalSuccessEvalCallback(
        "PixelGoalPointMass-v0", eval_freq=6, n_pairs=2, env_kwargs=ENV_KWARGS, log_path=str(tmp_path), verbose=0
    )
    model.learn(6, callback=between, reset_num_timesteps=False)
    assert [e["timesteps"] for e in between.evaluations] == [6, 12, 18, 24]
    # resumed on another evaluation set: refused before training, the history left as it was
    before = (tmp_path / "evaluations.jsonl").read_text()
    other_set = GoalSuccessEvalCallback(
        "PixelGoalPointMass-v0", eval_freq=6, eval_set="test", n_pairs=2, env_kwargs=ENV_KWARGS,
        log_path=str(tmp_path), verbose=0,
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"eval_set='dev', protocol='pairs'.*resume with the evaluation the run started"):
        model.learn(6, callback=other_set, reset_num_timesteps=False)
    assert (tmp_path / "evaluations.jsonl").read_text() == before


def test_callback_evaluates_the_online_actor_of_a_target_actor_model(tmp_path, tiny_policy_kwargs):
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    model = ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=200, learning_starts=8, batch_size=8, seed=0, device="cpu",
        policy_kwargs={**tiny_policy_kwargs, "predict_with_target_actor": True},
    )  # fmt: skip
    callback = GoalSuccessEvalCallback(
        "PixelGoalPointMass-v0", eval_freq=12, n_pairs=2, env_kwargs=ENV_KWARGS, log_path=str(tmp_path),
        other_actor=True, verbose=0,
    )  # fmt: skip
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    model.learn(12, callback=callback)
    callback.evaluate()  # the model after its last update, for the comparison below
    assert model.policy.predict_with_target_actor  # restored after the online evaluation
    _, line = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    model.policy.predict_with_target_actor = False
    online = evaluate_goal_success(model, callback.envs, callback.pairs)
    assert line["online_actor"] == {key: online[key] for key in ONLINE_ACTOR_KEYS}
    assert line["online_actor"]["final_distance"] != line["final_distance"]  # two actors, two rollouts
    with open(tmp_path / "log" / "progress.csv") as file_handler:
        rows = [row for row in csv.DictReader(file_handler) if row["eval/success_rate"] != ""]
    assert float(rows[-1]["eval/online_actor_success_rate"]) == online["success_rate"]


def test_critic_at_goals_scores_the_first_q_net_on_the_goal_frame(tiny_policy_kwargs):
    env = gym.make("PixelGoalPointMass-v0", **ENV_KWARGS)
    model = ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=200, learning_starts=8, batch_size=8, policy_kwargs=tiny_policy_kwargs,
        seed=0, device="cpu",
    )  # fmt: skip
    model.learn(16)  # a few updates, so the critic is not its initialisation
    pairs = paper(env, 3, 2, seed=0)
    goals = distinct_goals(pairs)
    assert len(goals) == 2 and all(np.array_equal(goal, pairs[3 * k][1]) for k, goal in enumerate(goals))
    critic = critic_at_goals(model, env, goals)
    # The same numbers by hand: encoder features of (goal frame, goal frame), then Q-net 0 on [features, action].
    policy = model.policy
    for k, goal in enumerate(goals):
        obs, _ = env.reset(options={"start_state": goal, "goal_state": goal})
        assert np.array_equal(obs["observation"], obs["desired_goal"])
        obs_tensor, _ = policy.obs_to_tensor(obs)
        with th.no_grad():
            features = policy.encoder(obs_tensor)
            action = th.as_tensor(model.predict(obs, deterministic=True)[0][None])
            for name, a in (("rest", th.zeros(1, 2)), ("act", action)):
                expected = policy.critic.q_networks[0](th.cat([features, a], dim=1)).item()
                assert np.isclose(critic[name][k], expected, atol=1e-5)
    assert critic_at_goals(_GoalStatePolicy(), env, goals) is None  # no critic, nothing to score
