"""The ``formation`` parser, and ``main``, which runs the chosen command."""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence

from .. import __version__
from ..evaluation import BUILTIN_POLICIES, SHIPPED_AGENTS
from ..scenarios import SCENARIOS
from .compare import add_compare_parser, compare_command
from .evaluate import add_evaluate_parser, evaluate_command
from .export import add_export_parser, export_command
from .optimum import add_optimum_parser, optimum_command
from .run import add_run_parser, run_command
from .scenario import add_scenario_parser, scenario_command
from .train import add_train_parser, train_command

COMMANDS = {
    "run": run_command,
    "evaluate": evaluate_command,
    "train": train_command,
    "compare": compare_command,
    "optimum": optimum_command,
    "scenario": scenario_command,
    "export": export_command,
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
    add_optimum_parser(commands)
    add_scenario_parser(commands)
    add_export_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formation`` console script."""
    parser = build_parser()
    words = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(words)
    args.command_line = "formation " + " ".join(shlex.quote(w) for w in words)
    # Errors of a command print that command's usage, not the top level's.
    commands = next(
        a for a in parser._actions if isinstance(a, argparse._SubParsersAction)
    )
    return COMMANDS[args.command](args, commands.choices[args.command])
