"""
Optuna hyperparameter sampler of ContrastiveTD3 for rl-zoo3 (``--optimize``), registered by :mod:`sb3_pixgoal.zoo`.

rl-zoo3 calls ``sampler(trial, n_actions, n_envs, additional_args)`` and applies the returned dict on top of the
YAML (and ``-params``) hyperparameters, so keys it does not return (``buffer_size``, ``learning_starts``, ...) keep
their configured values. The sampled policy options go on top of the configured ``policy_kwargs``, key by key.
"""

import os
import socket
from typing import Any

import optuna

from sb3_pixgoal.contrastive_td3.arguments import ENCODER_GRADIENTS
from sb3_pixgoal.her.rewards import REWARD_FNS
from sb3_pixgoal.zoo.config import merge_kwargs, zoo_action_noise

#: Keys of the sampled parameters that belong to the replay buffer, not to the algorithm.
BUFFER_KEYS = ("reward_fn", "n_sampled_goal", "goal_selection_strategy")
#: Keys of the sampled parameters that are policy options -> their name in ``policy_kwargs``.
POLICY_KEYS = {"contrastive_learning_rate": "contrastive_lr"}
#: Keys of the sampled parameters that are encoder options (``policy_kwargs["features_extractor_kwargs"]``).
ENCODER_KEYS = ("augmentation_pad",)


def convert_contrastive_td3_params(
    sampled_params: dict[str, Any],
    her_kwargs: dict[str, Any] | None = None,
    policy_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """
    Turn Optuna's flat ``trial.params`` into ContrastiveTD3 / rl-zoo3 hyperparameters.

    Also registered as rl-zoo3's ``HYPERPARAMS_CONVERTER`` so that ``--trial-id`` reloads a stored trial.
    Action noise is returned as ``noise_type`` / ``noise_std``, which rl-zoo3 turns into an action noise object.

    :param sampled_params: ``trial.params`` (or the dict built by :func:`sample_contrastive_td3_params`)
    :param her_kwargs: The configured ``replay_buffer_kwargs``; sampled buffer keys are applied on top of them
    :param policy_kwargs: The configured ``policy_kwargs``; sampled policy and encoder keys are applied on top of them
    :return: Hyperparameters for ``ContrastiveTD3(**hyperparams)`` (after rl-zoo3's noise preprocessing)
    """
    hyperparams = dict(sampled_params)
    buffer_kwargs = dict(her_kwargs or {})
    for key in BUFFER_KEYS:
        if key in hyperparams:
            buffer_kwargs[key] = hyperparams.pop(key)
    if buffer_kwargs:
        hyperparams["replay_buffer_kwargs"] = buffer_kwargs
    sampled_policy = {name: hyperparams.pop(key) for key, name in POLICY_KEYS.items() if key in hyperparams}
    sampled_encoder = {key: hyperparams.pop(key) for key in ENCODER_KEYS if key in hyperparams}
    if sampled_encoder:
        sampled_policy["features_extractor_kwargs"] = sampled_encoder
    if sampled_policy:
        hyperparams["policy_kwargs"] = merge_kwargs(policy_kwargs or {}, sampled_policy)
    if "noise_std" in hyperparams:
        hyperparams["noise_type"] = "normal"
    return hyperparams


def sample_contrastive_td3_params(
    trial: optuna.Trial,
    n_actions: int,
    n_envs: int,
    additional_args: dict[str, Any],
    policy_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """
    Sample ContrastiveTD3 hyperparameters: TD3's (learning rate, tau, gamma, batch size, exploration noise),
    the encoder's (EMA ``encoder_tau``, contrastive learning rate and weight, translation ``augmentation_pad``,
    gradient routing) and the HER buffer's (latent ``reward_fn``, ``n_sampled_goal``, goal strategy).

    rl-zoo3 flags a HER buffer only when ``replay_buffer_class == HerReplayBuffer`` exactly, so for
    :class:`~sb3_pixgoal.EncoderHerReplayBuffer` (the algorithm's default, a subclass) ``using_her_replay_buffer``
    is False: the latent reward is then sampled too. With SB3's plain ``HerReplayBuffer`` only the goal
    relabelling keys are sampled, as it has no ``reward_fn``.

    :param trial: The Optuna trial
    :param n_actions: Action dimension (for the exploration noise)
    :param n_envs: Number of training envs (unused: one env per trial in optimisation)
    :param additional_args: rl-zoo3's ``using_her_replay_buffer`` and ``her_kwargs`` (configured buffer kwargs)
    :param policy_kwargs: The configured ``policy_kwargs``, which the sampled policy options update
    :return: Hyperparameters that override the configured ones for this trial
    """
    # Which machine and process ran the trial, for sweeps that share one storage across machines
    trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
    params: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "contrastive_learning_rate": trial.suggest_float("contrastive_learning_rate", 1e-4, 3e-3, log=True),
        "tau": trial.suggest_float("tau", 0.002, 0.05, log=True),
        "encoder_tau": trial.suggest_float("encoder_tau", 0.01, 0.2, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [32, 64, 128, 256]),
        "gamma": trial.suggest_categorical("gamma", [0.9, 0.95, 0.98, 0.99]),
        "noise_std": trial.suggest_float("noise_std", 0.05, 0.5),
        "pre_tanh_coef": trial.suggest_categorical("pre_tanh_coef", [0.0, 1e-4, 1e-3, 1e-2]),
        # Small pads only: a shift larger than the success radius blurs what "reached" means (see DESIGN.md)
        "augmentation_pad": trial.suggest_categorical("augmentation_pad", [0, 1, 2, 4]),
        "encoder_gradients": trial.suggest_categorical("encoder_gradients", list(ENCODER_GRADIENTS)),
        "n_sampled_goal": trial.suggest_int("n_sampled_goal", 1, 8),
        "goal_selection_strategy": trial.suggest_categorical("goal_selection_strategy", ["future", "final", "episode"]),
    }
    if not additional_args.get("using_her_replay_buffer", False):
        # "oracle" (true state) and "env" are baselines, not something to tune towards
        params["reward_fn"] = trial.suggest_categorical("reward_fn", sorted(REWARD_FNS))
    hyperparams = convert_contrastive_td3_params(params, additional_args.get("her_kwargs"), policy_kwargs)
    # The optimisation objective does not run rl-zoo3's noise preprocessing: build the noise object here
    noise_type, noise_std = hyperparams.pop("noise_type"), hyperparams.pop("noise_std")
    hyperparams["action_noise"] = zoo_action_noise(noise_type, noise_std, n_actions)
    return hyperparams
