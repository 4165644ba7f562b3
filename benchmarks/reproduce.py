"""
Run one row of the results tables (docs/benchmarks.md, docs/ablations.md) by name, writing logs under ``runs/<row>/seed<k>/``.
Resumable: run the same command again after a crash and it continues from the last checkpoint.

Usage: ``python benchmarks/reproduce.py ROW [--seed 0] [--updates 20000] [--eval-freq 2000]`` (the numbers count
gradient updates); ``python benchmarks/reproduce.py --list`` shows the rows. Hyperparameters come from
``zoo_configs/contrastive_td3.yml`` (the shipped config), with the row's overrides on top; every seed uses the same
values. The rows that need code outside the package run from ``experiments/reproduce.py``, with the same flags.
"""

import argparse
import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.logger import configure
from stable_baselines3.common.noise import NormalActionNoise

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.contrastive_td3.arguments import DEFAULT_NOISE_STD
from sb3_pixgoal.training.checkpoints import atomic_write, list_checkpoints, write_json_atomic
from sb3_pixgoal.training.commanded_goals import ReplayGoalsCallback
from sb3_pixgoal.training.curriculum import DiverseGoalCurriculumCallback, GoalPoolWrapper
from sb3_pixgoal.training.run import Run
from sb3_pixgoal.training.run_lock import RunLockedError
from sb3_pixgoal.training.run_logs import wall_clock_seconds
from sb3_pixgoal.training.state_control import ReachedFractionCallback, make_state_control, make_state_env
from sb3_pixgoal.zoo.config import (
    apply_zoo_action_noise,
    linear_schedule,
    load_zoo_entry,
    merge_kwargs,
    parse_env_wrapper,
    read_zoo_entry,
)

# Short name of each env in the row names -> registered env id.
ENV_IDS = {"reacher": "PixelGoalReacher-v0", "point_mass": "PixelGoalPointMass-v0", "fetch_reach": "PixelGoalFetchReach-v0"}
# The pose-copying envs (RoboYoga), evaluated on their 12 benchmark goals (--eval-protocol benchmark).
POSE_ENV_IDS = {"walker_pose": "PixelGoalWalkerPose-v0", "quadruped_pose": "PixelGoalQuadrupedPose-v0"}


def encoder_options(**options: Any) -> dict[str, Any]:
    """
    :param options: Options of the encoder (``augmentation_pad``, ``shared_translation``, ``precision``).
    :return: The ``policy_kwargs`` that set them, on top of the zoo entry's.
    """
    return dict(features_extractor_kwargs=options)


# Row name -> env id and overrides of the algorithm / buffer kwargs. Besides those, a row may set env_kwargs (on top of
# the entry's), curriculum, baseline ("sb3_her" or "inverse") and pretrained; experiments/reproduce.py runs more rows.
ROWS: dict[str, dict[str, Any]] = {f"main-{_short}": dict(env=_env) for _short, _env in {**ENV_IDS, **POSE_ENV_IDS}.items()}
# Reacher's entry trains at two agent steps per update and penalises the actor's pre-tanh output; its ablation rows
# were measured at one agent step per update without the penalty (their runs in results/runs) and set
# ONE_STEP_NO_PENALTY, as the entries of the other envs are.
ONE_STEP_NO_PENALTY = dict(train_freq=1, pre_tanh_coef=0.0)
for _short in ("reacher", "point_mass"):
    ROWS[f"oracle-{_short}"] = dict(env=ENV_IDS[_short], replay_buffer_kwargs=dict(reward_fn="oracle"), **ONE_STEP_NO_PENALTY)
# Reacher's reward rows compare on its config with CURL's routing (reference: routing-critic+contrastive-reacher).
for _eps in (0.95, 0.97, 0.99):
    ROWS[f"reward-cosine_sparse_{_eps}"] = dict(
        env="PixelGoalReacher-v0",
        encoder_gradients="critic+contrastive",
        replay_buffer_kwargs=dict(reward_fn="cosine_sparse", reward_eps=_eps),
        **ONE_STEP_NO_PENALTY,
    )
# The shipped reward is cosine_sqrt_dense ("main-reacher"); cosine_dense is the paper's dense reward.
for _fn in ("cosine_dense", "l2_sparse", "exp_l2_dense"):
    ROWS[f"reward-{_fn}"] = dict(
        env="PixelGoalReacher-v0",
        encoder_gradients="critic+contrastive",
        replay_buffer_kwargs=dict(reward_fn=_fn),
        **ONE_STEP_NO_PENALTY,
    )
# The final-step precision study: the paper's cosine_dense, which flattens out at the goal, on the other envs.
for _short in ("point_mass", "fetch_reach"):
    ROWS[f"reward-cosine_dense-{_short}"] = dict(env=ENV_IDS[_short], replay_buffer_kwargs=dict(reward_fn="cosine_dense"))
# Diverse-goal curriculum (paper V) against env-sampled goals ("main-point_mass").
ROWS["curriculum-point_mass"] = dict(env="PixelGoalPointMass-v0", curriculum=True)
# Baselines on the same evaluation: stock SB3 TD3 + HerReplayBuffer (pixel-space env reward), the inverse model.
for _short, _env in ENV_IDS.items():
    ROWS[f"baseline-sb3_her-{_short}"] = dict(env=_env, baseline="sb3_her")
    ROWS[f"baseline-inverse-{_short}"] = dict(env=_env, baseline="inverse")
# Online against pretrained (frozen, CURL on random-policy frames) reward encoder (paper III.B, IV.B, Figures 7-8).
for _short in ("reacher", "point_mass"):
    ROWS[f"pretrained-{_short}"] = dict(
        env=ENV_IDS[_short], encoder_gradients="critic+contrastive", pretrained=True, **ONE_STEP_NO_PENALTY
    )
# One translation offset for a sample's current and goal frames (the paper's are independent): their relative offset is
# what the policy must resolve, and independent offsets blur it by up to 4 px, the size of the 0.03 m radius.
# Point_mass ships it ("main-point_mass"); its row with independent offsets turns it off.
ROWS["shared_translation-reacher"] = dict(
    env="PixelGoalReacher-v0", policy_kwargs=encoder_options(shared_translation=True), **ONE_STEP_NO_PENALTY
)
ROWS["independent_translation-point_mass"] = dict(
    env="PixelGoalPointMass-v0", policy_kwargs=encoder_options(shared_translation=False)
)
# Act with TD3's Polyak-averaged actor: the misses are whole goals that flip between evaluations 2k updates apart.
# With --diagnostics the online actor of the same runs is evaluated too (online_actor in evaluations.jsonl).
# Point_mass ships it ("main-point_mass"); its online-actor row turns it off.
ROWS["target_actor-reacher"] = dict(
    env="PixelGoalReacher-v0", policy_kwargs=dict(predict_with_target_actor=True), **ONE_STEP_NO_PENALTY
)
ROWS["online_actor-point_mass"] = dict(env="PixelGoalPointMass-v0", policy_kwargs=dict(predict_with_target_actor=False))
# Every learning rate (heads, encoder, bilinear W) linear to 0 at the last update (the zoo's lin_1e-3): the evaluations
# of one point_mass seed swing by 0.1-0.2 between 2k updates at the constant 1e-3.
ROWS["lr_linear-point_mass"] = dict(
    env="PixelGoalPointMass-v0",
    learning_rate=linear_schedule(1e-3),
    policy_kwargs=dict(contrastive_lr=linear_schedule(1e-3)),
)
# Half the control period at the same episode duration (10 s): a bang-bang policy's overshoot into a wall, and its
# limit cycle at a goal, scale with the distance covered per step (up to 0.02 m at action_repeat 10).
ROWS["action_repeat_5-point_mass"] = dict(env="PixelGoalPointMass-v0", env_kwargs=dict(action_repeat=5, episode_length=100))
# ... with the discount horizon of the shipped config in seconds: 1 / (1 - gamma) steps of 0.1 s, 4 s (0.975 ** 2 ~ 0.95).
ROWS["action_repeat_5_gamma_0.975-point_mass"] = dict(
    env="PixelGoalPointMass-v0", env_kwargs=dict(action_repeat=5, episode_length=100), gamma=0.975
)
# Two env steps per gradient update: the same 20k updates learn from 800 episodes instead of 400 (more goals, more
# wall visits), at the cost of the extra env steps.
ROWS["train_freq_2-point_mass"] = dict(env="PixelGoalPointMass-v0", train_freq=2)
# One and four agent steps per update on reacher with its penalty, beside the entry's two ("main-reacher"): an update
# costs far more than an agent step, so more experience per update costs little wall clock (docs/benchmarks.md, "Agent
# steps per update").
for _freq in (1, 4):
    ROWS[f"train_freq_{_freq}-reacher"] = dict(env="PixelGoalReacher-v0", train_freq=_freq)
# Half TD3's target policy smoothing (0.2, clip 0.5): the critic's target averages over the next action, which
# flattens Q in the action where the last centimetres to a goal need a precise one.
ROWS["target_noise_0.1-point_mass"] = dict(env="PixelGoalPointMass-v0", target_policy_noise=0.1, target_noise_clip=0.25)
# Half the translation: the contrastive loss makes a frame's latent invariant to shifts of up to 2 * pad pixels
# between anchor and positive, 4 px at pad 2, about the success radius and the misses' resting error.
ROWS["augmentation_pad_1-point_mass"] = dict(env="PixelGoalPointMass-v0", policy_kwargs=encoder_options(augmentation_pad=1))
# Half the discount horizon (gamma 0.9, 10 steps of 0.2 s): near a goal a seed pins, the critic's value of resting
# peaked 3-4 cm off it while the encoder reward peaks on it, and the dense reward already guides from afar.
ROWS["gamma_0.9-point_mass"] = dict(env="PixelGoalPointMass-v0", gamma=0.9)
# Critic-only routing with the shared translation and the target actor set here, so the row keeps its meaning if the
# entry changes.
ROWS["routing-critic-target_actor-point_mass"] = dict(
    env="PixelGoalPointMass-v0",
    encoder_gradients="critic",
    policy_kwargs=dict(features_extractor_kwargs=dict(shared_translation=True), predict_with_target_actor=True),
)
# Three critics, the target taking the minimum of all three (Maxmin Q-learning's pessimism, one step past TD3's twin
# minimum): at every pinned wall goal the critic scores the actor's push into the wall above rest while its own
# backup scores it below, an overestimate at the action the actor picks.
ROWS["n_critics_3-point_mass"] = dict(env="PixelGoalPointMass-v0", policy_kwargs=dict(n_critics=3))
# Half HER's relabelling (n_sampled_goal 2: 2 of 3 goals relabelled, against 4 of 5): a third of each batch, not a
# fifth, keeps the env's own goal. HER's future goals are states the agent reached; only the env's goals show the
# critic the goals an episode missed, like the pinned wall goals.
ROWS["n_sampled_goal_2-point_mass"] = dict(env="PixelGoalPointMass-v0", replay_buffer_kwargs=dict(n_sampled_goal=2))
# Twice the exploration noise (std 0.2, TD3's default 0.1): at a wall goal the actor's push saturates at the action
# bound, so 0.1 noise barely spreads the actions the critic sees there; its push-over-rest ranking is never tested
# against the rest action that would hold the goal.
ROWS["noise_std_0.2-point_mass"] = dict(env="PixelGoalPointMass-v0", noise_type="normal", noise_std=0.2)
# The actor (and the target networks) step every 4th critic update instead of every 2nd, so the actor
# follows a critic that has had longer to correct its push-over-rest overestimate at the wall goals.
ROWS["policy_delay_4-point_mass"] = dict(env="PixelGoalPointMass-v0", policy_delay=4)
# Half the exploration noise (std 0.05): the episodes stay closer to the deterministic policy the evaluation runs, and
# a mass resting on a goal jitters less.
ROWS["noise_std_0.05-point_mass"] = dict(env="PixelGoalPointMass-v0", noise_type="normal", noise_std=0.05)
# HER relabelling 4 of 5 goals, against the 8 of 9 point_mass ships ("main-point_mass"): future goals are states the
# agent reached, so more of them label more resting states near a wall with the success reward.
ROWS["n_sampled_goal_4-point_mass"] = dict(env="PixelGoalPointMass-v0", replay_buffer_kwargs=dict(n_sampled_goal=4))
# Drop-off study (paper IV.B): a slower-moving momentum encoder, which labels the rewards and the critic targets.
for _tau in (0.01,):
    ROWS[f"dropoff-encoder_tau_{_tau}-point_mass"] = dict(env="PixelGoalPointMass-v0", encoder_tau=_tau)
# FetchReach's drop-off: the shipped config freezes the reward encoder at 5000 updates ("main-fetch_reach"); this row
# keeps the reward online throughout.
ROWS["online_reward-fetch_reach"] = dict(env="PixelGoalFetchReach-v0", policy_kwargs=dict(freeze_reward_encoder_at=None))
# Gradient routing on point_mass (paper Figure 6): with the online reward, and as in the paper with the pretrained one
# (without the contrastive loss nothing else shapes the online reward's latent space). The routes through the actor
# loss are experiments/reproduce.py's rows.
for _routing in ("critic", "critic+contrastive"):
    ROWS[f"routing-{_routing}"] = dict(env="PixelGoalPointMass-v0", encoder_gradients=_routing)
    ROWS[f"routing_pretrained-{_routing}"] = dict(env="PixelGoalPointMass-v0", encoder_gradients=_routing, pretrained=True)
# Critic-only routing ships for reacher and FetchReach ("main-*"); these rows train the encoder with the contrastive
# loss too.
for _short in ("reacher", "fetch_reach"):
    ROWS[f"routing-critic+contrastive-{_short}"] = dict(
        env=ENV_IDS[_short], encoder_gradients="critic+contrastive", **ONE_STEP_NO_PENALTY
    )
# Pose copying: the entries ("main-*_pose", their runs in results/runs/main-*_pose) train at LEXA's one update per 5
# agent steps (orybkin/lexa, train_every 5) with the pre-tanh penalty. Beside them, twice that experience per update,
# and one agent step per update without the penalty (the entries' former config, its runs in
# results/runs/train_freq_1-*_pose).
for _short in POSE_ENV_IDS:
    ROWS[f"train_freq_10-{_short}"] = dict(env=POSE_ENV_IDS[_short], train_freq=10)
    ROWS[f"train_freq_1-{_short}"] = dict(env=POSE_ENV_IDS[_short], **ONE_STEP_NO_PENALTY)
    # The control that separates the reward from the learner: the same agent with the benchmark's true success as a
    # sparse 0 / -1 reward, and minus the benchmark's joint error scaled to [-1, 0].
    for _fn in ("oracle", "oracle_dense"):
        ROWS[f"{_fn}-{_short}"] = dict(env=POSE_ENV_IDS[_short], replay_buffer_kwargs=dict(reward_fn=_fn))
# The entries with DrQ-v2's exploration noise, std 1.0 decaying linearly to 0.1 (the state study's best option,
# "state-noise_decay-*"), with the encoder's reward and with the oracle's. The decay spans the agent steps of a run's
# updates: 126k for the entries' 25k updates, 251k for 50k updates (the "_50k" rows, to run with --updates 50000).
for _short in POSE_ENV_IDS:
    for _suffix, _decay_steps in (("", 126000), ("_50k", 251000)):
        _noise = dict(noise_type="normal", noise_std=f"linear(1.0,0.1,{_decay_steps})")
        ROWS[f"noise_decay{_suffix}-{_short}"] = dict(env=POSE_ENV_IDS[_short], **_noise)
        ROWS[f"oracle_noise_decay{_suffix}-{_short}"] = merge_kwargs(
            ROWS[f"noise_decay{_suffix}-{_short}"], dict(replay_buffer_kwargs=dict(reward_fn="oracle"))
        )
# The true-state control of the pose entries (observation "state": stock TD3 with StateHerReplayBuffer on the true
# state, the benchmark's success as a sparse reward; docs/pose.md, "The state study"). Each row adds one option to the
# one before it: a horizon of 100 steps, OGBench's goal mix, commanded goals from the replay buffer, 3-step returns,
# one update per 2 agent steps instead of 5 (2.5 times the updates from the same experience).
OGBENCH_GOAL_MIX = dict(current=0.2, future=0.5, random=0.3, future_discount=0.99)
STATE_STUDY_STEPS: dict[str, dict[str, Any]] = {
    "entry": {},
    "gamma_0.99": dict(gamma=0.99),
    "goal_mix": dict(replay_buffer_kwargs=dict(goal_mix=OGBENCH_GOAL_MIX)),
    "commanded": dict(commanded_goals=True),
    "n_step_3": dict(n_steps=3),
    "train_freq_2": dict(train_freq=2),
}
for _short in POSE_ENV_IDS:
    _row = dict(env=POSE_ENV_IDS[_short], observation="state", replay_buffer_kwargs=dict(reward_fn="oracle"))
    for _name, _step in STATE_STUDY_STEPS.items():
        _row = merge_kwargs(_row, _step)
        ROWS[f"state-{_name}-{_short}"] = _row
    # The entry with DrQ-v2's exploration noise, std 1.0 decaying linearly to 0.1 over the 500k agent steps.
    ROWS[f"state-noise_decay-{_short}"] = merge_kwargs(
        ROWS[f"state-entry-{_short}"], dict(noise_type="normal", noise_std="linear(1.0,0.1,500000)")
    )
# Reacher's entry at one agent step per update without its penalty on the actor's pre-tanh output
# (docs/contrastive_td3.md, "Dead seeds").
ROWS["pre_tanh_0-reacher"] = dict(env="PixelGoalReacher-v0", **ONE_STEP_NO_PENALTY)


def run_inverse_baseline(env_id: str, env_kwargs: dict[str, Any], args: argparse.Namespace, out: Path) -> dict:
    """Paper III.F: fit the inverse model on random-policy data (``--updates`` steps), then the same evaluation."""
    from sb3_pixgoal.baselines import InverseModel
    from sb3_pixgoal.data.datasets import collect_dataset
    from sb3_pixgoal.training.callbacks import evaluate_goal_success
    from sb3_pixgoal.training.eval_sets import make_eval_pairs

    env = gym.make(env_id, **env_kwargs)
    dataset = collect_dataset(env, n_episodes=args.inverse_episodes, seed=args.seed, progress_bar=False)
    model = InverseModel(env.observation_space, env.action_space, seed=args.seed, device="cpu")
    model.set_logger(configure(str(out), ["csv"]))
    model.fit(dataset, n_updates=args.updates)
    model.save(out / "inverse_model.pt")
    envs = [gym.make(env_id, **env_kwargs) for _ in range(10)]
    metrics = evaluate_goal_success(model, envs, make_eval_pairs(envs[0], **eval_set_kwargs(args)))
    metrics.update(timesteps=0, n_updates=args.updates)
    with open(out / "evaluations.jsonl", "a") as file_handler:
        file_handler.write(json.dumps(metrics) + "\n")
    return metrics


def pretrain_reward_encoder(env_id: str, env_kwargs: dict[str, Any], args: argparse.Namespace, out: Path) -> str:
    """
    The frozen reward encoder of the ``pretrained-*`` rows: CURL alone on the frames and goal frames of
    ``--pretrain-episodes`` random-policy episodes, ``--pretrain-updates`` steps. Done once per run folder.

    :return: Path of the saved encoder.
    """
    import numpy as np

    from sb3_pixgoal.common.encoders import PixelEncoder, save_pixel_encoder
    from sb3_pixgoal.data.datasets import collect_dataset
    from sb3_pixgoal.data.pretraining import pretrain_encoder

    path = out / "reward_encoder.pt"
    if path.exists():
        return str(path)
    data = collect_dataset(gym.make(env_id, **env_kwargs), args.pretrain_episodes, seed=10_000 + args.seed, progress_bar=False)
    frames = np.concatenate([data["frames"].reshape(-1, *data["frames"].shape[2:]), data["goal_frames"]])
    th.manual_seed(args.seed)  # the encoder's and the CURL head's initialisation, as `sb3-pixgoal pretrain-encoder`
    encoder = PixelEncoder(frames.shape[1:])
    losses = pretrain_encoder(encoder, frames, args.pretrain_updates, seed=args.seed, progress_bar=False)
    save_pixel_encoder(encoder, str(path))
    summary = dict(n_frames=len(frames), updates=args.pretrain_updates, loss_first=losses[0], loss_last=losses[-1])
    (out / "reward_encoder.json").write_text(json.dumps(summary, indent=2))
    return str(path)


def make_sb3_her_baseline(env: gym.Env, hyperparams: dict[str, Any], seed: int) -> Any:
    """Stock SB3 TD3 + HerReplayBuffer, MultiInputPolicy defaults, the env's pixel-space reward; shared TD3 settings."""
    from stable_baselines3 import HerReplayBuffer

    shared = {
        key: hyperparams[key] for key in ("buffer_size", "learning_starts", "batch_size", "learning_rate", "gamma", "tau")
    }
    her = {key: value for key, value in hyperparams["replay_buffer_kwargs"].items() if key != "reward_fn"}
    # The entry's exploration noise if it sets one, else ContrastiveTD3's default, so both explore alike.
    n_actions = env.action_space.shape[0]
    default_noise = NormalActionNoise(np.zeros(n_actions), DEFAULT_NOISE_STD * np.ones(n_actions))
    action_noise = apply_zoo_action_noise(hyperparams, env.action_space).get("action_noise", default_noise)
    return TD3(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=her,
        seed=seed,
        action_noise=action_noise,
        **shared,
    )


def eval_set_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """
    The evaluation set of ``--eval-protocol``: the development pairs, the paper protocol on seed 1234, or the env's
    benchmark goals from ``--n-eval`` (default 2) development starts each.
    """
    if args.eval_protocol == "paper":
        n = args.n_eval or 10
        return dict(eval_set=1234, protocol="paper", n_starts=n, n_goals=n)
    if args.eval_protocol == "benchmark":
        return dict(eval_set="dev", protocol="benchmark", n_starts=args.n_eval or 2)
    return dict(eval_set="dev", protocol="pairs", n_pairs=args.n_eval or 100)


def eval_protocol_of(parser: argparse.ArgumentParser, args: argparse.Namespace, env_id: str) -> str:
    """
    :param parser: The command line's parser, which reports a misfit.
    :param args: The parsed command line.
    :param env_id: The row's env.
    :return: ``--eval-protocol``, by default ``"benchmark"`` for a pose env and ``"pairs"`` for the others; the
        benchmark protocol is refused for the others, and the rest for a pose env.
    """
    is_pose = env_id in POSE_ENV_IDS.values()
    protocol = args.eval_protocol or ("benchmark" if is_pose else "pairs")
    if is_pose and protocol != "benchmark":
        parser.error(f"{args.row!r} is scored on its env's benchmark goals: drop --eval-protocol or pass benchmark.")
    if protocol == "benchmark" and not is_pose:
        parser.error(f"--eval-protocol benchmark needs an env with benchmark goals ({', '.join(POSE_ENV_IDS.values())}).")
    return protocol


def steps_per_update(model: Any) -> float:
    """
    Env steps per gradient update, so that ``--updates``, ``--eval-freq`` and ``--checkpoint-freq`` count updates
    whatever ``train_freq`` a row sets.

    :param model: An off-policy SB3 model.
    :return: ``train_freq / gradient_steps`` (``gradient_steps`` -1 means one update per env step).
    """
    if model.train_freq.unit.value != "step":
        raise SystemExit(f"train_freq must count steps to convert --updates into env steps, got {model.train_freq}")
    gradient_steps = model.gradient_steps if model.gradient_steps > 0 else model.train_freq.frequency
    return model.train_freq.frequency / gradient_steps


def wrap_env(
    env: gym.Env, wrapping: Mapping[str, Any], env_wrappers: Mapping[str, Callable[[gym.Env, Any], gym.Env]]
) -> gym.Env:
    """
    :param env: An env.
    :param wrapping: Row keys of ``env_wrappers`` -> the row's values, in the order they wrap.
    :param env_wrappers: Row keys -> a function of (env, the row's value) that returns the wrapped env.
    :return: ``env`` wrapped by each.
    """
    for key, value in wrapping.items():
        env = env_wrappers[key](env, value)
    return env


#: Row keys that shape the training env: ``curriculum`` and ``commanded_goals`` (True), ``observation`` ("state").
ROW_ENV_KEYS = ("curriculum", "commanded_goals", "observation")


def training_env(
    env_id: str,
    env_kwargs: dict[str, Any],
    row_env: dict[str, Any],
    zoo_wrapper: Any,
    hyperparams: dict[str, Any],
    wrapping: Mapping[str, Any],
    env_wrappers: Mapping[str, Callable[[gym.Env, Any], gym.Env]],
) -> tuple[gym.Env, list]:
    """
    :param env_id: The row's env.
    :param env_kwargs: Its constructor kwargs.
    :param row_env: The row's :data:`ROW_ENV_KEYS`.
    :param zoo_wrapper: The zoo entry's ``env_wrapper`` (None: none).
    :param hyperparams: The row's algorithm kwargs (they choose the true-state reward).
    :param wrapping: Row keys of ``env_wrappers`` -> the row's values.
    :param env_wrappers: Further wrappers, applied last but for the true-state view.
    :return: The training env and the callbacks its goals need.
    """
    env = gym.make(env_id, **env_kwargs)
    if zoo_wrapper is not None:
        env = parse_env_wrapper(zoo_wrapper)(env)
    callbacks: list = []
    if row_env.get("curriculum"):
        env = GoalPoolWrapper(env, pool_ratio=0.5)
        callbacks.append(DiverseGoalCurriculumCallback(n_goals=32, n_candidates=1024, refresh_freq=1000))
    if row_env.get("commanded_goals"):
        env = GoalPoolWrapper(env, pool_ratio=1.0)
        callbacks.append(ReplayGoalsCallback(refresh_freq=env_kwargs.get("episode_length", 50)))
    env = wrap_env(env, wrapping, env_wrappers)
    if row_env.get("observation") == "state":
        env = make_state_env(env, hyperparams)
        callbacks.append(ReachedFractionCallback())
    return env, callbacks


def main(
    argv: list[str] | None = None,
    rows: Mapping[str, dict[str, Any]] = ROWS,
    algo_class: type[ContrastiveTD3] = ContrastiveTD3,
    env_wrappers: Mapping[str, Callable[[gym.Env, Any], gym.Env]] | None = None,
    description: str | None = __doc__,
    eval_wrapped: Collection[str] = (),
) -> None:
    """
    Run the row named on the command line.

    :param argv: Command-line arguments; None reads ``sys.argv``.
    :param rows: Row name -> row, as in :data:`ROWS`.
    :param algo_class: The class that builds and resumes the model of a row without a ``baseline``.
    :param env_wrappers: Further row keys, each -> a function of (training env, the row's value) that returns the
        wrapped env. They wrap it last, in this order, and config.json records them beside the hyperparameters.
    :param description: The ``--help`` text.
    :param eval_wrapped: The keys of ``env_wrappers`` whose wrapper changes the observations: it wraps the
        evaluation envs too, in the same order, so that the policy is scored on what it was trained on.
    """
    env_wrappers = env_wrappers or {}
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("row", nargs="?")
    parser.add_argument("--list", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--updates", type=int, default=20_000, help="Gradient updates (one per env step unless the row sets train_freq)."
    )
    parser.add_argument("--eval-freq", type=int, default=2000, help="Gradient updates between evaluations.")
    parser.add_argument(
        "--n-eval",
        type=int,
        default=None,
        help="Pairs of the evaluation (default 100; n x n, default 10, for paper; starts per goal, default 2, for benchmark).",
    )
    parser.add_argument(
        "--eval-protocol",
        default=None,
        choices=["pairs", "paper", "benchmark"],
        help="pairs (default): each pair with its own goal, on the development set; paper: the 10 x 10 protocol on the "
        "seed-1234 set of the paper-protocol tables; benchmark (default of the pose rows, and only "
        "there): the env's benchmark goals.",
    )
    parser.add_argument("--output", default="runs")
    parser.add_argument("--checkpoint-freq", type=int, default=2000, help="Gradient updates between resumable checkpoints.")
    parser.add_argument("--inverse-episodes", type=int, default=200, help="Random-policy episodes for the inverse model.")
    parser.add_argument("--pretrain-episodes", type=int, default=200, help="Random-policy episodes, pretrained rows.")
    parser.add_argument("--pretrain-updates", type=int, default=5000, help="CURL steps of the pretrained reward encoder.")
    parser.add_argument(
        "--diagnostics",
        action="store_true",
        help="Also log the critic at rest on each goal and, for a target-actor model, its online actor's evaluation.",
    )
    parser.add_argument("--threads", type=int, default=None, help="Torch threads (1 per run when running two at once).")
    args = parser.parse_args(argv)
    if args.threads:
        th.set_num_threads(args.threads)
    if args.list or args.row is None:
        print("\n".join(rows))
        return
    row = dict(rows[args.row])
    env_id = row.pop("env")
    args.eval_protocol = eval_protocol_of(parser, args, env_id)
    out = Path(args.output) / args.row / f"seed{args.seed}"
    state_or_baseline = row.get("observation") == "state" or row.get("baseline") == "sb3_her"
    run = Run(out, TD3 if state_or_baseline else algo_class, settings_file="config.json")
    with contextlib.ExitStack() as held:
        try:
            held.enter_context(run.held())  # before the folder is read or written: a live run keeps it
        except (RunLockedError, FileExistsError) as error:
            print(f"reproduce.py: error: {error}", file=sys.stderr)
            raise SystemExit(2) from None
        train_row(run, args, env_id, row, algo_class, env_wrappers, eval_wrapped)


def train_row(
    run: Run,
    args: argparse.Namespace,
    env_id: str,
    row: dict[str, Any],
    algo_class: type[ContrastiveTD3],
    env_wrappers: Mapping[str, Callable[[gym.Env, Any], gym.Env]],
    eval_wrapped: Collection[str],
) -> None:
    """
    Train a row's run in its folder, which this process holds: resumed from its last complete checkpoint if it has
    one, with the config it started with.

    :param run: The run.
    :param args: The parsed command line.
    :param env_id: The row's env.
    :param row: The row's other keys (as in :data:`ROWS`).
    :param algo_class: The class of a row without a ``baseline``.
    :param env_wrappers: As :func:`main` takes them.
    :param eval_wrapped: As :func:`main` takes them.
    """
    out = run.folder
    row_env = {key: row.pop(key) for key in ROW_ENV_KEYS if key in row}
    observation = row_env.get("observation", "pixels")
    wrapping = {key: row.pop(key) for key in env_wrappers if key in row}
    baseline = row.pop("baseline", None)
    pretrained = row.pop("pretrained", False)
    hyperparams, env_kwargs = load_zoo_entry(env_id)
    zoo_wrapper = read_zoo_entry(env_id).get("env_wrapper")
    env_kwargs = {**env_kwargs, **row.pop("env_kwargs", {})}
    hyperparams = merge_kwargs(hyperparams, row)
    if pretrained:
        reward_encoder = pretrain_reward_encoder(env_id, env_kwargs, args, out)
        hyperparams = merge_kwargs(hyperparams, dict(policy_kwargs=dict(reward_encoder=reward_encoder)))
    # Only keys that are set, so that the config.json of earlier runs still matches on resume.
    wrapper = dict(wrapping)
    if zoo_wrapper is not None:
        wrapper["env_wrapper"] = zoo_wrapper
    wrapper.update({key: value for key, value in row_env.items() if key != "curriculum"})
    config = json.loads(json.dumps(dict(env=env_id, env_kwargs=env_kwargs, **wrapper, **hyperparams), default=str))
    resumed = bool(list_checkpoints(str(run.checkpoints)))
    if resumed:  # the checkpoint carries the old hyperparameters; rewriting config.json would misrecord the run
        try:
            run.check_settings(config)
        except ValueError as error:
            print(f"reproduce.py: error: {args.row!r}: {error}", file=sys.stderr)
            raise SystemExit(2) from None
    with run.start(config, new=False):
        if baseline == "inverse":
            metrics = run_inverse_baseline(env_id, env_kwargs, args, out)
            metrics.update(row=args.row, seed=args.seed)
            write_json_atomic(str(out / "final.json"), metrics)
            print(json.dumps(metrics))
            return
        env, callbacks = training_env(env_id, env_kwargs, row_env, zoo_wrapper, hyperparams, wrapping, env_wrappers)
        eval_wrapping = {key: value for key, value in wrapping.items() if key in eval_wrapped}

        def eval_wrapper(eval_env: gym.Env) -> gym.Env:
            eval_env = wrap_env(eval_env, eval_wrapping, env_wrappers)
            return make_state_env(eval_env, hyperparams) if observation == "state" else eval_env

        def build() -> Any:
            kwargs = apply_zoo_action_noise(hyperparams, env.action_space)
            if baseline == "sb3_her":
                return make_sb3_her_baseline(env, hyperparams, args.seed)
            if observation == "state":
                return make_state_control(env, kwargs, args.seed)
            return algo_class("MultiInputPolicy", env, seed=args.seed, **kwargs)

        # A killed run continues from its last complete checkpoint (model + replay buffer).
        model, resumed, notices = run.build_or_resume(env, build, resume=resumed)
        for notice in notices:
            print(notice)
        run.set_logger(model, ["csv", "log"], resumed)
        env_steps_per_update = steps_per_update(model)  # the callbacks count env steps
        row_callbacks, callback = run.callbacks(
            math.ceil(args.checkpoint_freq * env_steps_per_update),
            checkpoint_keep=1,
            eval_env=env_id,
            eval_freq=math.ceil(args.eval_freq * env_steps_per_update),
            env_kwargs=env_kwargs,
            env_wrapper=eval_wrapper,
            critic_probes=args.diagnostics,
            other_actor=args.diagnostics,
            **eval_set_kwargs(args),
        )
        callbacks += row_callbacks
        start = time.time()
        run.learn(model, model.learning_starts + math.ceil(args.updates * env_steps_per_update), callbacks, resumed)
        assert callback is not None
        metrics = callback.evaluate()
        atomic_write(str(out / "final_model.zip"), model.save)
        atomic_write(str(out / "final_policy.zip"), model.policy.save)  # the networks alone: what results/ keeps
        # wall_clock_s: training time summed over every resumed segment; segment_wall_clock_s: this process only.
        metrics.update(
            row=args.row,
            seed=args.seed,
            wall_clock_s=wall_clock_seconds(out),
            segment_wall_clock_s=round(time.time() - start, 1),
        )
        write_json_atomic(str(out / "final.json"), metrics)
        print(json.dumps(metrics))


if __name__ == "__main__":
    main()
