"""``sb3-pixgoal train``: train ContrastiveTD3 and write the model, logs and a rollout image strip."""

import argparse
import ast
import json
from pathlib import Path
from typing import Any

import numpy as np


def _image_strip(frames: list[np.ndarray], goal: np.ndarray, scale: int = 3) -> np.ndarray:
    """Goal frame, a gap, then the agent's frames; channel-first RGB in, HWC BGR out (for cv2)."""
    gap = np.full((goal.shape[1], 4, 3), 255, np.uint8)
    tiles = [goal.transpose(1, 2, 0), gap] + [frame.transpose(1, 2, 0) for frame in frames]
    strip = np.concatenate(tiles, axis=1)[:, :, ::-1]
    return np.kron(strip, np.ones((scale, scale, 1), np.uint8))


def _policy_kwargs(text: str) -> dict[str, Any]:
    """Parse ``--policy-kwargs``: a Python dict literal (no calls: ``{"net_arch": [32, 32]}``, not ``dict(...)``)."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError) as error:
        raise ValueError(f"--policy-kwargs must be a Python dict literal, got {text!r}: {error}") from error
    if not isinstance(value, dict):
        raise ValueError(f"--policy-kwargs must be a dict literal, got {text!r}.")
    return value


def _run_args(args: argparse.Namespace) -> argparse.Namespace:
    """The arguments of this run: for ``--resume DIR`` the ones saved in ``DIR/args.json``, else as given (saved)."""
    from sb3_pixgoal.common.checkpoints import write_json_atomic

    if args.resume is None:
        _policy_kwargs(args.policy_kwargs)  # fail before anything is written
        output = Path(args.output)
        output.mkdir(parents=True, exist_ok=True)
        saved = {key: value for key, value in vars(args).items() if key not in ("func", "resume", "progress_bar")}
        write_json_atomic(str(output / "args.json"), saved)
        return args
    run = Path(args.resume)
    if not (run / "args.json").exists():
        raise FileNotFoundError(f"{run} has no args.json: --resume takes the --output folder of an earlier train run.")
    saved = json.loads((run / "args.json").read_text())
    return argparse.Namespace(**{**saved, "output": str(run), "resume": str(run), "progress_bar": args.progress_bar})


def _hyperparams(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    """The zoo config entry of ``--env`` (unless ``--config none``), then the flags given explicitly on top."""
    from sb3_pixgoal.zoo_config import load_zoo_entry

    hyperparams, env_kwargs = ({}, {}) if args.config == "none" else load_zoo_entry(args.env, args.config)
    for key in ("learning_starts", "buffer_size", "batch_size"):
        if getattr(args, key) is not None:
            hyperparams[key] = getattr(args, key)
    if args.reward_fn is not None:
        hyperparams["replay_buffer_kwargs"] = {**hyperparams.get("replay_buffer_kwargs", {}), "reward_fn": args.reward_fn}
    policy_kwargs = _policy_kwargs(args.policy_kwargs)
    if policy_kwargs:
        hyperparams["policy_kwargs"] = {**hyperparams.get("policy_kwargs", {}), **policy_kwargs}
    for key in ("image_size", "episode_length"):
        if getattr(args, key) is not None:
            env_kwargs[key] = getattr(args, key)
    return hyperparams, env_kwargs


def _log_formats(text: str) -> list[str]:
    """``--log-formats``, with tensorboard dropped (and said so) where the package is missing."""
    formats = [name.strip() for name in text.split(",") if name.strip()]
    if "tensorboard" in formats:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            print("tensorboard is not installed (pip install tensorboard): writing no TensorBoard logs")
            formats.remove("tensorboard")
    return formats


def train(args: argparse.Namespace) -> dict:
    """
    Train ContrastiveTD3 on a pixel goal env, then roll out the deterministic policy on a few seeded goals.

    With ``--checkpoint-freq N`` the model and replay buffer are checkpointed crash-safely every N steps in
    ``OUTPUT/checkpoints``; ``--resume OUTPUT`` continues from the newest complete one with the saved arguments.

    :param args: Parsed command-line arguments.
    :return: A summary (also written to ``summary.json``).
    """
    import cv2
    import gymnasium as gym
    from stable_baselines3.common.logger import configure

    from sb3_pixgoal import ContrastiveTD3
    from sb3_pixgoal.common.callbacks import GoalSuccessEvalCallback, rollout_episode
    from sb3_pixgoal.common.checkpoints import AtomicCheckpointCallback, load_latest_checkpoint, read_manifest, resume_logger
    from sb3_pixgoal.zoo_config import apply_zoo_action_noise, load_zoo_env_wrapper

    args = _run_args(args)
    output = Path(args.output)
    hyperparams, env_kwargs = _hyperparams(args)
    env = gym.make(args.env, **env_kwargs)
    # The zoo entry's env_wrapper (rl-zoo3's key) wraps the training env; the evaluations keep the env's own goals.
    wrap = None if args.config == "none" else load_zoo_env_wrapper(args.env, args.config)
    if wrap is not None:
        env = wrap(env)
    checkpoints = str(output / "checkpoints")
    resumed_from, buffer_size_at_resume = None, None
    if args.resume is not None and read_manifest(checkpoints) is not None:
        model = load_latest_checkpoint(checkpoints, env)
        resumed_from, buffer_size_at_resume = model.num_timesteps, model.replay_buffer.size()
    else:
        hyperparams = apply_zoo_action_noise(hyperparams, env.action_space)
        model = ContrastiveTD3("MultiInputPolicy", env, seed=args.seed, verbose=1, **hyperparams)
    # A resumed run continues progress.csv (rows after the last checkpoint appear twice, as those steps are redone).
    formats = _log_formats(args.log_formats)
    model.set_logger(resume_logger(str(output), formats) if args.resume else configure(str(output), formats))
    callbacks: list = []
    if args.checkpoint_freq:
        callbacks.append(AtomicCheckpointCallback(args.checkpoint_freq, checkpoints, keep_last=args.checkpoint_keep))
    if args.eval_freq:
        callbacks.append(
            GoalSuccessEvalCallback(
                args.env,
                n_starts=args.n_eval,
                n_goals=args.n_eval,
                eval_freq=args.eval_freq,
                env_kwargs=env_kwargs,
                best_model_save_path=str(output),
                log_path=str(output),
            )
        )
    callback = callbacks or None
    remaining = args.timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=callback, reset_num_timesteps=resumed_from is None, progress_bar=args.progress_bar)
    model.save(output / "model.zip")

    eval_env = gym.make(args.env, **env_kwargs)
    successes, distances, strips = [], [], []
    for episode in range(args.eval_episodes):
        observations, info = rollout_episode(model, eval_env, seed=10_000 + episode)
        successes.append(bool(info["is_success"]))
        distances.append(float(info["distance"]))
        frames = [obs["observation"] for obs in observations]
        strips.append(_image_strip(frames[:: max(1, len(frames) // 8)], observations[-1]["desired_goal"]))
    width = max(strip.shape[1] for strip in strips)
    grid = np.concatenate([np.pad(s, ((0, 6), (0, width - s.shape[1]), (0, 0)), constant_values=255) for s in strips])
    cv2.imwrite(str(output / "rollouts.png"), grid)
    summary = dict(
        env=args.env,
        timesteps=args.timesteps,
        num_timesteps=model.num_timesteps,
        n_updates=model._n_updates,
        resumed_from=resumed_from,
        replay_buffer_size_at_resume=buffer_size_at_resume,
        success_rate=float(np.mean(successes)),
        mean_final_distance=float(np.mean(distances)),
        output=str(output),
    )
    (output / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``train``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    p_train = commands.add_parser("train", help="Train ContrastiveTD3 on a pixel goal env and write model, logs, images.")
    p_train.add_argument("--env", default="PixelGoalReacher-v0", help="Registered env id.")
    p_train.add_argument("--timesteps", type=int, default=1500, help="Env steps to train for.")
    p_train.add_argument("--output", default="runs/train", help="Folder for model.zip, progress.csv, rollouts.png.")
    p_train.add_argument("--seed", type=int, default=0)
    p_train.add_argument(
        "--config",
        default=None,
        help="rl-zoo-style YAML whose entry for --env gives the hyperparameters (default: the shipped "
        "zoo_configs/contrastive_td3.yml; 'none': ContrastiveTD3's defaults). The flags below override it.",
    )
    p_train.add_argument("--image-size", type=int, default=None, help="Frame size (config / env default: 64).")
    p_train.add_argument("--episode-length", type=int, default=None, help="Agent steps per episode (default 50).")
    p_train.add_argument("--learning-starts", type=int, default=None, help="Env steps before the first update.")
    p_train.add_argument("--buffer-size", type=int, default=None, help="Replay capacity in transitions.")
    p_train.add_argument(
        "--reward-fn", default=None, help="Latent reward: cosine_sparse, cosine_dense, cosine_sqrt_dense, l2_sparse, ..."
    )
    p_train.add_argument("--batch-size", type=int, default=None, help="Minibatch size of each gradient step.")
    p_train.add_argument("--eval-freq", type=int, default=0, help="Success-rate evaluation every N steps (0: off).")
    p_train.add_argument("--n-eval", type=int, default=10, help="Starts and goals of that evaluation (N x N pairs).")
    p_train.add_argument("--eval-episodes", type=int, default=4, help="Seeded episodes of the final rollout image.")
    p_train.add_argument("--log-formats", default="stdout,csv,tensorboard", help="SB3 logger formats, comma-separated.")
    p_train.add_argument(
        "--policy-kwargs",
        default="{}",
        help='Policy kwargs as a Python dict literal, e.g. \'{"net_arch": [32, 32], "features_extractor_kwargs": '
        '{"features_dim": 16, "n_filters": [8, 8], "strides": [2, 2]}}\'.',
    )
    p_train.add_argument("--checkpoint-freq", type=int, default=0, help="Checkpoint model + replay buffer every N steps.")
    p_train.add_argument("--checkpoint-keep", type=int, default=2, help="Complete checkpoints kept on disk.")
    p_train.add_argument(
        "--resume", metavar="DIR", default=None, help="Continue the run in DIR from its last checkpoint (other flags ignored)."
    )
    p_train.add_argument("--progress-bar", action="store_true", help="Show a progress bar (needs tqdm and rich).")
    p_train.set_defaults(func=train)
