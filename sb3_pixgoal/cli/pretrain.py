"""``sb3-pixgoal pretrain-encoder``: CURL-pretrain a pixel encoder on a collected dataset, for a frozen reward encoder."""

import argparse
import json
from pathlib import Path

import numpy as np

from sb3_pixgoal.cli.common import DATASET, add_progress_argument, check_output_file, existing_file


def pretrain(args: argparse.Namespace) -> dict:
    """
    Pretrain a :class:`PixelEncoder` with the contrastive loss alone and save it with ``save_pixel_encoder``.

    :param args: Parsed command-line arguments.
    :return: A summary: file, first and last losses (also written beside the encoder as ``<name>.json``).
    """
    import torch as th

    from sb3_pixgoal.common.encoders import PixelEncoder, save_pixel_encoder
    from sb3_pixgoal.data.datasets import load_dataset
    from sb3_pixgoal.data.pretraining import pretrain_encoder

    # The encoder and its summary beside it (<name>.json).
    for path in (args.output, str(Path(args.output).with_suffix(".json"))):
        check_output_file(path, inputs=[args.dataset])
    th.manual_seed(args.seed)
    data = load_dataset(existing_file(args.dataset, DATASET))
    frames = data["frames"].reshape(-1, *data["frames"].shape[2:])
    if args.include_goals:
        frames = np.concatenate([frames, data["goal_frames"]])
    encoder = PixelEncoder(
        frames.shape[1:],
        features_dim=args.features_dim,
        n_filters=tuple(args.n_filters),
        strides=tuple(args.strides),
        augmentation_pad=args.augmentation_pad,
    )
    losses = pretrain_encoder(
        encoder,
        frames,
        args.updates,
        batch_size=args.batch_size,
        learning_rate=args.learning_rate,
        contrastive_learning_rate=args.contrastive_learning_rate,
        tau=args.tau,
        seed=args.seed,
        device=args.device,
        progress_bar=not args.no_progress,
    )
    output = Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    save_pixel_encoder(encoder.cpu(), str(output))
    window = max(1, min(10, len(losses) // 4))
    summary = dict(
        output=str(output),
        env=data["env_id"],
        n_frames=len(frames),
        updates=args.updates,
        batch_size=min(args.batch_size, len(frames)),
        loss_first=float(np.mean(losses[:window])) if losses else None,
        loss_last=float(np.mean(losses[-window:])) if losses else None,
        encoder_kwargs={key: list(value) if isinstance(value, tuple) else value for key, value in encoder.kwargs.items()},
    )
    output.with_suffix(".json").write_text(json.dumps(dict(summary, losses=losses), indent=2))
    return summary


def add_parser(commands: "argparse._SubParsersAction") -> None:
    """
    Register ``pretrain-encoder``.

    :param commands: The subparsers of ``sb3-pixgoal``.
    """
    parser = commands.add_parser(
        "pretrain-encoder",
        help="Pretrain a contrastive (CURL) pixel encoder on a collected dataset.",
        description="Train a PixelEncoder with the CURL loss alone on the frames of a dataset (from `collect`) and "
        "save it in the form ContrastiveTD3(policy_kwargs=dict(reward_encoder=PATH)) loads.",
    )
    parser.add_argument("dataset", help="Dataset .npz from `sb3-pixgoal collect`.")
    parser.add_argument("--updates", type=int, default=5000, help="Gradient steps.")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--learning-rate", type=float, default=1e-3, help="Encoder learning rate.")
    parser.add_argument("--contrastive-learning-rate", type=float, default=1e-3, help="Bilinear head learning rate.")
    parser.add_argument("--tau", type=float, default=0.05, help="EMA rate of the momentum encoder.")
    parser.add_argument("--features-dim", type=int, default=50)
    parser.add_argument("--n-filters", type=int, nargs="+", default=[16, 32, 32])
    parser.add_argument("--strides", type=int, nargs="+", default=[2, 2, 2])
    parser.add_argument("--augmentation-pad", type=int, default=2, help="Random translation margin (pixels).")
    parser.add_argument("--include-goals", action="store_true", help="Also train on the episodes' goal frames.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--output", default="encoders/encoder.pt", help="Output encoder (.pt); losses go to .json.")
    add_progress_argument(parser)
    parser.set_defaults(func=pretrain)
