"""dm_control reacher and point_mass as goal-reaching-from-pixels envs, configurations of
:class:`~sb3_pixgoal.envs.wrapper.PixelGoalDMCEnv`."""

from typing import Any, ClassVar

import numpy as np

from sb3_pixgoal.envs.render import mujoco
from sb3_pixgoal.envs.wrapper import PixelGoalDMCEnv, dm_control_env

#: Visual-only geom styles: name -> (radius, rgba).
GeomStyle = dict[str, tuple[float, tuple[float, float, float, float]]]


def top_down_camera(model: "mujoco.MjModel", half_width: float) -> dict[str, Any]:
    """
    :param model: A MuJoCo model (its vertical field of view sets the distance).
    :param half_width: Half-width (m) of the ground square around the origin that the frame shows.
    :return: Free-camera fields looking straight down at the origin.
    """
    distance = half_width / np.tan(np.deg2rad(model.vis.global_.fovy) / 2)
    return {"lookat": (0.0, 0.0, 0.0), "distance": distance, "azimuth": 90.0, "elevation": -90.0}


def randomize_joints(physics: Any, random: np.random.Generator) -> None:
    """
    The suite's own initial-state draw of reacher and point_mass (``randomize_limited_and_rotational_joints``), taken
    from the env's generator: each hinge and slide joint uniform over its range, or over the circle if unlimited.

    :param physics: The task's physics; hinge and slide joints only.
    :param random: The env's generator.
    :raises ValueError: For a model with ball or free joints, which that draw takes from a ``RandomState``.
    """
    from dm_control.suite.utils import randomizers

    model = physics.model.ptr
    if np.isin(model.jnt_type, (mujoco.mjtJoint.mjJNT_BALL, mujoco.mjtJoint.mjJNT_FREE)).any():
        raise ValueError(
            "randomize_joints draws hinge and slide joints only; for a model with ball or free joints leave "
            "sample_state_fn unset (the task's initialize_episode draws the state)."
        )
    randomizers.randomize_limited_and_rotational_joints(physics, random)


class DMCPixelGoalEnv(PixelGoalDMCEnv):
    """
    A dm_control suite task whose goal is a rendered random state, seen from above with its target marker hidden.

    The physics is the suite's own (``dm_control.suite.load(domain, task_name)``); states are drawn with the task's
    initial-state sampler (``randomize_limited_and_rotational_joints``) from ``self.np_random``. Geom sizes and
    colours are enlarged for the camera only: contacts are disabled in these models and inertia is fixed at
    compile time, so the dynamics are unchanged.

    :param image_size: Side ``S`` of the square images, at least 36.
    :param action_repeat: Physics steps (0.02 s each) per agent action.
    :param episode_length: Agent steps per episode.
    :param distance_threshold: Success radius on the true state (default 0.03).
    :param pixel_threshold: Changed-pixel fraction threshold of :meth:`compute_reward` (None: calibrated default).
    :param render_mode: None or ``"rgb_array"``.
    :param kwargs: Further options of :class:`~sb3_pixgoal.envs.wrapper.PixelGoalDMCEnv`, over this env's own.
    """

    domain: ClassVar[str]
    task_name: ClassVar[str] = "easy"
    #: Half-width (m) of the ground square the top-down camera shows.
    view_half_width: ClassVar[float]
    geom_style: ClassVar[GeomStyle]
    default_distance_threshold = 0.03

    def __init__(
        self,
        image_size: int = 64,
        action_repeat: int = 10,
        episode_length: int = 50,
        distance_threshold: float | None = None,
        pixel_threshold: float | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        env = dm_control_env((self.domain, self.task_name))
        options: dict[str, Any] = dict(
            camera=top_down_camera(env.physics.model.ptr, self.view_half_width),
            # Static methods, not bound ones: the env would otherwise hold a reference cycle to itself.
            state_fn=type(self).state_fn,
            set_state_fn=type(self).set_state_fn,
            sample_state_fn=randomize_joints,
            hide_geoms=("target",),
            geom_style=dict(self.geom_style),
        )
        super().__init__(
            env,
            image_size=image_size,
            action_repeat=action_repeat,
            episode_length=episode_length,
            distance_threshold=distance_threshold,
            pixel_threshold=pixel_threshold,
            render_mode=render_mode,
            **{**options, **kwargs},
        )

    @staticmethod
    def state_fn(physics: Any) -> np.ndarray:
        """
        :param physics: The task's physics.
        :return: The true state, as ``info["state"]`` reports it.
        """
        raise NotImplementedError

    @staticmethod
    def set_state_fn(physics: Any, state: np.ndarray) -> None:
        """
        Set the joint positions of ``state``; the env then zeroes the velocities and runs forward.

        :param physics: The task's physics.
        :param state: A state of :meth:`state_fn`'s units.
        """
        raise NotImplementedError


class PixelGoalPointMassEnv(DMCPixelGoalEnv):
    """
    ``PixelGoalPointMass-v0``: dm_control ``point_mass`` (easy); state = mass ``(x, y)`` in metres, 2-d.

    The mass (radius 0.01 m, 2 px at 64x64 in dm_control's camera) is drawn with radius 0.04 m in yellow, and the
    camera shows the +-0.33 m arena: about 8 px across, and the 0.03 m success radius is about 3 px.
    """

    domain = "point_mass"
    view_half_width = 0.33
    geom_style: ClassVar[GeomStyle] = {"pointmass": (0.04, (1.0, 0.85, 0.1, 1.0))}
    default_pixel_threshold = 0.016

    @staticmethod
    def state_fn(physics: Any) -> np.ndarray:
        return physics.data.qpos[:2].copy()

    @staticmethod
    def set_state_fn(physics: Any, state: np.ndarray) -> None:
        low, high = physics.model.jnt_range[:2].T
        physics.data.qpos[:2] = np.clip(state, low, high)


class PixelGoalReacherEnv(DMCPixelGoalEnv):
    """
    ``PixelGoalReacher-v0``: dm_control ``reacher`` (easy); state = ``(finger x, y, elbow x, y)`` in metres, 4-d.

    The arm (capsule radius 0.01 m) and finger are drawn thick (0.027 m, 0.032 m) in yellow / green / red,
    and the camera shows +-0.28 m (the arm reaches 0.24 m): links about 6 px wide at 64x64, finger 7 px.
    """

    domain = "reacher"
    view_half_width = 0.28
    geom_style: ClassVar[GeomStyle] = {
        "root": (0.03, (0.6, 0.6, 0.6, 1.0)),
        "arm": (0.027, (1.0, 0.85, 0.1, 1.0)),
        "hand": (0.027, (0.2, 0.9, 0.3, 1.0)),
        "finger": (0.032, (0.9, 0.1, 0.1, 1.0)),
    }
    default_pixel_threshold = 0.042

    @staticmethod
    def state_fn(physics: Any) -> np.ndarray:
        return np.concatenate([physics.named.data.xpos["finger", :2], physics.named.data.xpos["hand", :2]])

    @staticmethod
    def set_state_fn(physics: Any, state: np.ndarray) -> None:
        # Inverse kinematics: the elbow fixes the shoulder angle, the finger (relative to the elbow) the wrist.
        finger, elbow = state[:2], state[2:]
        shoulder = np.arctan2(elbow[1], elbow[0])
        wrist = np.arctan2(finger[1] - elbow[1], finger[0] - elbow[0]) - shoulder
        wrist = np.clip((wrist + np.pi) % (2 * np.pi) - np.pi, *physics.model.jnt_range[1])
        physics.data.qpos[:2] = shoulder, wrist
