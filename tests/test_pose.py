"""RoboYoga pose copying: the benchmark's goals and its success metric, on hand-made poses."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal.envs.pose import (
    QUADRUPED_GOALS,
    WALKER_GOALS,
    quadruped_features,
    quadruped_pose_success,
    shortest_angle,
    walker_pose_success,
)
from sb3_pixgoal.training.callbacks import evaluate_goal_success
from sb3_pixgoal.training.eval_sets import make_eval_pairs


def test_shortest_angle_wraps_around() -> None:
    assert shortest_angle(np.array([0.1, 2 * np.pi - 0.1, 3 * np.pi, -0.2])) == pytest.approx([0.1, 0.1, np.pi, 0.2])


def test_walker_success() -> None:
    goal = WALKER_GOALS[5]  # stand up
    assert walker_pose_success(goal, goal)
    swapped = goal[[0, 1, 2, 6, 7, 8, 3, 4, 5]]
    assert not np.allclose(swapped, goal) and walker_pose_success(swapped, goal)  # legs swapped: the same pose
    moved = goal.copy()
    moved[1] += 5.0  # x is not measured
    moved[[5, 8]] += 1.5  # nor the ankles
    assert walker_pose_success(moved, goal)
    for joint, error in ((0, 0.75), (2, 0.75), (3, 1.5), (4, 1.5), (6, 1.5), (7, 1.5)):  # off by more than 0.7,
        off = goal.copy()  # and a leg off by more than 0.7 from both legs of the goal: no longer the pose
        off[joint] += error
        assert not walker_pose_success(off, goal), joint
    wrapped = WALKER_GOALS[10].copy()  # head stand, torso at -3.0 rad: +3.2 rad is 0.08 rad away on the circle
    wrapped[2] = 2 * np.pi - 3.0 - 0.08
    assert walker_pose_success(wrapped, WALKER_GOALS[10])


def quadruped_state(features: np.ndarray) -> np.ndarray:
    """A state whose features (as the benchmark reads them) are ``features``."""
    return np.concatenate([features[:1], Rotation.from_euler("XYZ", features[1:4]).as_quat(), features[4:]])


def test_quadruped_success() -> None:
    goal = QUADRUPED_GOALS[3]  # lie on a side: measured on every joint
    assert quadruped_pose_success(goal, goal)
    features = quadruped_features(goal)
    np.testing.assert_allclose(quadruped_features(quadruped_state(features)), features, atol=1e-9)
    # A quarter turn back with the legs renumbered is the same pose (the metric turns it forward again).
    turned = features.copy()
    turned[1] -= 1.57
    turned[-16:] = np.roll(turned[-16:], 4)
    assert not np.allclose(turned, features) and quadruped_pose_success(quadruped_state(turned), goal)
    knee = features.copy()
    knee[6] += 1.0  # a knee 1 rad off
    assert not quadruped_pose_success(quadruped_state(knee), goal)
    # The lying and standing goals measure height, orientation and the legs' yaws only.
    standing = quadruped_features(QUADRUPED_GOALS[5])
    standing[6] += 1.0
    assert quadruped_pose_success(quadruped_state(standing), QUADRUPED_GOALS[5])
    standing[0] += 0.8  # 0.8 m higher
    assert not quadruped_pose_success(quadruped_state(standing), QUADRUPED_GOALS[5])


@pytest.mark.parametrize(("env_id", "state_dim"), [("PixelGoalWalkerPose-v0", 9), ("PixelGoalQuadrupedPose-v0", 21)])
def test_pose_envs(env_id: str, state_dim: int) -> None:
    env = gym.make(env_id, image_size=36)
    assert env.state_dim == state_dim and env.benchmark_goals.shape == (12, state_dim)
    assert len(env.benchmark_goal_names) == 12 and len(set(env.benchmark_goal_names)) == 12
    assert gym.make(env_id).observation_space["observation"].shape == (3, 64, 64)
    assert env.action_repeat == 2 and env.episode_length == 500
    frames = []
    for goal in env.benchmark_goals[:3]:
        obs, info = env.reset(seed=0, options={"goal_state": goal})
        np.testing.assert_allclose(info["goal_state"], goal)
        frames.append(obs["desired_goal"])
    assert not np.array_equal(frames[0], frames[1]) and not np.array_equal(frames[1], frames[2])
    _, info = env.reset(seed=0, options={"goal_state": env.benchmark_goals[4], "start_state": env.benchmark_goals[4]})
    assert info["is_success"]
    # Training goals are the task's random poses, never the held-out benchmark goals.
    for seed in range(5):
        goal = env.reset(seed=seed)[1]["goal_state"]
        assert not any(np.allclose(goal, benchmark, atol=1e-3) for benchmark in env.benchmark_goals)


def test_the_benchmark_protocol_scores_each_goal() -> None:
    env = gym.make("PixelGoalWalkerPose-v0", image_size=36, episode_length=2)
    pairs = make_eval_pairs(env, "test", "benchmark", n_starts=2)
    assert len(pairs) == 24 and all(np.array_equal(goal, WALKER_GOALS[k // 2]) for k, (_, goal) in enumerate(pairs))
    assert not np.array_equal(pairs[0][0], pairs[1][0])  # two starts per goal
    result = evaluate_goal_success(_Still(), [env], pairs)
    assert len(result["success_by_goal"]) == 12 and result["n_episodes"] == 24
    with pytest.raises(ValueError, match="needs an env with benchmark_goals"):
        make_eval_pairs(gym.make("PixelGoalPointMass-v0", image_size=36), "dev", "benchmark", n_starts=1)


class _Still:
    """Not a learner: zero torques, to score the benchmark protocol's bookkeeping."""

    def predict(self, obs, deterministic=True):
        return np.zeros((len(obs["observation"]), 6), np.float32), None
