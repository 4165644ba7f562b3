"""Shared logic of the pixel goal envs: spaces, reset with a rendered goal, truncation, the pixel reward."""

# First, before gymnasium_robotics loads mujoco: render.py picks MUJOCO_GL and turns a broken GL backend into a clear error.
import sb3_pixgoal.envs.render  # noqa: I001, F401
from abc import abstractmethod
from typing import Any, ClassVar

import farama_notifications
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

# gymnasium-robotics prints a notice about its Adroit envs (never used here) to stderr on every import.
farama_notifications.notifications.pop("gymnasium_robotics", None)
from gymnasium_robotics.core import GoalEnv  # noqa: E402

from sb3_pixgoal.common.observation_keys import GOAL_KEYS  # noqa: E402
from sb3_pixgoal.diagnostics.true_state import DistanceFn, SuccessFn, state_distance, state_success  # noqa: E402

#: Smallest image side SB3 treats as an image (``NatureCNN`` needs 36x36).
MIN_IMAGE_SIZE = 36
#: A pixel counts as changed when some channel differs by more than this many intensity levels (of 255).
PIXEL_TOLERANCE = 25
#: Keys accepted in ``reset(options=...)``.
RESET_OPTIONS = ("goal_state", "start_state")


class PixelGoalEnv(GoalEnv):
    """
    Base class of goal-reaching-from-pixels envs (a ``gymnasium_robotics`` ``GoalEnv``).

    Observations are ``Dict(observation, achieved_goal, desired_goal)`` of channel-first ``uint8`` images
    ``(3, S, S)``; ``achieved_goal`` is the current frame and ``desired_goal`` a rendering of a random valid
    state, fixed for the episode. The true state lives in ``info`` (``state``, ``goal_state``, ``distance``,
    ``is_success``) for evaluation only. Episodes truncate after ``episode_length`` steps and never terminate.

    ``info["distance"]`` is :attr:`distance_fn` of (state, goal state), by default the L2 norm of their difference,
    and ``info["is_success"]`` is ``distance < distance_threshold``, unless a subclass sets :attr:`success_fn`,
    which then decides success alone (see :class:`~sb3_pixgoal.envs.wrapper.PixelGoalDMCEnv`).
    :meth:`compute_distance` and :meth:`compute_success` give both on batches of states.

    Subclasses implement :meth:`_sample_state`, :meth:`_set_state`, :meth:`_get_state`, :meth:`_simulate`
    and :meth:`_render_frame`, and set ``act_dim``, ``state_dim``, ``default_distance_threshold``,
    ``default_pixel_threshold`` and ``dt``.

    :param image_size: Side ``S`` of the square images, at least 36.
    :param action_repeat: Number of control steps each agent action is applied for.
    :param episode_length: Agent steps per episode; ``truncated`` is True at exactly the last one.
    :param distance_threshold: Success radius ``eps`` on the true state (None: the env's default).
    :param pixel_threshold: Fraction of changed pixels below which :meth:`compute_reward` counts a frame as
        reaching the goal image (None: the env's calibrated default).
    :param render_mode: None or ``"rgb_array"`` (returns the current frame, channel-last).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}
    act_dim: int
    state_dim: int
    default_distance_threshold: float
    default_pixel_threshold: float
    dt: float
    #: The distance of ``info["distance"]``, vectorised (None: the L2 norm of state minus goal state).
    distance_fn: DistanceFn | None = None
    #: Success on one state, deciding ``is_success`` where set (None: ``distance < distance_threshold``).
    success_fn: SuccessFn | None = None
    #: Distance at which ``reward_fn="oracle_dense"`` reaches -1 (None: the env has none; the buffer then needs one).
    distance_scale: float | None = None
    #: Whether observations are rendered; False leaves the frames black, for a policy on the true state
    #: (:class:`~sb3_pixgoal.envs.true_state.TrueStateGoalEnv`), which never reads them.
    render_frames: bool = True

    def __init__(
        self,
        image_size: int = 64,
        action_repeat: int = 10,
        episode_length: int = 50,
        distance_threshold: float | None = None,
        pixel_threshold: float | None = None,
        render_mode: str | None = None,
    ) -> None:
        if int(image_size) != image_size or image_size < MIN_IMAGE_SIZE:
            raise ValueError(
                f"image_size must be an integer >= {MIN_IMAGE_SIZE} (SB3's smallest image), got {image_size}: "
                f"pass e.g. image_size=64"
            )
        if action_repeat < 1 or episode_length < 1:
            raise ValueError(f"action_repeat and episode_length must be >= 1, got {action_repeat} and {episode_length}")
        if distance_threshold is not None and not (np.isfinite(distance_threshold) and distance_threshold > 0):
            raise ValueError(
                f"distance_threshold={distance_threshold}: the success radius on the true state must be > 0 "
                f"(None: the env's default, {self.default_distance_threshold})."
            )
        if pixel_threshold is not None and not 0.0 < pixel_threshold <= 1.0:
            raise ValueError(
                f"pixel_threshold={pixel_threshold}: a fraction of changed pixels lies in (0, 1] "
                f"(None: the env's default, {self.default_pixel_threshold})."
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.image_size = int(image_size)
        self.action_repeat = int(action_repeat)
        self.episode_length = int(episode_length)
        self.distance_threshold = float(self.default_distance_threshold if distance_threshold is None else distance_threshold)
        self.pixel_threshold = float(self.default_pixel_threshold if pixel_threshold is None else pixel_threshold)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / self.dt))}

        image = spaces.Box(0, 255, (3, self.image_size, self.image_size), np.uint8)
        self.observation_space = spaces.Dict({key: image for key in GOAL_KEYS})
        self.action_space = spaces.Box(-1.0, 1.0, (self.act_dim,), np.float32)

        self._frame = np.zeros(image.shape, np.uint8)
        self._goal_frame = np.zeros(image.shape, np.uint8)
        self._goal_state = np.zeros(self.state_dim)
        self._elapsed_steps = 0
        self._reset_done = False

    # Simulator hooks, one per subclass.
    @abstractmethod
    def _sample_state(self) -> np.ndarray:
        """Draw a random valid state with ``self.np_random`` (the task's own initial-state sampler)."""

    def _sample_goal_state(self) -> np.ndarray:
        """Draw a goal state; by default as a start is drawn (:meth:`_sample_state`)."""
        return self._sample_state()

    @abstractmethod
    def _set_state(self, state: np.ndarray) -> None:
        """Put the simulator at rest in ``state`` (as close as it can get)."""

    @abstractmethod
    def _get_state(self) -> np.ndarray:
        """The current true state, in the units of ``info["state"]``."""

    @abstractmethod
    def _simulate(self, action: np.ndarray) -> None:
        """Apply a clipped action for ``action_repeat`` control steps."""

    @abstractmethod
    def _render_frame(self) -> np.ndarray:
        """Render the current state as a ``(3, S, S)`` ``uint8`` array."""

    def _render_goal_frame(self) -> np.ndarray:
        """Render the goal image of the state just set (by default as any frame)."""
        return self._render_frame()

    def state_observation(self) -> np.ndarray:
        """
        :return: What a policy on the true state observes: by default the state of ``info["state"]``; a subclass
            adds what that state leaves out of the dynamics (velocities).
        """
        return self._get_state()

    def _check_state(self, name: str, value: Any) -> np.ndarray:
        state = np.asarray(value, dtype=np.float64)
        if state.shape != (self.state_dim,) or not np.all(np.isfinite(state)):
            raise ValueError(f"reset option {name!r} must be a finite array of shape ({self.state_dim},) like info['state']")
        return state

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """
        Render a goal from a random (or given) state, then start from another random (or given) state.

        :param seed: Seed for ``self.np_random``; the same seed gives the same goal and start images.
        :param options: Optional ``goal_state`` and/or ``start_state`` arrays, in the units of ``info["state"]``.
        :return: The first observation and its info.
        """
        options = {} if options is None else dict(options)
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"Unknown reset option(s) {unknown}; accepted keys are {list(RESET_OPTIONS)}")
        super().reset(seed=seed)

        goal = options.get("goal_state")
        self._set_state(self._sample_goal_state() if goal is None else self._check_state("goal_state", goal))
        self._goal_state = self._get_state()
        if self.render_frames:
            self._goal_frame = self._render_goal_frame()

        start = options.get("start_state")
        self._set_state(self._sample_state() if start is None else self._check_state("start_state", start))
        if self.render_frames:
            self._frame = self._render_frame()
        self._elapsed_steps = 0
        self._reset_done = True
        return self._get_obs(), self._get_info()

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """
        Apply ``action`` for ``action_repeat`` control steps.

        :param action: An array of shape ``(act_dim,)``; values outside [-1, 1] are clipped, NaN is an error.
        :return: observation, reward (from :meth:`compute_reward`), terminated (always False), truncated, info.
        """
        if not self._reset_done:
            # gymnasium's OrderEnforcing check, which gym.make does not add to these envs (see sb3_pixgoal.envs).
            raise ResetNeeded("Cannot call env.step() before calling env.reset()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape} (one action, no batch), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action contains NaN or inf: {action}; check the policy output")
        self._simulate(np.clip(action, -1.0, 1.0))
        if self.render_frames:
            self._frame = self._render_frame()
        self._elapsed_steps += 1

        obs, info = self._get_obs(), self._get_info()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        terminated = bool(self.compute_terminated(obs["achieved_goal"], obs["desired_goal"], info))
        truncated = bool(self.compute_truncated(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, info

    def _get_obs(self) -> dict[str, np.ndarray]:
        # Separate copies: callers (buffers, wrappers) may keep or modify what they get.
        frame, goal = self._frame, self._goal_frame
        return {"observation": frame.copy(), "achieved_goal": frame.copy(), "desired_goal": goal.copy()}

    def _get_info(self) -> dict[str, Any]:
        state, goal_state = self._get_state(), self._goal_state.copy()
        if self.distance_fn is None:
            distance = float(np.linalg.norm(state - goal_state))
        else:
            distance = float(self.compute_distance(state[None], goal_state[None])[0])
        success = distance < self.distance_threshold if self.success_fn is None else self.success_fn(state, goal_state)
        return {"state": state, "goal_state": goal_state, "distance": distance, "is_success": bool(success)}

    def compute_distance(self, states: np.ndarray, goal_states: np.ndarray) -> np.ndarray:
        """
        :param states: True states ``(N, state_dim)``, as ``info["state"]``.
        :param goal_states: Goal states ``(N, state_dim)``.
        :return: ``info["distance"]`` of each pair, ``(N,)``.
        """
        return state_distance(np.asarray(states, np.float64), np.asarray(goal_states, np.float64), self.distance_fn)

    def compute_success(self, states: np.ndarray, goal_states: np.ndarray) -> np.ndarray:
        """
        :param states: True states ``(N, state_dim)``, as ``info["state"]``.
        :param goal_states: Goal states ``(N, state_dim)``.
        :return: ``info["is_success"]`` of each pair, ``(N,)`` bool.
        """
        states, goal_states = np.asarray(states, np.float64), np.asarray(goal_states, np.float64)
        distance = self.compute_distance(states, goal_states)
        return state_success(states, goal_states, distance, self.distance_threshold, self.success_fn)

    def changed_pixel_fraction(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """
        Fraction of pixels where some channel differs by more than ``PIXEL_TOLERANCE`` (25 of 255).

        :param achieved_goal: Images ``(3, S, S)`` or ``(N, 3, S, S)``, ``uint8``.
        :param desired_goal: Images of the same shape.
        :return: Fractions in [0, 1], shape ``()`` or ``(N,)``.
        """
        diff = np.abs(np.asarray(achieved_goal, dtype=np.int16) - np.asarray(desired_goal, dtype=np.int16))
        return (diff.max(axis=-3) > PIXEL_TOLERANCE).mean(axis=(-2, -1))

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """
        Sparse pixel-space reward, vectorized: 0 where the fraction of changed pixels (some channel differs by
        more than 25/255) is below ``pixel_threshold``, else -1. It reads only the images, so it stays valid
        under HER relabelling; ``info`` is ignored.

        :param achieved_goal: Images ``(3, S, S)`` or ``(N, 3, S, S)``, ``uint8``.
        :param desired_goal: Images of the same shape.
        :param info: Unused (the info dict or an array of them).
        :return: ``float32`` rewards in {-1, 0}, shape ``()`` or ``(N,)``.
        """
        return -(self.changed_pixel_fraction(achieved_goal, desired_goal) >= self.pixel_threshold).astype(np.float32)

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """
        Never terminate: reaching the goal is not the end (HER's stored dones would go stale).

        :param achieved_goal: Current frame(s).
        :param desired_goal: Goal frame(s).
        :param info: Unused.
        :return: False.
        """
        return False

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """
        Time limit: True at exactly the ``episode_length``-th step (and after).

        :param achieved_goal: Current frame(s), unused.
        :param desired_goal: Goal frame(s), unused.
        :param info: Unused.
        :return: Whether the episode is truncated.
        """
        return self._elapsed_steps >= self.episode_length

    def render(self) -> np.ndarray:
        """
        :return: The current frame, channel-last ``(S, S, 3)`` (for videos).
        """
        return np.ascontiguousarray(self._frame.transpose(1, 2, 0))
