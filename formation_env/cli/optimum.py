"""``formation optimum``: the episode optimum ``J*`` of a scenario and seed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..evaluation.optimum import DEFAULT_STARTS, episode_optimum, write_optimum
from ..scenarios.builtin import list_scenarios
from .arguments import add_option_argument, integer_type
from .common import (
    OUT_RULE,
    check_options,
    check_out,
    inputs_of,
    print_files,
    staged_out,
)

OPTIMUM_COMMAND = "formation optimum"
"""The command that marks ``formation optimum``'s outputs."""


def add_optimum_parser(commands: Any) -> None:
    """Add ``formation optimum`` to the subcommands."""
    op = commands.add_parser(
        "optimum",
        help="the episode optimum J*: the followers' best inputs for a whole "
        "episode (IPOPT; the mpc extra)",
        description="Optimize every follower's inputs over the whole episode, "
        "given the leader's motion and the references, with the exact step (1), "
        "the limits (22) and the env's cost. Writes to --out: optimum.json "
        '({"J": {agent: value}, "total", "steps", "dt", "seconds"}), '
        "actions.npy ((T, m, 2), agents in possible_agents order: replaying it "
        "in the env reset with --seed gives J) and solver.json (every IPOPT "
        "solve: status, iterations, final infeasibilities, replayed J). Every "
        "solve is reported on stderr with a guess of the time left; a large "
        "episode is warned of, one above 100,000 follower-steps refused.",
    )
    op.add_argument(
        "--scenario",
        default="paper",
        choices=list_scenarios(),
        metavar="S",
        help="the scenario (default paper)",
    )
    op.add_argument(
        "--seed", type=integer_type(0), default=0, metavar="K", help="reset seed (0)"
    )
    op.add_argument(
        "--out",
        type=Path,
        default=Path("runs/optimum"),
        metavar="DIR",
        help=f"output directory: {OUT_RULE} (default runs/optimum)",
    )
    op.add_argument(
        "--starts",
        nargs="+",
        default=list(DEFAULT_STARTS),
        metavar="P",
        help="starting inputs of the follower-by-follower solves: the rollouts "
        f"of these policies, or hold (zeros) (default: {' '.join(DEFAULT_STARTS)})",
    )
    op.add_argument(
        "--table",
        type=Path,
        default=None,
        metavar="FILE",
        help="instead of --out: J* of --seeds seeds from --seed into the JSON file "
        "FILE (what formation compare --optimum-table reads), kept after every "
        "seed (the starts default to rhlf-rh alone, the homotopy to eps 1e-2, "
        "1e-3); the seeds already in FILE are not solved again",
    )
    op.add_argument(
        "--seeds",
        type=integer_type(1),
        default=1,
        metavar="N",
        help="with --table: how many seeds, from --seed (default 1)",
    )
    op.add_argument(
        "--jobs",
        type=integer_type(1),
        default=1,
        metavar="J",
        help="with --table: seeds solved at once, in J processes (default 1)",
    )
    add_option_argument(
        op,
        "an env or scenario option, e.g. max_cycles=100; VALUE is a Python "
        "literal (repeatable); the env must be ideal (no noise, delay, avoidance)",
    )


def _progress(line: str) -> None:
    """A progress line of ``episode_optimum``, on stderr at once."""
    print(f"formation optimum: {line}", file=sys.stderr, flush=True)


def optimum_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation optimum``."""
    if args.table is not None:
        return _table_command(args, parser)
    if args.seeds != 1 or args.jobs != 1:
        parser.error("--seeds and --jobs go with --table FILE (J* of many seeds)")
    starts = list(dict.fromkeys(args.starts))
    inputs = inputs_of(starts)
    check_out(parser, args.out, OPTIMUM_COMMAND, inputs)
    options = dict(args.options)
    check_options(parser, [args.scenario], options)
    # the lock and the staging folder first: a place that cannot be written is
    # refused before the solve, not after it
    with staged_out(parser, args.out, OPTIMUM_COMMAND, inputs) as stage:
        try:
            result = episode_optimum(
                args.scenario, args.seed, options, starts=starts, progress=_progress
            )
        except (ValueError, ImportError) as error:
            parser.error(str(error))
        written = write_optimum(result, stage)
    files = [args.out / Path(p).relative_to(stage) for p in written]
    cells = ", ".join(f"{agent} {value:.6f}" for agent, value in result.J.items())
    print(
        f"J* on {args.scenario} seed {args.seed}: total {result.total:.6f} ({cells}); "
        f"{result.steps} steps, {result.seconds:.1f} s, from {result.chosen}"
    )
    print_files(files)
    return 0


def _table_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation optimum --table FILE``: ``J*`` of many seeds into one file."""
    from ..evaluation.optimum import TABLE_STARTS, load_optimum_table, optimum_table

    options = dict(args.options)
    check_options(parser, [args.scenario], options)
    starts = list(dict.fromkeys(args.starts))
    if starts == list(DEFAULT_STARTS):
        starts = list(TABLE_STARTS)
    if args.table.exists() and not args.table.is_file():
        parser.error(f"--table {args.table}: not a file")
    if args.table.is_file():
        try:
            load_optimum_table(args.table)
        except (OSError, ValueError) as error:
            parser.error(
                f"--table {args.table}: not a J* table, not overwritten: {error}"
            )
    seeds = range(args.seed, args.seed + args.seeds)
    try:
        table = optimum_table(
            args.scenario,
            seeds,
            args.table,
            options,
            jobs=args.jobs,
            starts=starts,
            progress=_progress,
        )
    except (ValueError, ImportError) as error:
        parser.error(str(error))
    totals = [table["seeds"][str(s)]["total"] for s in seeds]
    print(
        f"J* on {args.scenario}, {len(totals)} seeds from {args.seed}: median "
        f"{np.median(totals):.6f} (least {min(totals):.6f}, largest {max(totals):.6f})"
    )
    print_files([args.table])
    return 0
