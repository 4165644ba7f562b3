"""``sb3-pixgoal select-goals``: k diverse goal frames by encoder similarity (paper, Algorithm 4)."""

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pixgoal.cli.common import DATASET, add_encoder_arguments, add_progress_argument, encoder_from_args, existing_file


def load_candidates(args: argparse.Namespace) -> dict[str, Any]:
    """
    :param args: Parsed arguments with ``dataset`` or ``buffer``.
    :return: ``frames`` ``(N, C, H, W)``; for datasets ``states`` ``(N, S)`` and ``episode_step`` ``(N, 2)`` of each
        flat index (None for buffers, whose flat index is ``ring_row * n_envs + env``).
    """
    if args.dataset:
        from sb3_pixgoal.data.datasets import load_dataset

        data = load_dataset(existing_file(args.dataset, DATASET))
        n_episodes, n_frames = data["frames"].shape[:2]
        return dict(
            frames=data["frames"].reshape(-1, *data["frames"].shape[2:]),
            states=data["states"].reshape(n_episodes * n_frames, -1),
            episode_step=np.stack(np.divmod(np.arange(n_episodes * n_frames), n_frames), axis=1),
        )
    from stable_baselines3.common.save_util import load_from_pkl

    from sb3_pixgoal.contrastive_td3.compat import old_module_paths

    with old_module_paths():  # a buffer saved by an earlier version names them
        buffer = load_from_pkl(existing_file(args.buffer, "a replay buffer .pkl saved by model.save_replay_buffer()"))
    if not hasattr(buffer, "frames"):
        raise ValueError(f"{args.buffer} is not a saved EncoderHerReplayBuffer (it has no 'frames').")
    frames = buffer.frames[: buffer.size()]
    return dict(frames=frames.reshape(-1, *frames.shape[2:]), states=None, episode_step=None)


def image_grid(frames: np.ndarray, scale: int = 2, gap: int = 2) -> np.ndarray:
    """
    :param frames: ``(K, C, H, W)`` RGB frames.
    :param scale: Pixel upscaling.
    :param gap: White margin between tiles.
    :return: A near-square HWC BGR grid, for ``cv2.imwrite``.
    """
    k, _, h, w = frames.shape
    cols = int(np.ceil(np.sqrt(k)))
    rows = int(np.ceil(k / cols))
    grid = np.full((rows * (h + gap) + gap, cols * (w + gap) + gap, 3), 255, np.uint8)
    for i, frame in enumerate(frames):
        r, c = divmod(i, cols)
        top, left = gap + r * (h + gap), gap + c * (w + gap)
        grid[top : top + h, left : left + w] = frame.transpose(1, 2, 0)[:, :, ::-1]
    return np.kron(grid, np.ones((scale, scale, 1), np.uint8))


def select_goals(args: argparse.Namespace) -> dict:
    """
    Encode candidate frames, select ``k`` diverse ones, write the grid (PNG), indices and states (JSON), and the
    frames (npz).

    :param args: Parsed command-line arguments.
    :return: The indices (and true states for datasets) of the selected goals, and the files.
    """
    import cv2

    from sb3_pixgoal.data.goal_subsets import encode_frames, select_diverse_goals

    candidates = load_candidates(args)
    frames = candidates["frames"]
    rng = np.random.default_rng(args.seed)
    # Like the paper, select from a random batch of the data (all of it by default); indices stay global.
    pool = np.arange(len(frames))
    if args.n_candidates is not None and args.n_candidates < len(frames):
        pool = np.sort(rng.choice(len(frames), args.n_candidates, replace=False))
    latents = encode_frames(encoder_from_args(args), frames[pool], device=args.device, progress_bar=not args.no_progress)
    first = int(rng.integers(len(pool))) if args.first is None else int(np.searchsorted(pool, args.first))
    if args.first is not None and (first >= len(pool) or pool[first] != args.first):
        raise ValueError(f"--first {args.first} is not among the {len(pool)} candidate frames.")
    indices = [int(pool[i]) for i in select_diverse_goals(latents, args.k, first)]

    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(output / "goals.png"), image_grid(frames[indices]))
    result: dict[str, Any] = dict(indices=indices, n_candidates=len(pool), source=args.dataset or args.buffer)
    arrays = dict(frames=frames[indices], indices=np.array(indices))
    if candidates["states"] is not None:
        result["states"] = candidates["states"][indices].tolist()
        result["episode_step"] = candidates["episode_step"][indices].tolist()
        arrays["states"] = candidates["states"][indices]
    (output / "goals.json").write_text(json.dumps(result, indent=2))
    np.savez_compressed(output / "goals.npz", **arrays)
    return dict(result, output=str(output))


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``select-goals``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    parser = commands.add_parser(
        "select-goals",
        help="Select k diverse goal frames by encoder similarity (paper Algorithm 4).",
        description="Greedy farthest-point selection: start from one frame, then repeatedly add the frame whose "
        "largest cosine similarity to the selected goals is smallest. Writes goals.png, goals.json, goals.npz.",
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--dataset", help="Dataset .npz from `sb3-pixgoal collect`.")
    source.add_argument("--buffer", help="Replay buffer .pkl from model.save_replay_buffer().")
    add_encoder_arguments(parser)
    parser.add_argument("--k", type=int, default=16, help="Number of goals.")
    parser.add_argument("--first", type=int, default=None, help="Index of the first goal (default: seeded random).")
    parser.add_argument("--n-candidates", type=int, default=None, help="Random subset of frames to select from.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default="goals", help="Output folder.")
    add_progress_argument(parser)
    parser.set_defaults(func=select_goals)
