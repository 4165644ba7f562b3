"""Pose copying on dm_control's walker and quadruped: RoboYoga, LEXA's benchmark (Mendonca et al., 2021).

Each env holds the benchmark's 12 goal poses in ``benchmark_goals`` (in the env's state units; their names in
``benchmark_goal_names``), held out for evaluation: training goals are random poses drawn by the task's own
``initialize_episode``. A goal image is the pose set at rest, one control step with a zero action, then rendered.
Success is the benchmark's: the largest joint error below 0.7 over the joints it measures, with the symmetries of
the body. That error is the env's distance (``info["distance"]``, ``distance_fn``) and 0.7 its
``distance_threshold``, so that ``is_success`` is ``distance < distance_threshold``.
"""

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from sb3_pixgoal.diagnostics.true_state import DistanceFn
from sb3_pixgoal.envs.wrapper import PixelGoalDMCEnv, PixelGoalWrapper

#: The benchmark's success threshold on the largest joint error (radians, and metres for heights).
POSE_THRESHOLD = 0.7
#: Scale of the dense oracle reward: the largest error of an angle on the circle (the measured joints stay within it).
POSE_DISTANCE_SCALE = float(np.pi)
#: The benchmark's frames, action repeat and episode length (1,000 control steps: 500 agent steps).
POSE_ENV_OPTIONS: dict[str, Any] = dict(image_size=64, action_repeat=2, episode_length=500, goal_settle_steps=1)


def shortest_angle(angle: np.ndarray) -> np.ndarray:
    """
    :param angle: Angle differences, radians.
    :return: Their magnitude on the circle, in ``[0, pi]``.
    """
    angle = np.mod(angle, 2 * np.pi)
    return np.where(angle > np.pi, 2 * np.pi - angle, angle)


# Walker: qpos = (rootz, rootx, rooty, right hip, knee, ankle, left hip, knee, ankle), all kept as the state.
#: Walker state indices the benchmark measures: height, torso rotation, both hips and knees (not x, not the ankles).
WALKER_MEASURED = [0, 2, 3, 4, 6, 7]
#: The walker with its legs swapped, which the benchmark counts as the same pose.
WALKER_LEGS_SWAPPED = [0, 1, 2, 6, 7, 8, 3, 4, 5]
#: The names of the benchmark's walker goals, in its order.
WALKER_GOAL_NAMES = (
    "lie back", "lie front", "legs up", "kneel", "side angle", "stand up", "lean back", "boat", "bridge", "one foot",
    "head stand", "arabesque",
)  # fmt: skip
#: The benchmark's walker goals (:data:`WALKER_GOAL_NAMES`).
WALKER_GOALS = np.array(
    [
        [-1.2, 0.0, -1.57, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [-1.2, 0.0, 1.57, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [-1.24, 0.0, -1.57, 1.57, 0.0, 0.0, 1.57, 0.0, 0.0],
        [-0.5, 0.0, 0.0, 0.0, -1.57, -0.8, 1.57, -1.57, 0.0],
        [-0.3, 0.0, 0.9, 0.0, 0.0, -0.7, 1.87, -1.07, 0.0],
        [-0.15, 0.0, 0.34, 0.74, -1.34, 0.0, 1.1, -0.66, -0.1],
        [-0.27, 0.0, -0.45, 0.22, -1.5, 0.86, 0.6, -0.8, -0.4],
        [-1.04, 0.0, -0.8, 1.6, 0.0, 0.0, 1.6, 0.0, 0.0],
        [-1.1, 0.0, -2.2, -0.3, -1.5, 0.0, -0.3, -0.8, -0.4],
        [-0.2, 0.0, 0.0, 0.7, -1.34, 0.5, 1.5, -0.6, 0.1],
        [-1.0, 0.0, -3.0, 0.6, -1.0, -0.3, 0.9, -0.5, 0.3],
        [-0.34, 0.0, 1.57, 1.57, 0.0, 0.0, 0.0, 0.0, 0.0],
    ]
)


def walker_pose_error(state: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """
    :param state: Walker states (their 9 qpos), ``(..., 9)``.
    :param goal: Goal states, ``(..., 9)``.
    :return: The largest error over the measured joints (the torso rotation on the circle), for the better of the
        goal and the goal with its legs swapped, ``(...)``.
    """
    state, goal = np.asarray(state, np.float64), np.asarray(goal, np.float64)

    def error(target: np.ndarray) -> np.ndarray:
        difference = np.abs(state - target)[..., WALKER_MEASURED]
        difference[..., 1] = shortest_angle(difference[..., 1])
        return difference.max(axis=-1)

    return np.minimum(error(goal), error(goal[..., WALKER_LEGS_SWAPPED]))


def walker_pose_success(state: np.ndarray, goal: np.ndarray) -> bool:
    """
    :param state: A walker state.
    :param goal: A goal state.
    :return: Whether :func:`walker_pose_error` is below 0.7.
    """
    return bool(walker_pose_error(state, goal) < POSE_THRESHOLD)


# Quadruped: qpos = (x, y, z, orientation quaternion, 4 x (yaw, pitch, knee, ankle)); the state leaves out x and y.
#: Rows of the goals measured on height, orientation and the legs' yaws only (the lying and standing poses).
QUADRUPED_YAW_ONLY_GOALS = (0, 1, 2, 5, 6, 7, 8, 11)
#: Indices of :func:`quadruped_features` those goals measure.
QUADRUPED_YAW_FEATURES = [0, 1, 2, 3, 4, 8, 12, 16]

_LEG_POSES = {  # (pitch, knee, ankle) of each named leg pose of the benchmark
    "out": (0.5, -1.0, 0.5),
    "down": (1.0, -0.75, -0.3),
    "out_up": (-0.2, -0.8, 1.0),
    "up": (-0.35, -0.2, 0.6),
}


def quadruped_goal(
    rotation: tuple[float, float, float],
    height: float,
    legs: dict[str, list[int]],
    yaws: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
) -> np.ndarray:
    """
    A benchmark quadruped pose, in the env's state units.

    The benchmark writes scipy's ``(x, y, z, w)`` quaternion of the rotation into the ``qpos`` slots that MuJoCo
    reads as ``(w, x, y, z)``, and its metric reads them back the same way, so the pose shown is not the rotation
    named; both are kept as the benchmark has them, so that success rates compare.

    :param rotation: Intrinsic ``XYZ`` Euler angles of the body.
    :param height: Height of the body (m).
    :param legs: Leg pose name (``out``, ``down``, ``out_up``, ``up``) -> the legs (0-3) in it.
    :param yaws: Yaw of each leg.
    :return: ``(z, quaternion, 16 leg joints)``, 21 values.
    """
    state = np.zeros(21)
    state[0] = height
    state[1:5] = Rotation.from_euler("XYZ", rotation).as_quat()
    state[[5, 9, 13, 17]] = yaws
    for pose, indices in legs.items():
        for leg in indices:
            state[6 + 4 * leg : 9 + 4 * leg] = _LEG_POSES[pose]
    return state


_SIDE = (-0.7, 0.7, -0.7, 0.7)
#: The names of the benchmark's quadruped goals, in its order.
QUADRUPED_GOAL_NAMES = (
    "lie, legs together", "lie, rotated", "lie, two legs up", "lie on a side", "lie on the other side", "stand",
    "stand, rotated", "stand, a leg up", "attack", "balance front", "balance back", "balance diagonal",
)  # fmt: skip
#: The benchmark's quadruped goals (:data:`QUADRUPED_GOAL_NAMES`).
QUADRUPED_GOALS = np.stack(
    [
        quadruped_goal((0, 3.14, 0), 0.2, dict(out_up=[0, 1, 2, 3]), _SIDE),
        quadruped_goal((0.8, 3.14, 0), 0.2, dict(out_up=[0, 1, 2, 3])),
        quadruped_goal((0.8, 3.14, 0), 0.2, dict(out_up=[1, 3], down=[0, 2])),
        quadruped_goal((0.0, 0, -1.57), 0.3, dict(out=[0, 1, 2, 3]), _SIDE),
        quadruped_goal((0.0, 0, 1.57), 0.3, dict(out=[0, 1, 2, 3]), _SIDE),
        quadruped_goal((1.57, 0, 0), 0.2, dict(up=[0, 1, 2, 3])),
        quadruped_goal((0.8, 0, 0), 0.2, dict(up=[0, 1, 2, 3])),
        quadruped_goal((1.57, 0, 0.0), 0.7, dict(down=[0, 2, 3], out_up=[1])),
        quadruped_goal((1.57, 0.0, -0.4), 0.7, dict(out=[0, 1, 2, 3])),
        quadruped_goal((1.57, 0.0, 1.57), 0.7, dict(up=[0, 1, 2, 3])),
        quadruped_goal((1.57, 0.0, -1.57), 0.7, dict(up=[0, 1, 2, 3])),
        quadruped_goal((1.57, 0, 0.0), 0.7, dict(down=[0, 2], out_up=[1, 3])),
    ]
)


def quadruped_features(state: np.ndarray) -> np.ndarray:
    """
    :param state: Quadruped states ``(..., 21)``: ``(z, quaternion, 16 leg joints)``.
    :return: ``(..., 20)``: ``(z, XYZ Euler angles, 16 leg joints)``, the quaternion read as the benchmark reads it.
    """
    state = np.asarray(state, dtype=np.float64)
    euler = Rotation.from_quat(state[..., 1:5].reshape(-1, 4)).as_euler("XYZ").reshape(*state.shape[:-1], 3)
    return np.concatenate([state[..., :1], euler, state[..., 5:]], axis=-1)


def quadruped_pose_error(state: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """
    :param state: Quadruped states, ``(..., 21)``.
    :param goal: Goal states, ``(..., 21)``; a benchmark goal of :data:`QUADRUPED_YAW_ONLY_GOALS` is measured on
        :data:`QUADRUPED_YAW_FEATURES` only, any other goal on all features.
    :return: The largest feature error (angles on the circle), for the best of the four rotations of the body by a
        quarter turn with its legs renumbered around it, ``(...)``.
    """
    goal = np.asarray(goal, dtype=np.float64)
    goal_features = quadruped_features(goal)
    # np.allclose per benchmark row: the goals differ, so at most one matches
    matches = np.isclose(goal[..., None, :], QUADRUPED_GOALS).all(axis=-1)
    yaw_only = matches[..., list(QUADRUPED_YAW_ONLY_GOALS)].any(axis=-1)
    features, errors = quadruped_features(state), []
    for _ in range(4):
        difference = np.abs(features - goal_features)
        difference[..., 1:4] = shortest_angle(difference[..., 1:4])
        errors.append(np.where(yaw_only, difference[..., QUADRUPED_YAW_FEATURES].max(axis=-1), difference.max(axis=-1)))
        features = features.copy()
        features[..., 1] += 1.57  # a quarter turn, as the benchmark counts it
        features[..., -16:] = np.roll(features[..., -16:], 12, axis=-1)  # legs 0, 1, 2, 3 -> 1, 2, 3, 0
    return np.min(errors, axis=0)


def quadruped_pose_success(state: np.ndarray, goal: np.ndarray) -> bool:
    """
    :param state: A quadruped state.
    :param goal: A goal state.
    :return: Whether :func:`quadruped_pose_error` is below 0.7.
    """
    return bool(quadruped_pose_error(state, goal) < POSE_THRESHOLD)


def _quadruped_state(physics: Any) -> np.ndarray:
    return physics.data.qpos[2:].copy()


def _set_quadruped_state(physics: Any, state: np.ndarray) -> None:
    physics.data.qpos[:2] = 0.0
    physics.data.qpos[2:] = state


def _pose_distance(error: DistanceFn) -> dict[str, Any]:
    """:return: The env options that make the benchmark's error the distance, with its threshold and scale."""
    return dict(distance_fn=error, distance_threshold=POSE_THRESHOLD, distance_scale=POSE_DISTANCE_SCALE)


def make_walker_pose(**kwargs: Any) -> PixelGoalDMCEnv:
    """
    ``PixelGoalWalkerPose-v0``: dm_control walker, its 9 ``qpos`` as the state, the benchmark's error
    (:func:`walker_pose_error`) as the distance and its threshold, 0.7.

    :param kwargs: Options of :class:`~sb3_pixgoal.envs.wrapper.PixelGoalDMCEnv` over the benchmark's.
    :return: The env, with ``benchmark_goals`` and ``benchmark_goal_names``.
    """
    env = PixelGoalWrapper(
        ("walker", "walk"), **{"camera": 0, **POSE_ENV_OPTIONS, **_pose_distance(walker_pose_error), **kwargs}
    )
    env.benchmark_goals, env.benchmark_goal_names = WALKER_GOALS.copy(), WALKER_GOAL_NAMES
    return env


def make_quadruped_pose(**kwargs: Any) -> PixelGoalDMCEnv:
    """
    ``PixelGoalQuadrupedPose-v0``: dm_control quadruped, its ``qpos`` without x and y as the state, the benchmark's
    rotation-invariant error (:func:`quadruped_pose_error`) as the distance and its threshold, 0.7.

    :param kwargs: Options of :class:`~sb3_pixgoal.envs.wrapper.PixelGoalDMCEnv` over the benchmark's.
    :return: The env, with ``benchmark_goals`` and ``benchmark_goal_names``.
    """
    options = dict(camera=2, state_fn=_quadruped_state, set_state_fn=_set_quadruped_state)
    options.update(_pose_distance(quadruped_pose_error))
    env = PixelGoalWrapper(("quadruped", "walk"), **{**options, **POSE_ENV_OPTIONS, **kwargs})
    env.benchmark_goals, env.benchmark_goal_names = QUADRUPED_GOALS.copy(), QUADRUPED_GOAL_NAMES
    return env
