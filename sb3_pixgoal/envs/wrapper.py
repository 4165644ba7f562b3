"""Any dm_control task as a pixel goal env: ``PixelGoalWrapper(env)`` and ``gym.make("PixelGoalDMC-v0", ...)``."""

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sb3_pixgoal.diagnostics.true_state import DistanceFn, SuccessFn
from sb3_pixgoal.envs.base import PixelGoalEnv
from sb3_pixgoal.envs.render import FastRenderer, gl_error, hide_geom, mujoco  # mujoco via render.py: it checks GL

#: ``state_fn(physics) -> state``: the true state that success is measured on.
StateFn = Callable[[Any], np.ndarray]
#: ``set_state_fn(physics, state)``: put the physics in a state of ``state_fn``'s units.
SetStateFn = Callable[[Any, np.ndarray], None]
#: ``sample_state_fn(physics, random)``: draw a random state into ``physics`` with the ``np.random.Generator`` ``random``.
SampleStateFn = Callable[[Any, np.random.Generator], None]
#: Success radius on the default state's L2 distance (joint positions, radians and metres) when none is given.
DEFAULT_DISTANCE_THRESHOLD = 0.1
#: Changed-pixel fraction of the env's own sparse pixel reward (the encoder labels the rewards ContrastiveTD3 uses).
DEFAULT_PIXEL_THRESHOLD = 0.02


def free_joint_translation(model: "mujoco.MjModel") -> np.ndarray:
    """
    :param model: A MuJoCo model.
    :return: A boolean mask over ``qpos``: True at the three translation coordinates of each free joint.
    """
    mask = np.zeros(model.nq, bool)
    for joint in np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE):
        address = model.jnt_qposadr[joint]
        mask[address : address + 3] = True
    return mask


def dm_control_env(env: Any) -> Any:
    """The ``dm_control.rl.control.Environment`` of a shimmy env, a dm_control env, or a (domain, task) pair."""
    try:
        from dm_control import suite
        from dm_control.rl import control
    except ImportError as error:
        raise gl_error("import dm_control", error) from error
    if isinstance(env, tuple) and len(env) == 2 and all(isinstance(name, str) for name in env):
        if env not in suite.ALL_TASKS:
            domains = sorted({domain for domain, _ in suite.ALL_TASKS})
            raise ValueError(
                f"dm_control's suite has no task {env}: give a (domain, task) pair of dm_control.suite.ALL_TASKS, "
                f"with a domain among {domains}."
            )
        return suite.load(*env)
    inner = getattr(getattr(env, "unwrapped", env), "_env", env)  # shimmy's DmControlCompatibilityV0 keeps it there
    if not isinstance(inner, control.Environment):
        raise TypeError(
            f"PixelGoalWrapper wraps a dm_control task, not {type(getattr(env, 'unwrapped', env)).__name__}: give "
            "gym.make('dm_control/DOMAIN-TASK-v0'), "
            "a dm_control.rl.control.Environment (e.g. dm_control.suite.load(domain, task)) or a (domain, task) pair."
        )
    return inner


class PixelGoalDMCEnv(PixelGoalEnv):
    """
    A dm_control task as a goal-reaching-from-pixels env (see :class:`~sb3_pixgoal.envs.base.PixelGoalEnv`). It owns
    the dm_control env: ``env.unwrapped`` is this env, and SB3's HER finds :meth:`compute_reward` on it.

    Goals and starts are states drawn inside ``physics.reset_context()`` by the task's own ``initialize_episode``, with
    a generator seeded from ``self.np_random`` (so ``reset(seed=...)`` is deterministic), or by ``sample_state_fn``,
    then put at rest; or goals from ``goal_states``. The task's reward and termination are not used: episodes truncate after
    ``episode_length`` agent steps.

    :param env: The dm_control env (``dm_control.rl.control.Environment``).
    :param camera: A camera of the model, by name or id, or free-camera fields (``lookat``, ``distance``, ``azimuth``,
        ``elevation``).
    :param image_size: Side of the square frames, at least 36.
    :param action_repeat: Control steps of the task per agent action.
    :param episode_length: Agent steps per episode.
    :param state_fn: The true state of ``info["state"]``, measured on ``physics``; default: ``qpos`` without the
        free joints' translation.
    :param set_state_fn: Puts ``physics`` in a state of ``state_fn``'s units; needed with a ``state_fn`` for
        ``goal_states`` and the ``reset`` options (the default state has its own).
    :param success_fn: ``success_fn(state, goal_state) -> bool``, which then decides ``info["is_success"]`` alone:
        ``distance < distance_threshold`` need not agree with it. Prefer a ``distance_fn`` with its
        ``distance_threshold``, so that they agree; default: the distance below ``distance_threshold``.
    :param distance_threshold: Success radius on the distance (default 0.1).
    :param distance_fn: ``info["distance"]``, vectorised: ``distance_fn(states, goal_states) -> distances`` over
        leading axes (``(..., D), (..., D) -> (...)``); picklable (module-level), as the replay buffer keeps it for
        the oracle reward. Default: the L2 norm of state minus goal state.
    :param distance_scale: Distance at which ``reward_fn="oracle_dense"`` reaches -1 (None: none set).
    :param goal_states: A fixed list of goal states (of ``state_fn``'s units), drawn from uniformly; None draws goals as
        starts are drawn.
    :param hide_geoms: Geoms not drawn (the task's target markers, which would give the goal away).
    :param geom_style: Visual-only geom styles, ``name -> (radius or None, rgba)``, for contrast in small frames.
    :param pixel_threshold: Changed-pixel fraction of :meth:`compute_reward` (default 0.02).
    :param render_mode: None or ``"rgb_array"``.
    :param goal_settle_steps: Control steps with a zero action between setting a goal state and rendering it (the
        goal state stays the one set), so that a pose held by contacts looks as it will when reached.
    :param sample_state_fn: ``sample_state_fn(physics, random)`` draws a state into ``physics`` with ``random``, the
        env's ``np.random.Generator`` (``self.np_random``); default: the task's ``initialize_episode``, which draws
        from a ``RandomState`` seeded from that generator.
    """

    default_distance_threshold = DEFAULT_DISTANCE_THRESHOLD
    default_pixel_threshold = DEFAULT_PIXEL_THRESHOLD

    def __init__(
        self,
        env: Any,
        camera: str | int | dict[str, Any] = 0,
        image_size: int = 64,
        action_repeat: int = 2,
        episode_length: int = 50,
        state_fn: StateFn | None = None,
        set_state_fn: SetStateFn | None = None,
        success_fn: SuccessFn | None = None,
        distance_threshold: float | None = None,
        goal_states: Sequence[np.ndarray] | None = None,
        hide_geoms: Sequence[str] = (),
        geom_style: dict[str, tuple[float | None, tuple[float, float, float, float]]] | None = None,
        pixel_threshold: float | None = None,
        render_mode: str | None = None,
        goal_settle_steps: int = 0,
        sample_state_fn: SampleStateFn | None = None,
        distance_fn: DistanceFn | None = None,
        distance_scale: float | None = None,
    ) -> None:
        if distance_scale is not None and not (np.isfinite(distance_scale) and distance_scale > 0):
            raise ValueError(f"distance_scale={distance_scale}: the dense oracle's scale must be > 0 (None: none).")
        if goal_settle_steps < 0:
            raise ValueError(f"goal_settle_steps={goal_settle_steps} must be >= 0.")
        self.goal_settle_steps = goal_settle_steps
        self._dm_env = env
        self.physics = env.physics
        self.task = env.task
        self.model: mujoco.MjModel = self.physics.model.ptr
        self.data: mujoco.MjData = self.physics.data.ptr
        self._kept_qpos = ~free_joint_translation(self.model)
        self._state_fn: StateFn = state_fn or self._joint_positions
        self._set_state_fn = set_state_fn or (self._set_joint_positions if state_fn is None else None)
        self.success_fn = success_fn
        self.distance_fn = distance_fn
        self.distance_scale = None if distance_scale is None else float(distance_scale)
        self._sample_state_fn = sample_state_fn
        minimum, maximum = (np.asarray(bound, np.float64) for bound in (env.action_spec().minimum, env.action_spec().maximum))
        self._action_low, self._action_high = (np.broadcast_to(bound, env.action_spec().shape) for bound in (minimum, maximum))
        self.act_dim = int(np.prod(env.action_spec().shape))
        self.state_dim = int(np.asarray(self._state_fn(self.physics)).size)
        self._n_sub_steps = round(env.control_timestep() / self.physics.timestep())
        self.dt = action_repeat * env.control_timestep()
        super().__init__(image_size, action_repeat, episode_length, distance_threshold, pixel_threshold, render_mode)
        self.goal_states = None if goal_states is None else [self._check_state("goal_states", g) for g in goal_states]
        if self.goal_states is not None and (not self.goal_states or self._set_state_fn is None):
            raise ValueError("goal_states needs at least one state, and a set_state_fn with a custom state_fn.")
        for name in hide_geoms:
            hide_geom(self.model, self._geom_id(name))
        for name, (radius, rgba) in (geom_style or {}).items():
            geom_id = self._geom_id(name)
            if radius is not None:
                self.model.geom_size[geom_id, 0] = radius
            self.model.geom_matid[geom_id] = -1
            self.model.geom_rgba[geom_id] = rgba
        if not isinstance(camera, dict):
            camera = self._camera_id(camera)
        self._renderer = FastRenderer(self.model, self.image_size, camera)
        self._drawn: np.ndarray | None = None

    def _joint_positions(self, physics: Any) -> np.ndarray:
        """The default state: ``qpos`` without the free joints' translation (where a body is, not how it is posed)."""
        return physics.data.qpos[self._kept_qpos].copy()

    def _set_joint_positions(self, physics: Any, state: np.ndarray) -> None:
        physics.data.qpos[self._kept_qpos] = state

    def _geom_id(self, name: str) -> int:
        geom_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if geom_id < 0:
            names = [self.model.geom(i).name for i in range(self.model.ngeom) if self.model.geom(i).name]
            raise ValueError(f"The model has no geom {name!r}; its named geoms are {names}.")
        return geom_id

    def _camera_id(self, camera: str | int) -> int:
        names = [self.model.camera(i).name for i in range(self.model.ncam)]
        camera_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera) if isinstance(camera, str) else camera
        if not (isinstance(camera_id, int | np.integer) and 0 <= camera_id < self.model.ncam):
            raise ValueError(
                f"The model has no camera {camera!r}: give one of its cameras by id (0-{self.model.ncam - 1}) or name "
                f"({names}), or free-camera fields as a dict (lookat, distance, azimuth, elevation)."
            )
        return int(camera_id)

    def _sample_goal_state(self) -> np.ndarray:
        if self.goal_states is None:
            return self._sample_state()
        return self.goal_states[int(self.np_random.integers(len(self.goal_states)))]

    def _sample_state(self) -> np.ndarray:
        with self.physics.reset_context():
            if self._sample_state_fn is not None:
                self._sample_state_fn(self.physics, self.np_random)
            else:  # the task draws from its own generator: seed it from the env's, so that reset(seed) fixes the draw
                self.task._random = np.random.RandomState(int(self.np_random.integers(2**31)))
                self.task.initialize_episode(self.physics)
        self._drawn = self._get_state()
        return self._drawn

    def _set_state(self, state: np.ndarray) -> None:
        if state is not self._drawn:  # the physics already holds a state it just drew
            if self._set_state_fn is None:
                raise ValueError("goal_state and start_state need a set_state_fn with a custom state_fn.")
            self._set_state_fn(self.physics, state)
        self._drawn = None
        self.physics.data.qvel[:] = 0.0
        self.physics.forward()

    def _get_state(self) -> np.ndarray:
        return np.asarray(self._state_fn(self.physics), dtype=np.float64).reshape(-1)

    def state_observation(self) -> np.ndarray:
        """
        :return: The true state and the joint velocities (``qvel``): the state alone does not fix the dynamics.
        """
        return np.concatenate([self._get_state(), self.physics.data.qvel])

    def _simulate(self, action: np.ndarray) -> None:
        control = self._action_low + (action + 1.0) / 2.0 * (self._action_high - self._action_low)
        for _ in range(self.action_repeat):
            self.task.before_step(control, self.physics)
            self.physics.step(self._n_sub_steps)
            self.task.after_step(self.physics)

    def _render_frame(self) -> np.ndarray:
        return self._renderer.render(self.data)

    def _render_goal_frame(self) -> np.ndarray:
        for _ in range(self.goal_settle_steps):
            self.task.before_step(np.zeros(self._dm_env.action_spec().shape), self.physics)
            self.physics.step(self._n_sub_steps)
            self.task.after_step(self.physics)
        return self._render_frame()

    def close(self) -> None:
        """Free the renderer."""
        self._renderer.close()


def PixelGoalWrapper(env: Any, **kwargs: Any) -> PixelGoalDMCEnv:
    """
    Turn a dm_control task into a pixel goal env.

    >>> env = PixelGoalWrapper(gym.make("dm_control/finger-spin-v0"))  # doctest: +SKIP

    :param env: A shimmy env (``gym.make("dm_control/<domain>-<task>-v0")``), a ``dm_control.rl.control.Environment``
        or a ``(domain, task)`` pair of ``dm_control.suite``.
    :param kwargs: Options of :class:`PixelGoalDMCEnv`.
    :return: The pixel goal env, which owns the dm_control env.
    """
    return PixelGoalDMCEnv(dm_control_env(env), **kwargs)


def make_pixel_goal_dmc(domain: str, task: str, **kwargs: Any) -> PixelGoalDMCEnv:
    """
    Entry point of ``gym.make("PixelGoalDMC-v0", domain=..., task=..., **options)``.

    :param domain: A dm_control suite domain.
    :param task: One of its tasks.
    :param kwargs: Options of :class:`PixelGoalDMCEnv`.
    :return: The pixel goal env.
    """
    return PixelGoalWrapper((domain, task), **kwargs)
