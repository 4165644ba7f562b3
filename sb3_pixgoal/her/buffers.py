"""
Memory-light HER replay buffer for goal-reaching from pixels, with rewards from a latent encoder.

Paper: Algorithm 3 and section III.C (HER with rewards relabelled by the contrastive encoder);
HER: https://arxiv.org/abs/1707.01495
"""

import warnings
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.her.goal_selection_strategy import KEY_TO_GOAL_STRATEGY, GoalSelectionStrategy

try:
    import psutil
except ImportError:  # optional, as in SB3
    psutil = None

from sb3_pixgoal.common.encoders import check_goal_image_space
from sb3_pixgoal.common.observation_keys import GOAL_KEYS
from sb3_pixgoal.diagnostics.true_state import state_distance, state_success
from sb3_pixgoal.her.goal_mix import GoalMix, make_goal_mix
from sb3_pixgoal.her.labellers import (
    EncodeFn,
    RewardBatch,
    RewardLabeller,
    RewardLabels,
    RewardStats,
    make_labeller,
)
from sb3_pixgoal.her.n_step import check_n_steps, n_step_return, n_step_window
from sb3_pixgoal.her.rewards import RewardFn

#: The observation keys, all uint8 (C, H, W) frames.
IMAGE_KEYS = GOAL_KEYS


class EncoderHerSamples(NamedTuple):
    """
    A minibatch from :class:`EncoderHerReplayBuffer`.

    ``observations["achieved_goal"]`` is the same tensor as ``observations["observation"]`` (likewise for
    ``next_observations``), and ``desired_goal`` is the same tensor in both dicts: do not modify them in place.

    :param observations: uint8 frames ``(B, C, H, W)`` for ``observation``, ``achieved_goal``, ``desired_goal``
        (and a subclass's :attr:`~EncoderHerReplayBuffer.extra_image_keys`)
    :param actions: Actions ``(B, action_dim)``
    :param next_observations: Same keys as ``observations``, for the next step (goal unchanged)
    :param dones: ``done * (1 - timeout)``, shape ``(B, 1)``
    :param rewards: Rewards ``(B, 1)`` float32
    :param next_latents: Encoder latents of ``next_observations["observation"]`` used for the reward,
        ``None`` for ``oracle`` / ``env`` rewards
    :param goal_latents: Encoder latents of ``desired_goal`` used for the reward, ``None`` for ``oracle`` / ``env``
    :param discounts: ``gamma ** k`` of each n-step return ``(B, 1)``, None for one-step targets (as SB3's samples)
    :param reward_stats: Statistics of ``rewards``, computed when read (:meth:`RewardStats.as_dict`)
    """

    observations: dict[str, th.Tensor]
    actions: th.Tensor
    next_observations: dict[str, th.Tensor]
    dones: th.Tensor
    rewards: th.Tensor
    next_latents: th.Tensor | None = None
    goal_latents: th.Tensor | None = None
    discounts: th.Tensor | None = None
    reward_stats: RewardStats | None = None


class Transitions(NamedTuple):
    """
    Where a sampled batch lies in the buffer: its first ``n_real`` transitions keep their goal. A subclass that
    gathers more frames or assembles other samples (``_gather_extra_frames``, ``_assemble``) is given one.
    """

    batch_indices: np.ndarray
    env_indices: np.ndarray
    t: np.ndarray  # positions in their episodes
    slots: np.ndarray
    n_real: int
    goal_t: np.ndarray  # of relabelled transitions: the position whose next frame is the new goal
    goal_batch_indices: np.ndarray
    goal_env_indices: np.ndarray  # the env of each goal's episode: another episode's for a goal mix's random goals
    goal_slots: np.ndarray


def _lookup_env_attr(env: Any, name: str) -> Any:
    """
    :param env: A VecEnv, a gymnasium env or None
    :param name: An attribute of the (first, unwrapped) env
    :return: Its value, or None if the env has none
    """
    if env is None:
        return None
    if isinstance(env, VecEnv):
        # has_attr first: a failing get_attr kills a SubprocVecEnv worker
        return env.get_attr(name, indices=[0])[0] if env.has_attr(name) else None
    return getattr(getattr(env, "unwrapped", env), name, None)


def _lookup_distance_threshold(env: Any) -> float | None:
    """
    :param env: A VecEnv, a gymnasium env or None
    :return: The env's ``distance_threshold`` attribute, or None if it has none
    """
    value = _lookup_env_attr(env, "distance_threshold")
    return None if value is None else float(value)


def _differs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """
    :return: Per leading index, whether ``a`` and ``b`` differ anywhere
    """
    return (a != b).reshape(len(a), -1).any(axis=1)


class EncoderHerReplayBuffer(HerReplayBuffer):
    """
    HER replay buffer for pixel goals that stores each frame once and labels rewards with an encoder.

    Storage: one ring of frames ``(buffer_size // n_envs, n_envs, C, H, W)`` holding ``observation`` of each
    transition, plus, per episode, one goal frame and one final frame (the next observation of the last step)
    in growable slot arrays whose slots are reused once their episode is overwritten in the ring.
    Next observations, achieved goals and relabelled goals are indices into those frames. This needs
    ``achieved_goal == observation`` and a ``desired_goal`` constant within an episode, both checked in ``add()``.
    A subclass may rebuild further frames of each sample from the ring (:attr:`extra_image_keys`,
    :meth:`_gather_extra_frames`).
    An observation that does not continue the previous ``next_obs`` of an unfinished episode (an env reset the
    buffer was not told about, e.g. a second ``learn()``) truncates that episode, with a warning.

    Rewards of real and relabelled transitions come from its ``labeller``
    (:mod:`sb3_pixgoal.her.labellers`): by default ``reward_fn`` applied to the reward encoder's latents of
    (next frame, goal frame), attached with :meth:`set_reward_latents` before sampling.
    ``reward_fn="oracle"`` is the env's true success as 0 / -1 instead, ``reward_fn="oracle_dense"`` minus the env's
    distance over ``distance_scale``, clipped to ``[-1, 0]``; ``reward_fn="env"`` behaves like SB3's HerReplayBuffer.

    True states: if the first ``add()`` has ``"state"`` (state after the step, i.e. of the next frame) and
    ``"goal_state"`` in every info, both are stored; they feed the oracle rewards and the agreement
    statistics in each batch's ``reward_stats``. True success there is the env's own, as its ``info["is_success"]``:
    its ``success_fn`` where it has one, else its distance (its ``distance_fn``, by default the L2 norm of the
    states' difference) below ``distance_threshold``. The buffer reads ``distance_fn``, ``success_fn``,
    ``distance_threshold`` and ``distance_scale`` from ``env`` once, at construction, and pickles them (a buffer
    loaded without an env keeps them).

    Observations are never normalized (uint8 frames); ``env`` (VecNormalize) in :meth:`sample` only normalizes
    ``env`` rewards, as upstream. Episodes must be shorter than ``buffer_size // n_envs`` steps.

    :param buffer_size: Max number of transitions in the buffer
    :param observation_space: Dict of uint8 channel-first image Boxes ``observation``, ``achieved_goal``,
        ``desired_goal``, all of the same shape
    :param action_space: Action space
    :param env: The training environment (used for ``reward_fn="env"`` and to read the true success: its
        ``distance_fn``, ``success_fn``, ``distance_threshold`` and ``distance_scale``)
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Must be False: frames are already stored once
    :param handle_timeout_termination: Handle timeout termination (due to timelimit) separately and treat the
        task as infinite horizon task. https://github.com/DLR-RM/stable-baselines3/issues/284
    :param n_sampled_goal: Number of virtual transitions to create per real transition, by sampling new goals
    :param goal_selection_strategy: Strategy for sampling goals for replay: ``future``, ``final`` or ``episode``
    :param copy_info_dict: Whether to store infos (without ``terminal_observation``) and pass copies of them to
        ``compute_reward()`` for ``reward_fn="env"``
    :param reward_fn: A name from :data:`sb3_pixgoal.her.rewards.REWARD_FNS` (default ``"cosine_sqrt_dense"``),
        ``"oracle"``, ``"oracle_dense"``, ``"env"``, a picklable callable ``(next_latents, goal_latents) -> rewards``
        in ``[-1, 0]``, or a :class:`~sb3_pixgoal.her.labellers.RewardLabeller`
    :param reward_eps: Threshold of a sparse latent reward (None: its default); also sets the
        decision threshold of the agreement statistics (see ``reward_decision_threshold``)
    :param distance_threshold: Success radius on the env's distance for the oracle reward and the agreement
        statistics; None reads ``distance_threshold`` from ``env`` if it has one
    :param distance_scale: Distance at which ``reward_fn="oracle_dense"`` reaches -1; None reads ``distance_scale``
        from ``env`` if it has one
    :param goal_mix: Where ``future`` relabelled goals come from (:func:`~sb3_pixgoal.her.goal_mix.make_goal_mix`):
        the transition's own next frame, a later one of its episode (uniform or geometric) or any frame of the buffer;
        None is HER's ``future``
    :param n_steps: Steps of the returns (1: one-step targets). The rewards of the n steps are all labelled against
        the sample's goal, in one batched labeller call of ``batch_size * n_steps`` transitions
    :param gamma: Discount of the n-step returns (``ContrastiveTD3`` passes its ``gamma``)
    """

    env: VecEnv | None
    labeller: RewardLabeller
    #: Image keys of the observation space beyond :data:`GOAL_KEYS` that a subclass rebuilds, one sampled frame each
    extra_image_keys: ClassVar[tuple[str, ...]] = ()
    #: Arrays indexed by ring position (first axis ``buffer_size``)
    _RING_ARRAYS = (
        "frames", "actions", "rewards", "dones", "timeouts", "ep_slot", "infos", "ep_start", "ep_length", "next_states",
    )  # fmt: skip

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        env: VecEnv | None,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_sampled_goal: int = 4,
        goal_selection_strategy: GoalSelectionStrategy | str = "future",
        copy_info_dict: bool = False,
        *,
        reward_fn: str | RewardFn | RewardLabeller = "cosine_sqrt_dense",
        reward_eps: float | None = None,
        distance_threshold: float | None = None,
        distance_scale: float | None = None,
        goal_mix: GoalMix | dict[str, Any] | None = None,
        n_steps: int = 1,
        gamma: float = 0.99,
    ):
        self.frame_shape = check_goal_image_space(observation_space, self.extra_image_keys)
        if optimize_memory_usage:
            raise ValueError("EncoderHerReplayBuffer already stores each frame once: use optimize_memory_usage=False")
        # Skip DictReplayBuffer.__init__: it would allocate obs and next_obs arrays for every key
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs=n_envs)
        self.buffer_size = max(buffer_size // n_envs, 1)
        if self.buffer_size < 2:
            raise ValueError(f"buffer_size // n_envs must be at least 2, got {self.buffer_size}")
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        size = (self.buffer_size, self.n_envs)

        # Ring storage, as DictReplayBuffer, but one frame per transition
        self.frames = np.zeros((*size, *self.frame_shape), dtype=np.uint8)
        self.actions = np.zeros((*size, self.action_dim), dtype=self._maybe_cast_dtype(action_space.dtype))
        self.rewards = np.zeros(size, dtype=np.float32)
        self.dones = np.zeros(size, dtype=np.float32)
        self.timeouts = np.zeros(size, dtype=np.float32)
        # np.zeros is lazy, so warn now rather than fail late (DictReplayBuffer's check, with the right size)
        if psutil is not None and self.frames.nbytes > psutil.virtual_memory().available:
            warnings.warn(
                "This system does not have apparently enough memory to store the complete replay buffer "
                f"{self.frames.nbytes / 1e9:.2f}GB > {psutil.virtual_memory().available / 1e9:.2f}GB"
            )
        # Per-episode slot of every transition: index into goal_frames / final_frames / goal_states
        self.ep_slot = np.full(size, -1, dtype=np.int32)
        self.goal_frames = np.zeros((0, *self.frame_shape), dtype=np.uint8)
        self.final_frames = np.zeros((0, *self.frame_shape), dtype=np.uint8)
        self._free_slots: list[int] = []
        self._current_slot = np.full(self.n_envs, -1, dtype=np.int64)  # -1: no unfinished episode
        self._current_ep_steps = np.zeros(self.n_envs, dtype=np.int64)
        # True states, allocated at the first add() if infos carry them
        self.next_states: np.ndarray | None = None
        self.goal_states: np.ndarray | None = None
        self._states_decided = False

        # HER bookkeeping, as HerReplayBuffer.__init__
        self.env = env
        self.copy_info_dict = copy_info_dict
        if isinstance(goal_selection_strategy, str):
            goal_selection_strategy = KEY_TO_GOAL_STRATEGY.get(goal_selection_strategy.lower(), goal_selection_strategy)
        if not isinstance(goal_selection_strategy, GoalSelectionStrategy):
            raise ValueError(f"Invalid goal selection strategy, please use one of {list(GoalSelectionStrategy)}")
        self.goal_selection_strategy = goal_selection_strategy
        self.goal_mix = make_goal_mix(goal_mix)
        if not self.goal_mix.is_her_future and goal_selection_strategy != GoalSelectionStrategy.FUTURE:
            raise ValueError("goal_mix replaces the 'future' strategy: drop it, or use goal_selection_strategy='future'.")
        self.n_steps, self.gamma = check_n_steps(n_steps), float(gamma)
        self.n_sampled_goal = n_sampled_goal
        self.her_ratio = 1 - (1.0 / (self.n_sampled_goal + 1))
        # Only allocated when used: HerReplayBuffer keeps an empty dict per transition even when not copying
        self.infos = np.empty(size if copy_info_dict else (0, self.n_envs), dtype=object)
        self.ep_start = np.zeros(size, dtype=np.int64)
        self.ep_length = np.zeros(size, dtype=np.int64)
        self._current_ep_start = np.zeros(self.n_envs, dtype=np.int64)

        self.reward_fn = reward_fn
        self.reward_eps = reward_eps
        self.labeller = make_labeller(reward_fn, reward_eps)
        if distance_threshold is not None and not (np.isfinite(distance_threshold) and distance_threshold > 0):
            raise ValueError(f"distance_threshold={distance_threshold}: a success radius must be > 0 (None: the env's).")
        self.distance_threshold = distance_threshold if distance_threshold is not None else _lookup_distance_threshold(env)
        # The env's own success, kept (and pickled) with the buffer: module-level functions pickle by name
        self.distance_fn = _lookup_env_attr(env, "distance_fn")
        self.success_fn = _lookup_env_attr(env, "success_fn")
        if distance_scale is None:
            distance_scale = _lookup_env_attr(env, "distance_scale")
        if distance_scale is not None and not (np.isfinite(distance_scale) and distance_scale > 0):
            raise ValueError(f"distance_scale={distance_scale}: the dense oracle's scale must be > 0 (None: the env's).")
        self.distance_scale = None if distance_scale is None else float(distance_scale)
        self.labeller.configure(self)

    @property
    def uses_encoder(self) -> bool:
        """
        :return: Whether rewards come from the reward encoder (so :meth:`set_reward_latents` is required)
        """
        return self.labeller.uses_encoder

    @property
    def nbytes(self) -> int:
        """
        :return: Total bytes of all arrays the buffer holds (object arrays: pointers only)
        """
        arrays = [self.frames, self.goal_frames, self.final_frames, self.actions, self.rewards, self.dones]
        arrays += [self.timeouts, self.ep_slot, self.ep_start, self.ep_length, self.infos, self.next_states, self.goal_states]
        arrays += [self._current_slot, self._current_ep_steps, self._current_ep_start]
        return sum(arr.nbytes for arr in arrays if arr is not None)

    @property
    def bytes_per_transition(self) -> float:
        """
        :return: :attr:`nbytes` divided by the capacity (``buffer_size``), i.e. for allocated arrays.
            The per-episode slot arrays grow with the number of live episodes, so read it once the buffer is full.
        """
        return self.nbytes / (self.buffer_size * self.n_envs)

    def set_reward_latents(self, reward_latents: EncodeFn | None) -> None:
        """
        Attach the reward encoder (``ContrastiveTD3`` hands it ``policy.reward_latents``).

        It is called under ``th.no_grad()`` and never pickled: re-attach it after loading.

        :param reward_latents: ``uint8 (N, C, H, W) tensor on self.device -> (N, d) latents``, or None to detach
        :raises ValueError: If the rewards do not come from latents.
        """
        if not self.labeller.uses_encoder:
            raise ValueError(f"reward_fn={self.reward_fn!r} does not use a reward encoder.")
        self.labeller.reward_latents = reward_latents

    def __getstate__(self) -> dict[str, Any]:
        """
        Gets state for pickling.

        Excludes ``env`` (as upstream); the labeller drops the reward encoder (it references the model). Until the
        ring is full, only its written rows are kept, so a checkpoint grows with the data rather than weighing the
        whole capacity.
        """
        state = self.__dict__.copy()
        del state["env"]
        if not self.full:
            trimmed = {}
            for name in self._RING_ARRAYS:
                arr = state[name]
                if arr is not None and len(arr) == self.buffer_size:
                    trimmed[name] = arr.shape
                    state[name] = arr[: self.pos]
            state["_trimmed_ring"] = trimmed
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """
        Restores pickled state.

        User must call ``set_env()`` (for ``reward_fn="env"``) and ``set_reward_latents()`` after unpickling. A buffer
        pickled by an earlier version loads through ``ContrastiveTD3.load_replay_buffer``
        (:mod:`sb3_pixgoal.contrastive_td3.compat`).

        :param state: Pickled state
        """
        trimmed = state.pop("_trimmed_ring", {})
        for name, shape in trimmed.items():
            written = state[name]
            fill = -1 if name == "ep_slot" else None if written.dtype == object else 0
            # np.zeros is lazy: the unwritten capacity costs no memory until it fills
            state[name] = np.zeros(shape, dtype=written.dtype) if fill == 0 else np.full(shape, fill, dtype=written.dtype)
            state[name][: len(written)] = written
        self.__dict__.update(state)
        self.env = None

    # ------------------------------------------------------------------ storage

    def _as_frames(self, obs: dict[str, np.ndarray], key: str, name: str) -> np.ndarray:
        try:
            return np.asarray(obs[key]).reshape((self.n_envs, *self.frame_shape))
        except (KeyError, ValueError) as error:
            raise ValueError(f"{name}[{key!r}] must have shape {(self.n_envs, *self.frame_shape)}: {error}") from error

    def _grow_slots(self) -> None:
        """Grow the per-episode slot arrays by 1/8 (small steps keep the capacity close to the live episode count)."""
        old = len(self.goal_frames)
        new = old + max(old // 8, 2 * self.n_envs, 8)
        for name in ("goal_frames", "final_frames", "goal_states"):
            arr = getattr(self, name)
            if arr is not None:
                grown = np.zeros((new, *arr.shape[1:]), dtype=arr.dtype)
                grown[:old] = arr
                setattr(self, name, grown)
        self._free_slots.extend(range(new - 1, old - 1, -1))  # pop() hands out low slots first

    def _alloc_slot(self) -> int:
        if not self._free_slots:
            self._grow_slots()
        return self._free_slots.pop()

    def _decide_states(self, infos: list[dict[str, Any]]) -> None:
        """At the first add(): store true states if infos carry both ``state`` and ``goal_state``."""
        self._states_decided = True
        if all("state" in info and "goal_state" in info for info in infos):
            state_dim = np.asarray(infos[0]["state"]).size
            self.next_states = np.zeros((self.buffer_size, self.n_envs, state_dim), dtype=np.float32)
            self.goal_states = np.zeros((len(self.goal_frames), state_dim), dtype=np.float32)

    def _truncate_episode(self, env_idx: int) -> None:
        """End the unfinished episode of ``env_idx`` at its last stored transition (as truncate_last_trajectory)."""
        self.dones[self.pos - 1, env_idx] = True
        if self.handle_timeout_termination:
            self.timeouts[self.pos - 1, env_idx] = True  # not an actual timeout, but it allows bootstrapping
        self._compute_episode_length(env_idx)

    def _compute_episode_length(self, env_idx: int) -> None:
        """
        Compute and store the episode length for environment ``env_idx`` (upstream), then close its episode slot.

        :param env_idx: index of the environment for which the episode length should be computed
        """
        super()._compute_episode_length(env_idx)
        self._current_slot[env_idx] = -1
        self._current_ep_steps[env_idx] = 0

    def _check_continuity(self, frame: np.ndarray, goal: np.ndarray) -> None:
        """Check unfinished episodes go on from their last next_obs with the same goal; truncate them if not."""
        ongoing = np.flatnonzero(self._current_slot >= 0)
        if ongoing.size == 0:
            return
        slots = self._current_slot[ongoing]
        jumped = _differs(self.final_frames[slots], frame[ongoing])
        goal_changed = _differs(self.goal_frames[slots], goal[ongoing])
        if np.any(goal_changed & ~jumped):
            raise ValueError(
                "desired_goal changed within an episode: EncoderHerReplayBuffer stores one goal frame per episode, "
                "so desired_goal must stay constant until done."
            )
        for env_idx in ongoing[jumped]:
            warnings.warn(
                f"obs of env {env_idx} does not continue the previous next_obs of its unfinished episode "
                "(env reset without done?): truncating that episode."
            )
            self._truncate_episode(int(env_idx))
        too_long = self._current_ep_steps >= self.buffer_size - 1
        if np.any(too_long):
            raise ValueError(f"Episodes must be shorter than buffer_size // n_envs = {self.buffer_size} steps")

    def _check_goals(
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        frame: np.ndarray,
        next_frame: np.ndarray,
        goal: np.ndarray,
    ) -> None:
        """Check what the buffer does not store: ``achieved_goal`` is the frame, ``desired_goal`` stays constant."""
        for name, frames, achieved in (("obs", frame, obs), ("next_obs", next_frame, next_obs)):
            if not np.array_equal(self._as_frames(achieved, "achieved_goal", name), frames):
                raise ValueError(
                    f"{name}['achieved_goal'] differs from {name}['observation']: EncoderHerReplayBuffer requires "
                    "achieved_goal to be the current frame (it stores each frame once)."
                )
        if not np.array_equal(self._as_frames(next_obs, "desired_goal", "next_obs"), goal):
            raise ValueError(
                "next_obs['desired_goal'] differs from obs['desired_goal']: the goal must be constant in an episode."
            )

    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """
        Add one step of all envs.

        :param obs: Current observations, arrays of shape ``(n_envs, C, H, W)``
        :param next_obs: Next observations (``terminal_observation`` for envs that are done)
        :param action: Actions ``(n_envs, action_dim)``
        :param reward: Env rewards ``(n_envs,)`` (used only with ``reward_fn="env"``)
        :param done: Dones ``(n_envs,)``
        :param infos: One info dict per env
        """
        frame, next_frame = self._as_frames(obs, "observation", "obs"), self._as_frames(next_obs, "observation", "next_obs")
        goal = self._as_frames(obs, "desired_goal", "obs")
        self._check_goals(obs, next_obs, frame, next_frame, goal)
        if not self._states_decided:
            self._decide_states(infos)
        self._check_continuity(frame, goal)

        # Overwriting an old episode invalidates all of it (not only the overwritten step) and frees its slot
        for env_idx in range(self.n_envs):
            length = self.ep_length[self.pos, env_idx]
            if length > 0:
                episode = (self.ep_start[self.pos, env_idx] + np.arange(length)) % self.buffer_size
                self.ep_length[episode, env_idx] = 0
                self._free_slots.append(int(self.ep_slot[self.pos, env_idx]))

        # Open a slot (goal frame, goal state) for envs starting an episode
        for env_idx in np.flatnonzero(self._current_slot < 0):
            slot = self._alloc_slot()
            self._current_slot[env_idx] = slot
            self.goal_frames[slot] = goal[env_idx]
            if self.goal_states is not None:
                self.goal_states[slot] = np.asarray(infos[env_idx]["goal_state"], dtype=np.float32).reshape(-1)
        slots = self._current_slot

        self.frames[self.pos] = frame
        # The latest next_obs of an episode is its final frame once it ends (also after truncation)
        self.final_frames[slots] = next_frame
        self.ep_slot[self.pos] = slots
        self.ep_start[self.pos] = self._current_ep_start
        if self.next_states is not None:
            try:
                self.next_states[self.pos] = [np.asarray(info["state"], dtype=np.float32).reshape(-1) for info in infos]
            except KeyError as error:
                raise ValueError("infos carried 'state' at the first add(), so every info must carry it") from error
        if self.copy_info_dict:
            self.infos[self.pos] = [{k: v for k, v in info.items() if k != "terminal_observation"} for info in infos]
        self.actions[self.pos] = np.asarray(action).reshape((self.n_envs, self.action_dim))
        self.rewards[self.pos] = np.asarray(reward)
        self.dones[self.pos] = np.asarray(done)
        if self.handle_timeout_termination:
            self.timeouts[self.pos] = np.array([info.get("TimeLimit.truncated", False) for info in infos])

        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0
        self._current_ep_steps += 1
        for env_idx in np.flatnonzero(done):
            self._compute_episode_length(int(env_idx))

    def sample_achieved_goals(self, n: int) -> tuple[np.ndarray, np.ndarray | None]:
        """
        Draw achieved goals of finished episodes, e.g. as candidates for a goal curriculum.

        :param n: Number of goals (drawn with replacement among stored transitions).
        :return: Their frames ``(n, C, H, W)`` (next frames of random transitions) and true states
            ``(n, S)``, or None when the buffer holds no states.
        """
        is_valid = self.ep_length > 0
        if not np.any(is_valid):
            raise RuntimeError("No finished episode in the buffer yet: collect at least one episode first.")
        batch_indices, env_indices = np.unravel_index(np.random.choice(np.flatnonzero(is_valid), size=n), is_valid.shape)
        slots = self.ep_slot[batch_indices, env_indices]
        t = (batch_indices - self.ep_start[batch_indices, env_indices]) % self.buffer_size
        frames = np.empty((n, *self.frame_shape), dtype=np.uint8)
        self._gather_next_frames(batch_indices, env_indices, t, slots, frames)
        states = None if self.next_states is None else self.next_states[batch_indices, env_indices].copy()
        return frames, states

    def sample_achieved_states(self, n: int) -> np.ndarray:
        """
        :param n: Number of states (drawn with replacement among stored transitions of finished episodes).
        :return: Their true next states ``(n, S)``, e.g. as commanded goals
            (:class:`~sb3_pixgoal.training.commanded_goals.ReplayGoalsCallback`).
        :raises RuntimeError: If the buffer holds no true states.
        """
        _, states = self.sample_achieved_goals(n)
        if states is None:
            raise RuntimeError("The replay buffer holds no true states: the env's info must carry 'state' and 'goal_state'.")
        return states

    def truncate_last_trajectory(self) -> None:
        """
        Assume the last trajectory of every env is finished and truncate it (as upstream).
        If not called, we assume that we continue the same trajectory (same episode).
        """
        ongoing = np.flatnonzero(self._current_slot >= 0)
        if ongoing.size > 0:
            warnings.warn(
                "The last trajectory in the replay buffer will be truncated.\n"
                "If you are in the same episode as when the replay buffer was saved,\n"
                "you should use `truncate_last_trajectory=False` to avoid that issue."
            )
            for env_idx in ongoing:
                self._truncate_episode(int(env_idx))

    def reset(self) -> None:
        """Empty the buffer (keeps allocated arrays)."""
        super().reset()
        self.ep_length[:] = 0
        self._current_ep_start[:] = 0
        self._current_slot[:] = -1
        self._current_ep_steps[:] = 0
        self._free_slots = list(range(len(self.goal_frames) - 1, -1, -1))

    # ------------------------------------------------------------------ sampling

    def _sample_goal_positions(self, t: np.ndarray, ep_length: np.ndarray) -> np.ndarray:
        """
        Position in the episode of the transition whose next achieved goal becomes the new goal (as upstream).

        :param t: Positions of the sampled transitions in their episodes
        :param ep_length: Lengths of their episodes
        :return: Positions in ``[t, ep_length)`` (future), ``ep_length - 1`` (final) or ``[0, ep_length)`` (episode)
        """
        if self.goal_selection_strategy == GoalSelectionStrategy.FINAL:
            return ep_length - 1
        if self.goal_selection_strategy == GoalSelectionStrategy.FUTURE:
            # inclusive, as upstream: the goal may be the next frame itself
            return np.random.randint(t, ep_length)
        if self.goal_selection_strategy == GoalSelectionStrategy.EPISODE:
            return np.random.randint(0, ep_length)
        raise ValueError(f"Strategy {self.goal_selection_strategy} for sampling goals not supported!")

    def _gather_next_frames(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, t: np.ndarray, slots: np.ndarray, out: np.ndarray
    ) -> None:
        """
        Write the next frame of each transition into ``out``: frame t+1 from the ring, or the episode's final frame.

        :param batch_indices: Ring indices of the transitions
        :param env_indices: Env indices of the transitions
        :param t: Positions in the episode (``t == ep_length - 1`` is the last transition)
        :param slots: Episode slots of the transitions
        :param out: Output array ``(len(batch_indices), C, H, W)``
        """
        flat = self.frames.reshape(-1, *self.frame_shape)
        # mode="clip" avoids the internal buffering of mode="raise"; indices are in range anyway
        np.take(flat, ((batch_indices + 1) % self.buffer_size) * self.n_envs + env_indices, axis=0, out=out, mode="clip")
        is_last = t == self.ep_length[batch_indices, env_indices] - 1
        out[is_last] = self.final_frames[slots[is_last]]

    def _true_outcome(self, idx: Transitions, rows: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
        """
        :param idx: The sampled transitions.
        :param rows: ``(B, n)`` ring indices of the transitions whose next states are scored (None: the sampled ones).
        :return: The env's distance and success of reaching the (possibly relabelled) goal from the true states,
            flat in the order of ``rows``; (None, None) without states, success None without a threshold or success
            function
        """
        if self.next_states is None or self.goal_states is None:
            return None, None
        n_real, env_indices = idx.n_real, idx.env_indices
        goal_states = np.empty((len(env_indices), self.next_states.shape[-1]), dtype=self.next_states.dtype)
        goal_states[:n_real] = self.goal_states[self.ep_slot[idx.batch_indices[:n_real], env_indices[:n_real]]]
        # a relabelled goal frame is the next frame of transition goal_batch_indices: its state is that next state
        goal_states[n_real:] = self.next_states[idx.goal_batch_indices, idx.goal_env_indices]
        rows = idx.batch_indices[:, None] if rows is None else rows
        next_states = self.next_states[rows, env_indices[:, None]].reshape(-1, goal_states.shape[-1])
        goal_states = np.repeat(goal_states, rows.shape[1], axis=0)
        distance = state_distance(next_states, goal_states, self.distance_fn)
        return distance, state_success(next_states, goal_states, distance, self.distance_threshold, self.success_fn)

    @property
    def _pin(self) -> bool:
        """Whether sampled batches are staged in pinned (page-locked) host memory: only for a CUDA device."""
        return self.device.type == "cuda"

    def to_device(self, tensor: th.Tensor) -> th.Tensor:
        """
        :param tensor: A host tensor of a freshly sampled batch (not a view of the buffer's storage).
        :return: It on the buffer's device: itself on the CPU; on a GPU a copy that does not wait for the host
            (``non_blocking`` from pinned memory: a copy from pageable memory would synchronize the stream).
        """
        if self.device.type == "cpu":
            return tensor
        if self._pin and not tensor.is_pinned():
            tensor = tensor.pin_memory()
        return tensor.to(self.device, non_blocking=self._pin)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> EncoderHerSamples:  # type: ignore[override]
        """
        Sample a minibatch: the first ``batch_size - int(her_ratio * batch_size)`` transitions keep their goal,
        the others get a goal relabelled with ``goal_selection_strategy``.

        :param batch_size: Number of elements to sample
        :param env: Associated VecNormalize, to normalize ``reward_fn="env"`` rewards (frames are never normalized)
        :return: Samples, with rewards and their statistics from the labeller
        """
        self.labeller.check(self)
        idx = self._sample_transitions(batch_size)
        host_frames, frames = self._gather_frames(idx)
        if self.n_steps > 1:
            return self._sample_n_step(idx, host_frames, frames, env)
        distance, success = self._true_outcome(idx)
        batch = RewardBatch(frames[1:3], host_frames, idx.batch_indices, idx.env_indices, idx.n_real, success, distance)
        labels = self.labeller(batch, self, env)
        return self._assemble(idx, frames, labels)

    def _sample_n_step(
        self, idx: Transitions, host_frames: np.ndarray, frames: th.Tensor, env: VecNormalize | None
    ) -> EncoderHerSamples:
        """
        :return: The samples with n-step returns: the labeller scores every step of each window against the sample's
            goal (sample-major, so its first ``n_real * n_steps`` rows keep their goal); the next observation is the
            window's last next frame, and the dones and discounts are the window's.
        """
        batch_size, n = len(idx.batch_indices), self.n_steps
        env_indices, ep_start = idx.env_indices, self.ep_start[idx.batch_indices, idx.env_indices]
        window = n_step_window(idx.t, self.ep_length[idx.batch_indices, env_indices], n)
        rows = (ep_start[:, None] + window.positions) % self.buffer_size
        steps_host = np.empty((3, batch_size, n, *self.frame_shape), dtype=np.uint8)
        steps_host[0] = host_frames[0][:, None]
        steps_host[2] = host_frames[2][:, None]
        for k in range(n):
            self._gather_next_frames(rows[:, k], env_indices, window.positions[:, k], idx.slots, steps_host[1][:, k])
        steps_host = steps_host.reshape(3, batch_size * n, *self.frame_shape)
        distance, success = self._true_outcome(idx, rows)
        batch = RewardBatch(
            self.to_device(th.from_numpy(steps_host[1:3])),
            steps_host,
            rows.reshape(-1),
            np.repeat(env_indices, n),
            idx.n_real * n,
            success,
            distance,
        )
        labels = self.labeller(batch, self, env)
        returns, discounts = n_step_return(labels.rewards.cpu().numpy().reshape(batch_size, n), window, self.gamma)
        last = np.arange(batch_size) * n + n - 1  # the window's last column: its last valid step (cut-off steps repeat it)
        frames[1].copy_(self.to_device(th.from_numpy(steps_host[1][last])))
        first = np.arange(batch_size) * n
        stats = labels.stats._replace(rewards=labels.rewards[first], success=None if success is None else success[first])
        latents = (None, None) if labels.next_latents is None else (labels.next_latents[last], labels.goal_latents[first])
        rewards = self.to_device(th.from_numpy(returns.reshape(-1, 1)))
        samples = self._assemble(idx, frames, RewardLabels(rewards, stats, *latents))
        dones = self.dones[rows[:, -1], env_indices] * (1 - self.timeouts[rows[:, -1], env_indices])
        return samples._replace(
            dones=self.to_device(th.from_numpy(dones)).reshape(-1, 1),
            discounts=self.to_device(th.from_numpy(discounts.reshape(-1, 1))),
        )

    def _sample_transitions(self, batch_size: int) -> Transitions:
        """
        :return: ``batch_size`` transitions of finished episodes (with replacement), and the goal positions of the
            relabelled ones.
        """
        is_valid = self.ep_length > 0
        if not np.any(is_valid):
            raise RuntimeError(
                "Unable to sample before the end of the first episode. We recommend choosing a value "
                "for learning_starts that is greater than the maximum number of timesteps in the environment."
            )
        sampled = np.random.choice(np.flatnonzero(is_valid), size=batch_size, replace=True)
        batch_indices, env_indices = np.unravel_index(sampled, is_valid.shape)
        n_real = batch_size - int(self.her_ratio * batch_size)
        slots = self.ep_slot[batch_indices, env_indices]
        ep_start = self.ep_start[batch_indices, env_indices]
        t = (batch_indices - ep_start) % self.buffer_size
        # virtual transitions: the goal is the next frame of a transition goal_t of the same episode, or of any
        # transition for a goal mix's random goals
        ep_length = self.ep_length[batch_indices[n_real:], env_indices[n_real:]]
        if self.goal_selection_strategy == GoalSelectionStrategy.FUTURE:
            goal_t, is_random = self.goal_mix.sample(t[n_real:], ep_length)
        else:
            goal_t, is_random = self._sample_goal_positions(t[n_real:], ep_length), np.zeros(len(ep_length), bool)
        goal_batch_indices = (ep_start[n_real:] + goal_t) % self.buffer_size
        goal_env_indices = env_indices[n_real:].copy()
        if is_random.any():
            rows, envs = np.unravel_index(
                np.random.choice(np.flatnonzero(is_valid), size=int(is_random.sum())), is_valid.shape
            )
            goal_batch_indices[is_random], goal_env_indices[is_random] = rows, envs
            goal_t[is_random] = (rows - self.ep_start[rows, envs]) % self.buffer_size
        goal_slots = self.ep_slot[goal_batch_indices, goal_env_indices]
        return Transitions(
            batch_indices, env_indices, t, slots, n_real, goal_t, goal_batch_indices, goal_env_indices, goal_slots
        )

    def _gather_frames(self, idx: Transitions) -> tuple[np.ndarray, th.Tensor]:
        """
        :return: The frames ``[obs, next_obs, goal, *extra]`` of the transitions, on the host (a numpy view)
            and on the buffer's device (still uint8: a quarter of the bytes of float frames), in ONE copy;
            ``[next_obs, goal]`` is contiguous for the reward encoder.
        """
        batch_indices, env_indices, t, slots, n_real = idx.batch_indices, idx.env_indices, idx.t, idx.slots, idx.n_real
        batch_size = len(batch_indices)
        n_planes = 3 + len(self.extra_image_keys)
        frames_host = th.empty((n_planes, batch_size, *self.frame_shape), dtype=th.uint8, pin_memory=self._pin)
        frames = frames_host.numpy()
        flat_indices = batch_indices * self.n_envs + env_indices
        np.take(self.frames.reshape(-1, *self.frame_shape), flat_indices, axis=0, out=frames[0], mode="clip")
        self._gather_extra_frames(idx, frames[3:])
        self._gather_next_frames(batch_indices, env_indices, t, slots, frames[1])
        frames[2, :n_real] = self.goal_frames[slots[:n_real]]
        self._gather_next_frames(idx.goal_batch_indices, idx.goal_env_indices, idx.goal_t, idx.goal_slots, frames[2, n_real:])
        return frames, self.to_device(frames_host)

    def _gather_extra_frames(self, idx: Transitions, out: np.ndarray) -> None:
        """
        Write the frames of :attr:`extra_image_keys` into ``out``; a subclass that sets them implements it.

        :param idx: The sampled transitions.
        :param out: ``(len(extra_image_keys), B, C, H, W)``, in the order of :attr:`extra_image_keys`.
        """

    def _assemble(self, idx: Transitions, frames: th.Tensor, labels: RewardLabels) -> EncoderHerSamples:
        """
        :return: The samples: observation dicts that share the frames, actions, dones and the labels.
        """
        batch_indices, env_indices = idx.batch_indices, idx.env_indices
        obs_th, next_obs_th, goal_th = frames[0], frames[1], frames[2]
        dones = self.dones[batch_indices, env_indices] * (1 - self.timeouts[batch_indices, env_indices])
        observations = {"observation": obs_th, "achieved_goal": obs_th, "desired_goal": goal_th}
        next_observations = {"observation": next_obs_th, "achieved_goal": next_obs_th, "desired_goal": goal_th}
        return EncoderHerSamples(
            observations=observations,
            actions=self.to_device(th.from_numpy(self.actions[batch_indices, env_indices])),
            next_observations=next_observations,
            dones=self.to_device(th.from_numpy(dones)).reshape(-1, 1),
            rewards=labels.rewards,
            next_latents=labels.next_latents,
            goal_latents=labels.goal_latents,
            reward_stats=labels.stats,
        )
