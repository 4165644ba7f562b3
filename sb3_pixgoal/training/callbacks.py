"""Success-rate evaluation on a fixed, seeded set of (start, goal) pairs (paper III.D), judged on the true state."""

import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

from sb3_pixgoal.diagnostics.saturation import action_saturation, action_spread
from sb3_pixgoal.training.checkpoints import atomic_write
from sb3_pixgoal.training.eval_sets import Pairs, distinct_goals, make_eval_pairs, pairs_digest
from sb3_pixgoal.training.run_logs import append_jsonl, read_evaluations

#: What ``evaluations.jsonl`` keeps of the online actor's evaluation when the model predicts with its target actor.
ONLINE_ACTOR_KEYS = ("success_rate", "success_any", "final_distance", "success_by_goal")


def rollout_episode(
    model: Any, env: gym.Env, deterministic: bool = True, **reset_kwargs: Any
) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
    """
    Run the policy for one whole episode, keeping every observation (for videos and image strips).

    :param model: Anything with SB3's ``predict``.
    :param env: A pixel goal env.
    :param deterministic: Deterministic actions.
    :param reset_kwargs: Keyword arguments of ``env.reset`` (``seed``, ``options``).
    :return: The observations, from the reset one to the last, and the last step's ``info``.
    """
    obs, info = env.reset(**reset_kwargs)
    observations, done = [obs], False
    while not done:
        action, _ = model.predict(obs, deterministic=deterministic)
        obs, _, terminated, truncated, info = env.step(action)
        observations.append(obs)
        done = terminated or truncated
    return observations, info


def evaluation_due(callback: BaseCallback, eval_freq: int) -> bool:
    """
    :param callback: A callback in its ``_on_step``.
    :param eval_freq: Env steps per env between evaluations (0: never).
    :return: Whether this step is an evaluation step, counted from the model's steps rather than the callback's
        calls, so that a resumed run evaluates where the uninterrupted run would have.
    """
    return eval_freq > 0 and (callback.num_timesteps // callback.model.n_envs) % eval_freq == 0


def evaluate_goal_success(
    model: Any,
    envs: list[gym.Env],
    pairs: Pairs,
    deterministic: bool = True,
    progress_bar: bool = False,
    keep_final_states: bool = False,
) -> dict[str, Any]:
    """
    Run the policy from each (start, goal) pair to the end of the episode, ``len(envs)`` episodes in lockstep
    (one batched policy call per step).

    :param model: Anything with SB3's ``predict``.
    :param envs: Copies of the eval env (truncate-only episodes of one fixed length).
    :param pairs: The evaluation set, from :func:`make_eval_pairs`.
    :param deterministic: Deterministic actions.
    :param progress_bar: Show a tqdm bar over the chunks of ``len(envs)`` episodes.
    :param keep_final_states: Also return ``final_states``: the true state at the end of each pair's episode,
        ``(len(pairs), state_dim)``.
    :return: ``success_rate`` (true-state success at the final step, the paper's figure), ``success_any``
        (at any step), ``final_distance`` (mean), ``n_episodes``, and ``success_by_goal``: the final-step success
        rate of each distinct goal, in the order the goals first appear in ``pairs``. A goal missed from every start
        moves the success rate by ``1 / n_goals`` at once, so this says which goals make the difference;
        ``success_any_by_goal``, the same at any step, and ``final_distance_by_goal``, where the episodes of each goal
        end. Of the actions
        taken: ``action_saturation``, the share of their components at the action bounds, and ``action_spread``,
        their standard deviation over every step and episode as a share of the half-range, averaged over components:
        about 0 for an actor that outputs one constant action whatever it sees.
    """
    final, any_step, distances, taken, ends = [], [], [], [], []
    firsts = tqdm(range(0, len(pairs), len(envs)), desc="eval", unit=f"x{len(envs)} episodes", disable=not progress_bar)
    for first in firsts:
        chunk = pairs[first : first + len(envs)]
        observations, reached = [], np.zeros(len(chunk), bool)
        for env, (start, goal) in zip(envs, chunk, strict=False):
            obs, info = env.reset(options={"start_state": start, "goal_state": goal})
            observations.append(obs)
            reached[len(observations) - 1] = info["is_success"]
        done = np.zeros(len(chunk), bool)
        infos: list[dict] = [{}] * len(chunk)
        while not done.all():
            batch = {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
            actions, _ = model.predict(batch, deterministic=deterministic)
            taken.append(actions[: len(chunk)][~done])
            for i, env in enumerate(envs[: len(chunk)]):
                if done[i]:
                    continue
                observations[i], _, terminated, truncated, infos[i] = env.step(actions[i])
                reached[i] |= bool(infos[i]["is_success"])
                done[i] = terminated or truncated
        final += [bool(info["is_success"]) for info in infos]
        ends += [info["state"] for info in infos]
        distances += [float(info["distance"]) for info in infos]
        any_step += reached.tolist()
    goals = distinct_goals(pairs)
    goal_index = [next(k for k, seen in enumerate(goals) if np.array_equal(seen, goal)) for _, goal in pairs]
    by_goal, any_by_goal, distance_by_goal = (
        [float(np.mean(np.array(outcomes)[np.array(goal_index) == k])) for k in range(len(goals))]
        for outcomes in (final, any_step, distances)
    )
    action_space = envs[0].action_space
    taken_actions = np.concatenate(taken)
    result = dict(
        success_rate=float(np.mean(final)),
        success_any=float(np.mean(any_step)),
        final_distance=float(np.mean(distances)),
        n_episodes=len(pairs),
        success_by_goal=by_goal,
        success_any_by_goal=any_by_goal,
        final_distance_by_goal=distance_by_goal,
        action_saturation=action_saturation(taken_actions, action_space.low, action_space.high),
        action_spread=action_spread(taken_actions, action_space.low, action_space.high),
    )
    if keep_final_states:
        result["final_states"] = np.stack(ends)
    return result


def critic_at_goals(model: Any, env: gym.Env, goals: list[np.ndarray]) -> dict[str, list[float]] | None:
    """
    The online critic's first Q-net at rest on each goal (the current frame is the goal frame, so every reward of a
    policy that stays is 0): for no action (``rest``) and for the acting actor's action (``act``). ``rest`` values
    staying now and following the actor after, so it is near 0 only for an actor that stops on the goal itself;
    compare it with ``act`` and across a run.

    :param model: A TD3-family model (its policy has a ``critic`` with ``q1_forward``); anything else gives None.
    :param env: A pixel goal env accepting ``start_state`` and ``goal_state`` reset options.
    :param goals: Goal states, e.g. from :func:`distinct_goals`.
    :return: ``rest`` and ``act``, one Q value per goal, or None without such a critic.
    """
    policy = getattr(model, "policy", None)
    critic = getattr(policy, "critic", None)
    if policy is None or not hasattr(critic, "q1_forward"):
        return None
    observations = [env.reset(options={"start_state": goal, "goal_state": goal})[0] for goal in goals]
    batch = {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
    policy.set_training_mode(False)
    with th.no_grad():
        obs_tensor, _ = policy.obs_to_tensor(batch)
        actions = {"rest": th.zeros(len(goals), *model.action_space.shape, device=policy.device)}
        actions["act"] = policy._predict(obs_tensor, deterministic=True)
        return {name: critic.q1_forward(obs_tensor, action).squeeze(1).tolist() for name, action in actions.items()}


class GoalSuccessEvalCallback(BaseCallback):
    """
    Evaluate the deterministic policy every ``eval_freq`` steps on a FIXED, seeded evaluation set (by default the
    100 (start, goal) pairs of the development set, each with its own goal; see
    :func:`~sb3_pixgoal.training.eval_sets.make_eval_pairs`) and log ``eval/success_rate`` (final step, true state),
    ``eval/success_any``, ``eval/final_distance`` and ``eval/n_updates`` to SB3's logger; keep the best model. When
    training resumes (the model already has timesteps), the evaluations in ``log_path`` up to that step are read
    back, so the best model is judged against the whole run; they must come from the same evaluation set (a
    ``ValueError`` otherwise).

    Two diagnostics are opt-in: ``critic_probes`` scores a TD3-family model's critic at rest on each goal
    (:func:`critic_at_goals`; ``eval/q_rest_at_goal`` and ``eval/q_act_at_goal``, the means, and ``critic_at_goal``
    in ``evaluations.jsonl``), and ``other_actor`` also evaluates a model that predicts with its target actor
    (``predict_with_target_actor``) with its online actor (``eval/online_actor_success_rate``, ``online_actor`` in
    ``evaluations.jsonl``), at twice the cost.

    :param eval_env: Env id or env; ``n_parallel`` copies are made from its spec when it is an id.
    :param eval_freq: Evaluate every this many env steps per env of the run (``num_timesteps / n_envs``), resumed
        segments included.
    :param eval_set: ``"dev"`` (default: the set for training curves and config choices), ``"test"`` (held out for
        published figures) or the first seed of a custom set.
    :param protocol: ``"pairs"`` (``n_pairs`` pairs, each with its own goal), ``"paper"`` (``n_goals`` goals
        crossed with ``n_starts`` starts) or ``"benchmark"`` (the env's ``benchmark_goals``, each from ``n_starts``
        starts).
    :param n_pairs: Pairs of the ``"pairs"`` protocol.
    :param n_starts: Starts of the ``"paper"`` (paper: 10) and ``"benchmark"`` protocols.
    :param n_goals: Goals of the ``"paper"`` protocol (paper: 10).
    :param env_kwargs: Keyword arguments of ``gym.make`` when ``eval_env`` is an id.
    :param env_wrapper: Wraps each env made here (from the id, or the copies of an env made from its spec), e.g. to
        give the policy the observations it was trained on.
    :param n_parallel: Episodes run in lockstep (batched policy calls).
    :param best_model_save_path: Folder for ``best_model.zip`` (None: not saved).
    :param log_path: Folder for ``evaluations.jsonl``, one line per evaluation (None: not written).
    :param video_path: Folder for an mp4 of the first evaluation episode at each evaluation (None: no video).
    :param deterministic: Deterministic actions.
    :param critic_probes: Also score the critic at rest on each goal.
    :param other_actor: Also evaluate a target-actor model with its online actor.
    :param verbose: 1 prints each evaluation.
    """

    def __init__(
        self,
        eval_env: str | gym.Env,
        eval_freq: int = 5000,
        eval_set: str | int = "dev",
        protocol: str = "pairs",
        n_pairs: int = 100,
        n_starts: int = 10,
        n_goals: int = 10,
        env_kwargs: dict[str, Any] | None = None,
        env_wrapper: Callable[[gym.Env], gym.Env] | None = None,
        n_parallel: int = 10,
        best_model_save_path: str | None = None,
        log_path: str | None = None,
        video_path: str | None = None,
        deterministic: bool = True,
        critic_probes: bool = False,
        other_actor: bool = False,
        verbose: int = 1,
    ) -> None:
        super().__init__(verbose)
        self.critic_probes = critic_probes
        self.other_actor = other_actor
        wrap = env_wrapper or (lambda env: env)
        if isinstance(eval_env, str):
            self.envs = [wrap(gym.make(eval_env, **(env_kwargs or {}))) for _ in range(n_parallel)]
        else:
            copies = (
                [wrap(gym.make(eval_env.spec, **(env_kwargs or {}))) for _ in range(n_parallel - 1)] if eval_env.spec else []
            )
            self.envs = [eval_env, *copies]
        self.pairs = make_eval_pairs(self.envs[0], eval_set, protocol, n_pairs, n_starts, n_goals)
        self.goals = distinct_goals(self.pairs)
        #: What names the set in ``evaluations.jsonl``: the set, the protocol and a hash of the pairs.
        self.set_info = dict(eval_set=eval_set, protocol=protocol, eval_pairs=pairs_digest(self.pairs))
        self.eval_freq = eval_freq
        self.best_model_save_path = best_model_save_path
        self.log_path = log_path
        self.video_path = video_path
        self.deterministic = deterministic
        self.best_success_rate = -np.inf
        self.evaluations: list[dict[str, Any]] = []

    def _init_callback(self) -> None:
        # A resumed run keeps its evaluation history, so a worse model never replaces the best one saved before.
        path = os.path.join(self.log_path, "evaluations.jsonl") if self.log_path is not None else None
        resumed_at = self.model.num_timesteps
        if resumed_at > 0 and path is not None and os.path.exists(path):
            self.evaluations = [e for e in read_evaluations(path) if e["timesteps"] <= resumed_at]
            # One run's curve is scored on one set: a curve that changes set mid-way compares nothing.
            digest = self.set_info["eval_pairs"]
            earlier = next((e for e in self.evaluations if e.get("eval_pairs", digest) != digest), None)
            if earlier is not None:
                raise ValueError(
                    f"{path} was scored on eval_set={earlier['eval_set']!r}, protocol={earlier['protocol']!r} (pairs "
                    f"{earlier['eval_pairs']}), not on eval_set={self.set_info['eval_set']!r}, "
                    f"protocol={self.set_info['protocol']!r} (pairs {digest}): resume with the evaluation the run "
                    "started with, or train into a new folder."
                )
            self.best_success_rate = max((e["success_rate"] for e in self.evaluations), default=-np.inf)

    def _on_step(self) -> bool:
        if evaluation_due(self, self.eval_freq):
            self.evaluate()
        return True

    def evaluate(self) -> dict[str, Any]:
        """
        Run the evaluation now, log it and keep the best model.

        :return: The metrics of :func:`evaluate_goal_success`, with ``timesteps`` and ``n_updates``.
        """
        metrics = evaluate_goal_success(self.model, self.envs, self.pairs, self.deterministic)
        policy = self.model.policy
        if self.other_actor and getattr(policy, "predict_with_target_actor", False):
            # Same model, online actor: the two success rates of one run side by side.
            policy.predict_with_target_actor = False
            try:
                online = evaluate_goal_success(self.model, self.envs, self.pairs, self.deterministic)
            finally:
                policy.predict_with_target_actor = True
            metrics["online_actor"] = {key: online[key] for key in ONLINE_ACTOR_KEYS}
            self.logger.record("eval/online_actor_success_rate", online["success_rate"])
        critic = critic_at_goals(self.model, self.envs[0], self.goals) if self.critic_probes else None
        if critic is not None:
            metrics["critic_at_goal"] = critic
            for name, values in critic.items():
                self.logger.record(f"eval/q_{name}_at_goal", float(np.mean(values)))
        metrics.update(timesteps=self.num_timesteps, n_updates=getattr(self.model, "_n_updates", 0), **self.set_info)
        self.evaluations.append(metrics)
        for key in ("success_rate", "success_any", "final_distance", "action_saturation", "action_spread", "n_updates"):
            self.logger.record(f"eval/{key}", metrics[key])
        if self.verbose:
            print(
                f"Eval at {self.num_timesteps} steps ({metrics['n_updates']} updates): "
                f"success {metrics['success_rate']:.2f} (any step {metrics['success_any']:.2f}), "
                f"final distance {metrics['final_distance']:.3f}"
            )
        # The best model before the line that makes it the best: a kill between the two leaves an evaluation that a
        # resume redoes, never a logged best without its model.
        if self.best_model_save_path is not None and metrics["success_rate"] > self.best_success_rate:
            os.makedirs(self.best_model_save_path, exist_ok=True)
            atomic_write(os.path.join(self.best_model_save_path, "best_model.zip"), self.model.save)
        self.best_success_rate = max(self.best_success_rate, metrics["success_rate"])
        if self.log_path is not None:
            os.makedirs(self.log_path, exist_ok=True)
            append_jsonl(os.path.join(self.log_path, "evaluations.jsonl"), metrics)
        if self.video_path is not None:
            self._record_video()
        self.logger.dump(self.num_timesteps)
        return metrics

    def _record_video(self) -> None:
        """An mp4 of the first evaluation pair: the goal frame beside the agent's view."""
        import cv2

        start, goal = self.pairs[0]
        options = {"start_state": start, "goal_state": goal}
        observations, _ = rollout_episode(self.model, self.envs[0], self.deterministic, options=options)
        frames = [np.concatenate([obs["desired_goal"], obs["observation"]], axis=2).transpose(1, 2, 0) for obs in observations]
        os.makedirs(self.video_path, exist_ok=True)
        path = os.path.join(self.video_path, f"eval_{self.num_timesteps}.mp4")
        height, width = frames[0].shape[:2]
        writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), 10, (4 * width, 4 * height))
        for frame in frames:
            writer.write(cv2.resize(frame[:, :, ::-1], (4 * width, 4 * height), interpolation=cv2.INTER_NEAREST))
        writer.release()
