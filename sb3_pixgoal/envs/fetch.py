"""FetchReach from pixels: gymnasium-robotics ``FetchReach-v4`` dynamics, a fixed oblique camera, a rendered goal."""

from types import SimpleNamespace
from typing import ClassVar

import numpy as np

from sb3_pixgoal.envs.base import PixelGoalEnv
from sb3_pixgoal.envs.render import FastRenderer, hide_geom, hide_site, mujoco, set_geom_rgba  # mujoco via render.py

# After render.py (imported by the two above), which picks MUJOCO_GL before gymnasium_robotics imports mujoco.
from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv  # isort: skip
from gymnasium_robotics.utils import mujoco_utils  # isort: skip


# Why: each joint getter and setter of gymnasium-robotics 1.4.2 asserts ``model.jnt_type[j] in (mjJNT_HINGE,
# mjJNT_SLIDE)``, and from mujoco 3.12 on an enum no longer equals a numpy int, so the assert fails for every hinge and
# slide joint: FetchReach fails while it is built. FetchReach's joints are all hinges and slides (one qpos and one qvel
# entry each), so its two callers, set_joint_qpos and robot_get_obs, are replaced by the same reads and writes.
def _one_dof_joint(model: mujoco.MjModel, name: str) -> int:
    joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    if joint_id == -1 or int(model.jnt_type[joint_id]) not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
        raise ValueError(f"{name!r} is not a hinge or slide joint of the model")
    return joint_id


def _set_joint_qpos(model: mujoco.MjModel, data: mujoco.MjData, name: str, value: float) -> None:
    data.qpos[model.jnt_qposadr[_one_dof_joint(model, name)]] = value


def _robot_get_obs(model: mujoco.MjModel, data: mujoco.MjData, joint_names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    ids = [_one_dof_joint(model, name) for name in joint_names if name.startswith("robot")]
    return data.qpos[model.jnt_qposadr[ids]], data.qvel[model.jnt_dofadr[ids]]


class _FetchReach(MujocoFetchReachEnv):
    """``MujocoFetchReachEnv`` with the joint helpers above, so it builds and steps on every mujoco of the range."""

    def _initialize_simulation(self) -> None:
        # Runs inside __init__, after MujocoRobotEnv set self._utils and before its first use.
        helpers = {"set_joint_qpos": _set_joint_qpos, "robot_get_obs": _robot_get_obs}
        self._utils = SimpleNamespace(**{**vars(mujoco_utils), **helpers})
        super()._initialize_simulation()


class PixelGoalFetchReachEnv(PixelGoalEnv):
    """
    ``PixelGoalFetchReach-v0``: the Fetch arm must bring its gripper to where it is in the goal image.

    Dynamics are ``MujocoFetchReachEnv`` (``FetchReach-v4``): a 4-d action (gripper xyz delta, 0.05 m per unit,
    plus a gripper dim that is ignored since the gripper is blocked), 20 physics substeps of 2 ms per native step.
    ``action_repeat`` counts native steps (default 1, i.e. 0.04 s; 10 would move the target up to 0.5 m per
    action). The state is the gripper site's 3-d position (m); success radius 0.05. States come from the task's
    goal sampler (initial gripper position + U(-0.15, 0.15)^3): the mocap target is set there and the sim stepped
    until the gripper arrives. The red ``target0`` marker is hidden. The mocap target is kept in a box around the
    sampling region so the gripper stays in view.

    :param image_size: Side ``S`` of the square images, at least 36.
    :param action_repeat: Native FetchReach steps (20 substeps each) per agent action.
    :param episode_length: Agent steps per episode.
    :param distance_threshold: Success radius on the gripper position (default 0.05 m).
    :param pixel_threshold: Changed-pixel fraction threshold of :meth:`compute_reward` (None: calibrated default).
    :param render_mode: None or ``"rgb_array"``.
    """

    act_dim = 4
    state_dim = 3
    default_distance_threshold = 0.05
    default_pixel_threshold = 0.09
    #: Native steps used to move the gripper to a sampled state (0.8 s of sim time).
    settle_steps: ClassVar[int] = 20
    #: Fixed oblique free camera (looking at a point 0.15 m above the initial gripper position): the gripper's
    #: height, depth and side all move it on screen, and the arm's pose disambiguates the rest.
    camera: ClassVar[dict[str, float]] = {"distance": 1.1, "azimuth": 145.0, "elevation": -35.0}

    def __init__(
        self,
        image_size: int = 64,
        action_repeat: int = 1,
        episode_length: int = 50,
        distance_threshold: float | None = None,
        pixel_threshold: float | None = None,
        render_mode: str | None = None,
    ) -> None:
        self._fetch = _FetchReach()
        self.model: mujoco.MjModel = self._fetch.model
        self.data: mujoco.MjData = self._fetch.data
        self.dt = action_repeat * self._fetch.n_substeps * float(self.model.opt.timestep)
        super().__init__(image_size, action_repeat, episode_length, distance_threshold, pixel_threshold, render_mode)

        # Hide the goal marker and the mocap's green cross-hair (both would give the goal away), and colour the
        # gripper red on a dark table so it stands out at 64x64.
        hide_site(self.model, "target0")
        mocap_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "robot0:mocap")
        for geom_id in np.flatnonzero(self.model.geom_bodyid == mocap_body):
            hide_geom(self.model, int(geom_id))
        for name in ("robot0:gripper_link", "robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link"):
            set_geom_rgba(self.model, name, (0.9, 0.1, 0.1, 1.0))
        table_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "table0")
        for geom_id in np.flatnonzero(self.model.geom_bodyid == table_body):
            set_geom_rgba(self.model, int(geom_id), (0.25, 0.3, 0.4, 1.0))
        self._grip_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
        self._center = self._fetch.initial_gripper_xpos.copy()
        # The weld holds the gripper link at the mocap; the grip site sits 2 cm below it.
        link = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "robot0:gripper_link")
        self._site_to_link = self.data.xpos[link] - self.data.site_xpos[self._grip_id]
        self._mocap_low = self._center - np.array([0.25, 0.25, 0.15])
        self._mocap_high = self._center + np.array([0.25, 0.25, 0.25])
        lookat = tuple(self._center + np.array([0.0, 0.0, 0.15]))
        self._renderer = FastRenderer(self.model, self.image_size, {**self.camera, "lookat": lookat})

    def _sample_state(self) -> np.ndarray:
        self._fetch.np_random = self.np_random  # the task's own goal sampler, on our seeded generator
        return self._fetch._sample_goal().copy()

    def _set_state(self, state: np.ndarray) -> None:
        # From FetchReach's reset state, drive the mocap to ``state`` and let the arm follow; deterministic,
        # so the same state always gives the same arm pose and image.
        fetch = self._fetch
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = fetch.initial_time
        self.data.qpos[:] = fetch.initial_qpos
        self.data.qvel[:] = fetch.initial_qvel
        self.data.mocap_pos[0] = np.clip(state + self._site_to_link, self._mocap_low, self._mocap_high)
        self.data.mocap_quat[0] = (1.0, 0.0, 1.0, 0.0)  # FetchReach's fixed gripper orientation
        for _ in range(self.settle_steps):
            mujoco.mj_step(self.model, self.data, nstep=fetch.n_substeps)
            fetch._step_callback()
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _get_state(self) -> np.ndarray:
        return self.data.site_xpos[self._grip_id].copy()

    def _simulate(self, action: np.ndarray) -> None:
        for _ in range(self.action_repeat):
            self._fetch._set_action(action.copy())
            np.clip(self.data.mocap_pos[0], self._mocap_low, self._mocap_high, out=self.data.mocap_pos[0])
            mujoco.mj_step(self.model, self.data, nstep=self._fetch.n_substeps)
            self._fetch._step_callback()  # keeps the fingers closed, then mj_forward

    def _render_frame(self) -> np.ndarray:
        return self._renderer.render(self.data)

    def close(self) -> None:
        """Free the renderers (ours and the wrapped env's)."""
        self._renderer.close()
        self._fetch.close()
