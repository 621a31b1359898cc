"""``formation compare``: the policies on paper and held-out seeds, as markdown."""

from __future__ import annotations

import argparse
import json
import os
import re
from pathlib import Path
from typing import Any

from ..evaluation import POLICY_SPEC_HELP
from ..evaluation.across_runs import SCORE_HELP, group_runs, require_rliable
from ..evaluation.comparison import (
    DEFAULT_POLICIES,
    HELD_OUT_SEED_START,
    PROFILE_FILE,
    README_BLOCK,
    compare,
    readme_markers,
    update_readme,
)
from ..extras import require
from ..storage.files import atomic_write_text
from ..storage.reading import shorten
from .arguments import integer_type
from .common import (
    OUT_RULE,
    add_trust_argument,
    check_out,
    inputs_of,
    print_files,
    resolve,
    staged_out,
)
from .evaluate import MAX_SEEDS
from .optimum import OPTIMUM_COMMAND

COMPARE_COMMAND = "formation compare"
"""The command that marks ``formation compare``'s outputs."""

COMMAND_FILE = "command.json"
"""``{"command": ...}``: the command line that wrote a ``formation compare`` folder
(``formation standing`` records it as the source of a standing)."""


def add_compare_parser(commands: Any) -> None:
    """Add ``formation compare`` to the subcommands."""
    cp = commands.add_parser(
        "compare",
        help="RH-LF (both modes), Kanayama and the PPO agents on paper and "
        "held-out random seeds: a markdown table and plots",
        description="Run every policy on paper (seed 0) and on --seeds held-out "
        "random seeds (disjoint from every training seed). Writes to --out: "
        "comparison.md (per follower and total: J, RMS and max position error, "
        "effort, saturated fraction; J ratios to rhlf), paper/POLICY/fig6-8, "
        "j_distribution.png, paper_metrics and random_metrics (csv/json), "
        "command.json (this command line, for formation standing); with "
        "--readme, replaces the comparison block of that README.",
    )
    add_trust_argument(cp)
    cp.add_argument(
        "--policy",
        dest="policies",
        nargs="+",
        default=list(DEFAULT_POLICIES),
        metavar="P",
        help=f"policies (default: {' '.join(DEFAULT_POLICIES)}); {POLICY_SPEC_HELP}",
    )
    cp.add_argument(
        "--seeds", type=int, default=100, metavar="N", help="held-out seeds (100)"
    )
    cp.add_argument(
        "--seed-start",
        type=integer_type(0),
        default=HELD_OUT_SEED_START,
        metavar="K",
        help=f"the first held-out seed (default {HELD_OUT_SEED_START})",
    )
    cp.add_argument(
        "--out",
        type=Path,
        default=Path("runs/compare"),
        metavar="DIR",
        help=f"output directory: {OUT_RULE} (default runs/compare)",
    )
    cp.add_argument(
        "--optimum",
        type=Path,
        default=None,
        metavar="DIR",
        help="add J / J* on paper: J* from DIR/optimum.json (written by formation "
        "optimum --scenario paper --seed 0 --out DIR), computed and written there "
        "first if missing (about 30 s; the mpc extra)",
    )
    cp.add_argument(
        "--optimum-table",
        type=Path,
        default=None,
        metavar="FILE",
        help="add the median and quartiles of J / J* over the held-out seeds: J* "
        "per seed from FILE (written by formation optimum --scenario random "
        "--table FILE --seed K --seeds N; docs/optimum/held_out_random.json "
        "holds the default 100)",
    )
    cp.add_argument(
        "--runs",
        nargs="+",
        default=[],
        metavar="DIR",
        help="trained agents that are repeated training runs (other seeds) of one "
        "kind, at least 2 per kind, grouped by the kind their policy.json names, "
        "or LABEL=DIR to group by LABEL: each runs on paper and the held-out "
        "seeds, and comparison.md gets, per group, the IQM and median over runs "
        f"of the score {SCORE_HELP}, with 95%% bootstrap intervals (rliable), "
        "and performance_profile.png (the stats extra)",
    )
    cp.add_argument(
        "--readme",
        type=Path,
        default=None,
        metavar="FILE",
        help="replace the block between the comparison markers of FILE "
        "(<!-- comparison:start --> ... <!-- comparison:end -->)",
    )
    cp.add_argument(
        "--readme-block",
        default=README_BLOCK,
        metavar="NAME",
        help="with --readme: the block <!-- NAME:start --> ... <!-- NAME:end --> "
        f"instead (default {README_BLOCK}), so one page can hold several",
    )
    cp.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        help="do not show progress bars",
    )


def paper_optimum(parser: argparse.ArgumentParser, directory: Path) -> dict[str, float]:
    """``J*`` per agent on ``paper`` seed 0, from ``directory`` or computed into it."""
    from ..evaluation.optimum import episode_optimum, load_optimum, write_optimum

    if not (directory / "optimum.json").is_file():
        with staged_out(parser, directory, OPTIMUM_COMMAND) as stage:
            try:
                write_optimum(episode_optimum("paper", 0), stage)
            except ImportError as error:
                parser.error(f"--optimum: {error}")
    try:
        return {k: float(v) for k, v in load_optimum(directory)["J"].items()}
    except (OSError, ValueError, KeyError, TypeError) as error:
        parser.error(f"--optimum {directory}: not an optimum.json of paper: {error}")


def held_out_optimum(parser: argparse.ArgumentParser, path: Path) -> dict[int, float]:
    """Seed to total ``J*`` on ``random``, from a ``formation optimum --table`` file."""
    from ..evaluation.optimum import load_optimum_table

    try:
        table = load_optimum_table(path)
        if table.get("scenario") != "random" or table.get("options"):
            raise ValueError("it is not of random with the default options")
        return {int(k): float(v["total"]) for k, v in table["seeds"].items()}
    except (OSError, ValueError, KeyError, TypeError) as error:
        parser.error(f"--optimum-table {path}: not a J* table of random: {error}")


def runs_of(parser: argparse.ArgumentParser, specs: list[str]) -> dict[str, list[str]]:
    """``--runs`` grouped by label (the agents' kinds), or a usage error."""
    if not specs:
        return {}
    from ..agents.kinds import kind_of
    from ..agents.policy import resolve_model_dir

    def kind_name(spec: str) -> str:
        return kind_of(resolve_model_dir(spec)).name

    try:
        require_rliable()
        return group_runs(specs, kind_name)
    except (ImportError, OSError, ValueError) as error:
        message = str(error)
        parser.error(message if message.startswith("--runs") else f"--runs: {message}")


def check_readme(parser: argparse.ArgumentParser, readme: Path, block: str) -> None:
    """A usage error, before any episode runs, unless ``readme`` has the block."""
    if not re.fullmatch(r"[A-Za-z0-9_-]+", block):
        parser.error(
            f"--readme-block must be letters, digits, '-' or '_', got {block!r}"
        )
    first, last = readme_markers(block)
    try:
        text = readme.read_text()
    except (OSError, UnicodeDecodeError) as error:
        parser.error(f"--readme {readme}: {error}")
    start, end = text.find(first), text.find(last)
    if start < 0 or end < start:
        parser.error(
            f"--readme {readme} has no '{first}' ... '{last}' block to replace"
        )


def compare_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation compare``."""
    try:  # its figures, before any work
        require("plots", "matplotlib", what="formation compare's figures")
    except ImportError as error:
        parser.error(str(error))
    if not 1 <= args.seeds <= MAX_SEEDS:
        parser.error(
            f"--seeds must be >= 1 and <= {MAX_SEEDS:,}, got {shorten(args.seeds)}"
        )
    specs = list(dict.fromkeys(args.policies))
    if "rhlf" not in specs:
        specs.insert(0, "rhlf")
    groups = runs_of(parser, args.runs)
    inputs = inputs_of([*specs, *(run for g in groups.values() for run in g)])
    if args.optimum is not None:
        inputs.append(("optimum", args.optimum))
    if args.optimum_table is not None:
        inputs.append(("optimum table", args.optimum_table))
    if args.readme is not None:
        check_readme(parser, args.readme, args.readme_block)
        inputs.append(("--readme", args.readme))
    check_out(parser, args.out, COMPARE_COMMAND, inputs)
    held_out = (
        None
        if args.optimum_table is None
        else held_out_optimum(parser, args.optimum_table)
    )
    missing = sorted(
        set(range(args.seed_start, args.seed_start + args.seeds)) - set(held_out or {})
    )
    if held_out is not None and missing:
        parser.error(
            f"--optimum-table {args.optimum_table} lacks {len(missing)} of the "
            f"held-out seeds (first {missing[0]}); add them with formation optimum "
            f"--scenario random --table {args.optimum_table} --seed "
            f"{args.seed_start} --seeds {args.seeds}"
        )
    policies = {spec: resolve(parser, spec, args.trust_pickles) for spec in specs}
    runs = {
        group: {run: resolve(parser, run) for run in members}
        for group, members in groups.items()
    }
    optimum = None if args.optimum is None else paper_optimum(parser, args.optimum)
    # holds --out's lock for its length, and replaces it whole
    with staged_out(parser, args.out, COMPARE_COMMAND, inputs) as stage:
        result = compare(
            policies,
            stage,
            n_seeds=args.seeds,
            seed_start=args.seed_start,
            progress=args.progress,
            optimum=optimum,
            held_out_optimum=held_out,
            runs=runs,
        )
        result.files.append(
            atomic_write_text(
                stage / COMMAND_FILE,
                json.dumps({"command": args.command_line}, indent=1) + "\n",
            )
        )
    result.files[:] = [args.out / Path(p).relative_to(stage) for p in result.files]
    print(result.markdown)
    if args.readme is not None:
        command = args.command_line
        note = f"Generated by `{command}`.\n\n"
        profile = Path(os.path.relpath(args.out / PROFILE_FILE, args.readme.parent))
        markdown = result.markdown.replace(
            f"]({PROFILE_FILE})", f"]({profile.as_posix()})"
        )
        try:
            update_readme(args.readme, markdown, note, args.readme_block)
        except (OSError, ValueError) as error:
            parser.error(str(error))
        result.files.append(args.readme)
    print_files(result.files if len(result.files) <= 8 else [args.out])
    return 0
