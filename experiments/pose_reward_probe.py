"""
Does a trained model's encoder reward tell a reached pose from a missed one, on the benchmark's goals and on the
training goals?

Around each goal ``g`` the probe puts the body in states ``g + a (r - g)``, with ``r`` a random start of the env and
``a = u ** 2`` for ``u`` uniform in ``[0, 1]`` (most of them near the goal, so that some reach it), the first with
``a = 0``: the goal itself, whose reward is about 0 for an encoder that knows its goal frames. Each state is rendered
as a goal is (``reset(options={"goal_state": state})``, the frame in ``desired_goal``), so that it differs from the
goal frame only by the pose. It is labelled with the model's own reward (its reward encoder,
``policy.reward_latents``, and the run's ``reward_fn``) against the goal frame, and the env's own success and
distance (the benchmark's joint error) judge it. Per goal it gives how often those states truly reach the goal, the
reward's agreement with that success (precision, recall and correlation at the reward's decision threshold, as
``train/reward_*`` logs it on the training batches) and the rank correlation of reward and minus the distance; the
means pool the states of all goals. The same numbers on goals drawn as training goals are drawn come beside them.
With ``--frames``, a PNG shows per benchmark goal its frame, the missed state the reward scores highest and the
reached state it scores lowest.

Usage: ``python experiments/pose_reward_probe.py RUN_FOLDER [--model final_policy.zip] [--n-states 64]
[--n-train-goals 12] [--frames FILE.png]``. Last line: one JSON object.
"""

import argparse
import inspect
import json
import os
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch as th
from scipy.stats import spearmanr

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import EncoderHerReplayBuffer
from sb3_pixgoal.cli.common import load_model, make_env
from sb3_pixgoal.data.goal_subsets import encode_frames
from sb3_pixgoal.her.labellers import NON_ENCODER_REWARDS
from sb3_pixgoal.her.rewards import get_reward_fn, reward_agreement, reward_decision_threshold

#: The reward of :class:`~sb3_pixgoal.EncoderHerReplayBuffer` when a run's config names none.
DEFAULT_REWARD_FN = inspect.signature(EncoderHerReplayBuffer).parameters["reward_fn"].default


def states_around(env: Any, goal: np.ndarray, n_states: int, random: np.random.Generator) -> list[dict[str, Any]]:
    """
    :param env: A pixel goal env.
    :param goal: A goal state.
    :param n_states: States to put the body in.
    :param random: Draws the mixing fractions and the seeds of the random starts.
    :return: Per state: its frame, the goal frame, the env's distance and success.
    """
    unwrapped = env.unwrapped
    goal_frame = env.reset(options=dict(goal_state=goal))[0]["desired_goal"]
    rows = []
    for fraction in np.concatenate([[0.0], random.uniform(0.0, 1.0, n_states - 1) ** 2]):
        start = env.reset(seed=int(random.integers(2**31)))[1]["state"]
        state = goal + fraction * (start - goal)
        frame = env.reset(options=dict(goal_state=state))[0]["desired_goal"]
        rows.append(
            dict(
                frame=frame,
                goal_frame=goal_frame,
                distance=float(unwrapped.compute_distance(state[None], goal[None])[0]),
                success=bool(unwrapped.compute_success(state[None], goal[None])[0]),
            )
        )
    return rows


def agreement(rewards: np.ndarray, success: np.ndarray, distance: np.ndarray, threshold: float) -> dict[str, float]:
    """
    :param rewards: Rewards of states.
    :param success: Their true success.
    :param distance: Their env distance to the goal.
    :param threshold: Rewards at or above it are the predicted successes.
    :return: The share of true successes, the reward's precision, recall and correlation with them, and the rank
        correlation of reward and minus the distance.
    """
    stats = reward_agreement(rewards, success, threshold)
    rank = spearmanr(rewards, -distance).statistic if np.ptp(rewards) > 0 else 0.0
    return dict(
        true_success=round(float(success.mean()), 3),
        precision=round(stats["reward_precision"], 3),
        recall=round(stats["reward_recall"], 3),
        correlation=round(stats["reward_correlation"], 3),
        rank_correlation=round(float(rank), 3),
    )


def score_goal(rows: list[dict[str, Any]], encode: Any, reward: Any, threshold: float) -> dict[str, Any]:
    """
    :param rows: What :func:`states_around` returns for one goal, the goal itself first.
    :param encode: The reward encoder, ``uint8`` frames to latents.
    :param reward: The latent reward ``(latents, goal latents) -> rewards``.
    :param threshold: Rewards at or above it are the predicted successes.
    :return: :func:`agreement`, the reward of the goal itself (``goal_reward``), and the rewards, successes and
        distances of the states.
    """
    frames = np.stack([rows[0]["goal_frame"]] + [row["frame"] for row in rows])
    latents = encode_frames(encode, frames)
    rewards = reward(latents[1:], latents[:1].expand(len(rows), -1)).numpy()
    success = np.array([row["success"] for row in rows])
    distance = np.array([row["distance"] for row in rows])
    return dict(
        **agreement(rewards, success, distance, threshold),
        goal_reward=round(float(rewards[0]), 3),
        rewards=rewards,
        success=success,
        distance=distance,
    )


def save_frames(path: str, names: list[str], rows: list[list[dict[str, Any]]], scores: list[dict[str, Any]]) -> None:
    """
    Per goal (a row): its frame, the missed state with the highest reward, the reached state with the lowest.

    :param path: The PNG to write.
    :param names: The goals' names.
    :param rows: Per goal, what :func:`states_around` returns.
    :param scores: Per goal, what :func:`score_goal` returns.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(len(names), 3, figsize=(6, 2 * len(names)), squeeze=False)
    for axis_row, name, goal_rows, score in zip(axes, names, rows, scores, strict=True):
        rewards, success = score["rewards"], score["success"]
        panels = [(goal_rows[0]["goal_frame"], name)]
        for wanted, pick, label in ((False, np.argmax, "missed, highest reward"), (True, np.argmin, "reached, lowest")):
            indices = np.flatnonzero(success == wanted)
            if len(indices) == 0:
                panels.append((None, f"{label.split(',')[0]}: none"))
                continue
            index = indices[pick(rewards[indices])]
            panels.append((goal_rows[index]["frame"], f"{label}\nr={rewards[index]:.2f} d={goal_rows[index]['distance']:.2f}"))
        for axis, (frame, title) in zip(axis_row, panels, strict=True):
            axis.axis("off")
            axis.set_title(title, fontsize=7)
            if frame is not None:
                axis.imshow(np.transpose(frame, (1, 2, 0)))
    figure.tight_layout()
    figure.savefig(path, dpi=100)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="A run folder (its config.json names the env and the reward).")
    parser.add_argument("--model", default="final_policy.zip", help="The saved model or policy in the run folder.")
    parser.add_argument("--n-states", type=int, default=64, help="States around each goal.")
    parser.add_argument("--n-train-goals", type=int, default=12, help="Goals drawn as the training goals are.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", help="Write the benchmark goals' frames to this PNG.")
    args = parser.parse_args()

    run = Path(args.run)
    if not (run / "config.json").is_file():
        raise SystemExit(f"{run} has no config.json: give a run folder that training wrote.")
    config = json.loads((run / "config.json").read_text())
    buffer_kwargs = config.get("replay_buffer_kwargs") or {}
    reward_fn = buffer_kwargs.get("reward_fn", DEFAULT_REWARD_FN)
    if reward_fn in NON_ENCODER_REWARDS:
        raise SystemExit(f"{run} labels rewards with {reward_fn!r}, not with its encoder: nothing to probe.")
    env = make_env(config["env"], **config.get("env_kwargs", {}))
    goals = getattr(env.unwrapped, "benchmark_goals", None)
    if goals is None:
        raise SystemExit(f"{config['env']} has no benchmark_goals: this probe is for the pose envs.")
    policy = load_model(str(run / args.model))
    policy = getattr(policy, "policy", policy)
    reward = get_reward_fn(reward_fn, buffer_kwargs.get("reward_eps"))
    threshold = reward_decision_threshold(reward_fn, buffer_kwargs.get("reward_eps"))
    random = np.random.default_rng(args.seed)

    th.set_num_threads(1)
    benchmark_rows = [states_around(env, goal, args.n_states, random) for goal in goals]
    benchmark = [score_goal(rows, policy.reward_latents, reward, threshold) for rows in benchmark_rows]
    train_goals = [env.reset(seed=int(random.integers(2**31)))[1]["goal_state"] for _ in range(args.n_train_goals)]
    train = [score_goal(states_around(env, g, args.n_states, random), policy.reward_latents, reward, threshold)
             for g in train_goals]  # fmt: skip
    names = list(env.unwrapped.benchmark_goal_names)
    if args.frames:
        save_frames(args.frames, names, benchmark_rows, benchmark)

    def public(score: dict[str, Any]) -> dict[str, Any]:
        return {key: value for key, value in score.items() if key not in ("rewards", "success", "distance")}

    def pooled(scores: list[dict[str, Any]]) -> dict[str, Any]:
        arrays = [np.concatenate([score[key] for score in scores]) for key in ("rewards", "success", "distance")]
        goal_reward = round(float(np.mean([score["goal_reward"] for score in scores])), 3)
        return dict(**agreement(*arrays, threshold), goal_reward=goal_reward)

    for name, score in zip(names, benchmark, strict=True):
        print(f"{name:>24}: {public(score)}")
    result = dict(
        run=str(run),
        env=config["env"],
        reward_fn=reward_fn,
        threshold=threshold,
        n_states=args.n_states,
        benchmark_goals=dict(zip(names, map(public, benchmark), strict=True)),
        benchmark_mean=pooled(benchmark),
        train_goals_mean=pooled(train),
    )
    print("benchmark goals:", result["benchmark_mean"], "\ntraining goals:", result["train_goals_mean"])
    print(json.dumps(result))


if __name__ == "__main__":
    main()
