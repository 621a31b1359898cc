"""What the ``formation`` commands share: checks, common options, output."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from ..env import FormationEnv
from ..evaluation import (
    DEFAULT_SETTLE_TIME,
    DEFAULT_TOLERANCE,
    SAFETY_METRICS,
    policy_paths,
    resolve_policy,
)
from ..scenarios.builtin import is_scenario_file
from ..storage.output_folder import Inputs, OutputRefused, check_output, staged_output
from .arguments import add_option_argument, number_type


def check_options(
    parser: argparse.ArgumentParser, scenarios: Sequence[str], options: dict[str, Any]
) -> None:
    """Refuse bad ``--option`` values before anything runs (or is written)."""
    for scenario in scenarios:
        try:
            FormationEnv(scenario, **options)
        except (ValueError, TypeError) as error:
            parser.error(f"--option on scenario {scenario}: {error}")


OUT_RULE = (
    "new, empty, or an earlier output of this command, which it replaces whole "
    "(a folder of yours, another command's output or an input is refused)"
)
"""What ``--out`` may be, for the writers' help texts."""


def check_out(
    parser: argparse.ArgumentParser, out: Path, command: str, inputs: Inputs = ()
) -> None:
    """Refuse, before anything runs, an ``--out`` the command may not write.

    It must be absent, empty or an earlier output of ``command``, and apart
    from the inputs (``formation_env.storage.output_folder``).
    """
    try:
        check_output(out, command, inputs)
    except OutputRefused as error:
        parser.error(str(error))


@contextlib.contextmanager
def staged_out(
    parser: argparse.ArgumentParser, out: Path, command: str, inputs: Inputs = ()
) -> Iterator[Path]:
    """``staged_output`` of ``out``; a refusal or a failed write is one line."""
    try:
        with staged_output(out, command, inputs) as stage:
            yield stage
    except OutputRefused as error:
        parser.error(str(error))
    except OSError as error:  # a read-only or full disk
        parser.error(f"cannot write --out {out}: {error}")


def inputs_of(
    policies: Iterable[str] = (), scenarios: Iterable[str] = ()
) -> list[tuple[str, Path]]:
    """The paths the policy specs and scenarios read (an ``--out`` stays apart)."""
    found = [("policy", path) for spec in policies for path in policy_paths(spec)]
    found += [("scenario file", Path(s)) for s in scenarios if is_scenario_file(s)]
    return found


def resolve(
    parser: argparse.ArgumentParser, spec: str, trust_pickles: bool = False
) -> Any:
    """The policy of a ``--policy`` spec, or a usage error that says what is allowed."""
    try:
        return resolve_policy(spec, trust_pickles)
    except ValueError as error:
        parser.error(str(error))


def add_trust_argument(parser: argparse.ArgumentParser) -> None:
    """``--trust-pickles``: let RLlib agents (pickled checkpoints) load."""
    parser.add_argument(
        "--trust-pickles",
        action="store_true",
        help="load RLlib agents given by path: their checkpoints are pickles, "
        "which run code when loaded; only for agents you made",
    )


def add_episode_arguments(parser: argparse.ArgumentParser) -> None:
    """``--option``, ``--settle-time``, ``--tolerance``, ``--no-progress``, trust."""
    add_trust_argument(parser)
    add_option_argument(
        parser,
        "an env or scenario option for every episode, e.g. n_robots=5 or "
        "leader=ideal; VALUE is a Python literal (repeatable)",
    )
    parser.add_argument(
        "--settle-time",
        type=number_type(positive=False),
        default=DEFAULT_SETTLE_TIME,
        metavar="S",
        help="RMS and max errors are scored from this time on, in s "
        f"(default {DEFAULT_SETTLE_TIME:g})",
    )
    parser.add_argument(
        "--tolerance",
        type=number_type(positive=True),
        default=DEFAULT_TOLERANCE,
        metavar="M",
        help="position error in m under which a follower counts as settled "
        f"(default {DEFAULT_TOLERANCE:g})",
    )
    parser.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        help="do not show progress bars (they need tqdm, the plots extra)",
    )


def safety_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The safety metrics some row has (a safety radius, or obstacles)."""
    return [m for m in SAFETY_METRICS if any(m in row for row in rows)]


def print_files(paths: Sequence[Path]) -> None:
    """Print the files a command wrote."""
    print("wrote:", ", ".join(str(p) for p in paths))


def settle_note(settle_time: float, end: float, where: str) -> str | None:
    """A note when ``--settle-time`` is past an episode's end (else None).

    The RMS and max errors are then scored on the last sample alone.
    """
    if settle_time < end:
        return None
    return (
        f"note: --settle-time {settle_time:g} s is past the end of {where} "
        f"({end:g} s): its RMS and max errors are those of the last sample"
    )
