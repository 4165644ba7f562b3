"""The ``sb3-pixgoal`` command line: one module per subcommand, each exposing ``add_parser(subparsers)``."""

import argparse
import importlib
import json
import os

#: Subcommand modules, in ``--help`` order.
SUBCOMMANDS = ("train", "evaluate", "collect", "pretrain", "heatmap", "plot", "select_goals")


def build_parser() -> argparse.ArgumentParser:
    """
    :return: The argument parser of ``sb3-pixgoal`` with every subcommand.
    """
    parser = argparse.ArgumentParser(prog="sb3-pixgoal", description="Goal-reaching from pixels with ContrastiveTD3.")
    commands = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f"sb3_pixgoal.cli.{name}").add_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> None:
    """
    Entry point of the ``sb3-pixgoal`` console script; prints the subcommand's JSON summary.

    :param argv: Arguments (defaults to ``sys.argv[1:]``).
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = build_parser().parse_args(argv)
    print(json.dumps(args.func(args)))


if __name__ == "__main__":
    main()
