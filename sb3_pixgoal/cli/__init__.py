"""The ``sb3-pixgoal`` command line: one module per subcommand, each exposing ``add_parser(subparsers)``."""

import argparse
import importlib
import json
import os
import sys
import warnings
from collections.abc import Callable
from typing import Any, NoReturn

#: Subcommand modules, in ``--help`` order.
SUBCOMMANDS = ("train", "evaluate", "collect", "pretrain", "heatmap", "plot", "summary", "select_goals")
#: Exit status of an error the user can fix (argparse's).
USAGE_ERROR = 2
#: Exit status after Ctrl-C (128 + SIGINT, as shells report it).
INTERRUPTED = 130


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (argparse prints the usage first), exit status 2."""

    def error(self, message: str) -> NoReturn:
        """
        :param message: What is wrong with the arguments.
        """
        self.exit(USAGE_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """
    :return: The argument parser of ``sb3-pixgoal`` with every subcommand.
    """
    parser = OneLineParser(prog="sb3-pixgoal", description="Goal-reaching from pixels with ContrastiveTD3.")
    parser.add_argument("--debug", action="store_true", help="Show the traceback of an error instead of one line.")
    commands = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f"sb3_pixgoal.cli.{name}").add_parser(commands)
    return parser


def user_errors() -> tuple[type[Exception], ...]:
    """
    :return: The exceptions that mean bad input (a missing file, an unknown env, a model that does not fit, a bad
        value), reported as one line; anything else is a bug and keeps its traceback.
    """
    from gymnasium.error import Error as GymnasiumError

    from sb3_pixgoal.training.checkpoints import CheckpointError
    from sb3_pixgoal.training.run_lock import RunLockedError

    return (ValueError, TypeError, OSError, GymnasiumError, CheckpointError, RunLockedError)


def one_line_warnings(command: str) -> Callable[..., None]:
    """
    :param command: The subcommand that runs.
    :return: A ``warnings.showwarning`` that prints a warning as one line on stderr, ``sb3-pixgoal COMMAND: warning:
        ...``, as errors are printed.
    """

    def show(message: Warning | str, category: type[Warning], *args: Any, **kwargs: Any) -> None:
        print(f"sb3-pixgoal {command}: warning: {' '.join(str(message).split())}", file=sys.stderr)

    return show


def main(argv: list[str] | None = None) -> None:
    """
    Entry point of the ``sb3-pixgoal`` console script; prints the subcommand's JSON summary.

    :param argv: Arguments (defaults to ``sys.argv[1:]``).
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            if not args.debug:
                warnings.showwarning = one_line_warnings(args.command)
            summary = args.func(args)
    except user_errors() as error:
        if args.debug:
            raise
        message = " ".join(str(error).split()) or type(error).__name__
        print(f"sb3-pixgoal {args.command}: error: {message}", file=sys.stderr)
        sys.exit(USAGE_ERROR)
    except KeyboardInterrupt as interrupt:
        if args.debug:
            raise
        # A subcommand that leaves something to continue says how, in the interrupt's message.
        print(f"sb3-pixgoal {args.command}: interrupted{': ' if str(interrupt) else ''}{interrupt}", file=sys.stderr)
        sys.exit(INTERRUPTED)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
