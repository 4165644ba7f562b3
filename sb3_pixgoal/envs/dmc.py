"""dm_control reacher and point_mass as goal-reaching-from-pixels envs (real suite physics, fast renderer)."""

from typing import Any, ClassVar

import numpy as np

from sb3_pixgoal.envs.base import PixelGoalEnv
from sb3_pixgoal.envs.render import FastRenderer, gl_error, hide_geom, mujoco  # mujoco via render.py: it checks the GL backend


class DMCPixelGoalEnv(PixelGoalEnv):
    """
    A dm_control suite task whose goal is a rendered random state (its target marker is hidden).

    The physics is the suite's own (``dm_control.suite.load(domain, task)``); states are drawn with the task's
    initial-state sampler (``randomize_limited_and_rotational_joints``) from ``self.np_random``. Geom sizes and
    colours are enlarged for the camera only: contacts are disabled in these models and inertia is fixed at
    compile time, so the dynamics are unchanged.

    :param image_size: Side ``S`` of the square images, at least 36.
    :param action_repeat: Physics steps (0.02 s each) per agent action.
    :param episode_length: Agent steps per episode.
    :param distance_threshold: Success radius on the true state (default 0.03).
    :param pixel_threshold: Changed-pixel fraction threshold of :meth:`compute_reward` (None: calibrated default).
    :param render_mode: None or ``"rgb_array"``.
    :param previous_frame: Add the previous frame as ``previous_observation`` (see :class:`PixelGoalEnv`).
    """

    domain: ClassVar[str]
    task: ClassVar[str] = "easy"
    #: Half-width (m) of the ground square the top-down camera shows.
    view_half_width: ClassVar[float]
    #: Visual-only geom radii and colours: name -> (radius, rgba).
    geom_style: ClassVar[dict[str, tuple[float, tuple[float, float, float, float]]]]
    default_distance_threshold = 0.03

    def __init__(
        self,
        image_size: int = 64,
        action_repeat: int = 10,
        episode_length: int = 50,
        distance_threshold: float | None = None,
        pixel_threshold: float | None = None,
        render_mode: str | None = None,
        previous_frame: bool = False,
    ) -> None:
        try:  # dm_control also loads a GL backend at import
            from dm_control import suite
        except ImportError as error:
            raise gl_error("import dm_control", error) from error

        self._dm_env = suite.load(self.domain, self.task)
        self.physics = self._dm_env.physics
        self.model: mujoco.MjModel = self.physics.model.ptr
        self.data: mujoco.MjData = self.physics.data.ptr
        self.dt = action_repeat * float(self.model.opt.timestep)
        super().__init__(
            image_size, action_repeat, episode_length, distance_threshold, pixel_threshold, render_mode, previous_frame
        )

        hide_geom(self.model, "target")
        for name, (radius, rgba) in self.geom_style.items():
            geom_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)
            self.model.geom_size[geom_id, 0] = radius
            self.model.geom_matid[geom_id] = -1
            self.model.geom_rgba[geom_id] = rgba
        # Top-down free camera zoomed to the reachable area: distance so that view_half_width fills the frame.
        fovy = np.deg2rad(self.model.vis.global_.fovy)
        distance = self.view_half_width / np.tan(fovy / 2)
        camera = {"lookat": (0.0, 0.0, 0.0), "distance": distance, "azimuth": 90.0, "elevation": -90.0}
        self._renderer = FastRenderer(self.model, self.image_size, camera)

    def _sample_state(self) -> np.ndarray:
        from dm_control.suite.utils import randomizers

        self.physics.data.qvel[:] = 0.0
        randomizers.randomize_limited_and_rotational_joints(self.physics, self.np_random)
        mujoco.mj_forward(self.model, self.data)
        return self._get_state()

    def _simulate(self, action: np.ndarray) -> None:
        self.data.ctrl[:] = action
        mujoco.mj_step(self.model, self.data, nstep=self.action_repeat)
        mujoco.mj_forward(self.model, self.data)  # positions of the last substep, for the state and the frame

    def _render_frame(self) -> np.ndarray:
        return self._renderer.render(self.data)

    def close(self) -> None:
        """Free the renderer."""
        self._renderer.close()


class PixelGoalPointMassEnv(DMCPixelGoalEnv):
    """
    ``PixelGoalPointMass-v0``: dm_control ``point_mass`` (easy); state = mass ``(x, y)`` in metres, 2-d.

    The mass (radius 0.01 m, 2 px at 64x64 in dm_control's camera) is drawn with radius 0.04 m in yellow, and the
    camera shows the +-0.33 m arena: about 8 px across, and the 0.03 m success radius is about 3 px.
    """

    domain = "point_mass"
    act_dim = 2
    state_dim = 2
    view_half_width = 0.33
    geom_style: ClassVar[dict[str, tuple[float, tuple[float, float, float, float]]]] = {
        "pointmass": (0.04, (1.0, 0.85, 0.1, 1.0)),
    }
    default_pixel_threshold = 0.016

    def _get_state(self) -> np.ndarray:
        return self.data.qpos[:2].copy()

    def _set_state(self, state: np.ndarray) -> None:
        low, high = self.model.jnt_range[:2].T
        self.data.qpos[:2] = np.clip(state, low, high)
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)


class PixelGoalReacherEnv(DMCPixelGoalEnv):
    """
    ``PixelGoalReacher-v0``: dm_control ``reacher`` (easy); state = ``(finger x, y, elbow x, y)`` in metres, 4-d.

    The arm (capsule radius 0.01 m) and finger are drawn thick (0.027 m, 0.032 m) in yellow / green / red,
    and the camera shows +-0.28 m (the arm reaches 0.24 m): links about 6 px wide at 64x64, finger 7 px.
    """

    domain = "reacher"
    act_dim = 2
    state_dim = 4
    view_half_width = 0.28
    geom_style: ClassVar[dict[str, tuple[float, tuple[float, float, float, float]]]] = {
        "root": (0.03, (0.6, 0.6, 0.6, 1.0)),
        "arm": (0.027, (1.0, 0.85, 0.1, 1.0)),
        "hand": (0.027, (0.2, 0.9, 0.3, 1.0)),
        "finger": (0.032, (0.9, 0.1, 0.1, 1.0)),
    }
    default_pixel_threshold = 0.042

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._hand_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self._finger_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "finger")
        # Link lengths from the model: shoulder->elbow and elbow->finger.
        self._upper = float(np.linalg.norm(self.model.body_pos[self._hand_id][:2]))
        self._wrist_range = self.model.jnt_range[1].copy()

    def _get_state(self) -> np.ndarray:
        return np.concatenate([self.data.xpos[self._finger_id][:2], self.data.xpos[self._hand_id][:2]])

    def _set_state(self, state: np.ndarray) -> None:
        # Inverse kinematics: the elbow fixes the shoulder angle, the finger (relative to the elbow) the wrist.
        finger, elbow = state[:2], state[2:]
        shoulder = np.arctan2(elbow[1], elbow[0])
        wrist = np.arctan2(finger[1] - elbow[1], finger[0] - elbow[0]) - shoulder
        wrist = np.clip((wrist + np.pi) % (2 * np.pi) - np.pi, *self._wrist_range)
        self.data.qpos[:2] = shoulder, wrist
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
