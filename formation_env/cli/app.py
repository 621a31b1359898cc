"""The ``formation`` parser, and ``main``, which runs the chosen command."""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import sys
from collections.abc import Iterator, Sequence
from typing import Any

from formation_env import __version__

from ..evaluation import BUILTIN_POLICIES, SHIPPED_AGENTS
from ..scenarios.builtin import SCENARIOS
from .compare import add_compare_parser, compare_command
from .dataset import add_dataset_parser, dataset_command
from .evaluate import add_evaluate_parser, evaluate_command
from .export import add_export_parser, export_command
from .optimum import add_optimum_parser, optimum_command
from .run import add_run_parser, run_command
from .scenario import add_scenario_parser, scenario_command
from .standing import add_standing_parser, standing_command
from .train import add_train_parser, train_command

COMMANDS = {
    "run": run_command,
    "evaluate": evaluate_command,
    "train": train_command,
    "compare": compare_command,
    "standing": standing_command,
    "optimum": optimum_command,
    "scenario": scenario_command,
    "export": export_command,
    "dataset": dataset_command,
}
"""Each subcommand's function: ``(args, parser) -> exit code``."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``formation``."""
    scenarios = ", ".join(
        f"{n} ({s.description.rstrip('.').replace('``', '')})"
        for n, s in SCENARIOS.items()
    )
    policies = "; ".join(f"{n}: {d}" for n, d in BUILTIN_POLICIES.items())
    agents = "; ".join(f"{n}: {d}" for n, d in SHIPPED_AGENTS.items())
    parser = argparse.ArgumentParser(
        prog="formation",
        description="Leader-follower formation control (Chen, Sun, Yang, IFAC "
        "2008): run the RH-LF controller and other policies, draw the paper's "
        "figures, and evaluate policies on scenarios and seeds.",
        epilog=f"Policies -- {policies}. Shipped agents -- {agents}. Scenarios -- "
        f"{scenarios}.",
    )
    parser.add_argument(
        "--version", action="version", version=f"formation {__version__}"
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_run_parser(commands)
    add_evaluate_parser(commands)
    add_train_parser(commands)
    add_compare_parser(commands)
    add_standing_parser(commands)
    add_optimum_parser(commands)
    add_scenario_parser(commands)
    add_export_parser(commands)
    add_dataset_parser(commands)
    return parser


class ClosedPipeStdout:
    """``sys.stdout`` that goes quiet once its reader is gone (``| head -1``).

    A write or flush that meets a closed pipe is dropped, and the standard
    output is pointed at the null device (so the interpreter's last flush
    finds nowhere closed either): the command goes on, writes its files and
    ends normally, without a traceback.
    """

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self.gone = False

    def write(self, text: str) -> int:
        """Write ``text``, unless the reader has gone."""
        if not self.gone:
            try:
                self.stream.write(text)
            except BrokenPipeError:
                self._silence()
        return len(text)

    def flush(self) -> None:
        """Flush, unless the reader has gone."""
        if not self.gone:
            try:
                self.stream.flush()
            except BrokenPipeError:
                self._silence()

    def _silence(self) -> None:
        self.gone = True
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self.stream.fileno())
            os.close(devnull)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.stream, name)


@contextlib.contextmanager
def quiet_on_a_closed_pipe() -> Iterator[None]:
    """``sys.stdout`` as a ``ClosedPipeStdout`` for the block."""
    stream = sys.stdout
    if stream is None:
        yield
        return
    quiet = ClosedPipeStdout(stream)
    sys.stdout = quiet
    try:
        yield
    finally:
        quiet.flush()  # here, not at the interpreter's exit, where it would print
        sys.stdout = stream


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formation`` console script."""
    with quiet_on_a_closed_pipe():
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    """Parse ``argv`` and run the command."""
    parser = build_parser()
    words = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(words)
    args.command_line = "formation " + " ".join(shlex.quote(w) for w in words)
    # Errors of a command print that command's usage, not the top level's.
    commands = next(
        a for a in parser._actions if isinstance(a, argparse._SubParsersAction)
    )
    return COMMANDS[args.command](args, commands.choices[args.command])
