"""``formation export DIR --onnx FILE``: a trained follower for a robot, as ONNX.

Which kinds export, and how, is the table ``agents.kinds.KINDS``
(``formation_env.agents.kinds.export_agent``); the exporter is imported when the command
runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..agents.kinds import KINDS, export_agent

EXPORTING = [kind.name for kind in KINDS.values() if kind.export is not None]
"""The kinds ``formation export`` writes."""


def add_export_parser(commands: Any) -> None:
    """Add ``formation export``."""
    ex = commands.add_parser(
        "export",
        help="write a trained follower as ONNX (runs with onnxruntime, no torch)",
        description="Write the deterministic policy of a trained agent of kind "
        f"{', '.join(EXPORTING)} "
        "(normalization, network, the map onto the limits (22)) as one ONNX "
        "graph; formation_env.agents.load_policy('FILE.onnx') runs it with "
        "onnxruntime.",
    )
    ex.add_argument(
        "agent", metavar="DIR", help="a trained agent: a directory or a shipped name"
    )
    ex.add_argument(
        "--onnx", type=Path, required=True, metavar="FILE", help="the .onnx to write"
    )


def export_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation export``."""
    if args.onnx.suffix != ".onnx":
        parser.error(f"--onnx must name a .onnx file, got {str(args.onnx)!r}")
    if args.onnx.exists() and args.onnx.is_dir():
        parser.error(f"--onnx {args.onnx} is a directory; give a file name")
    try:
        path = export_agent(args.agent, args.onnx)
    except (OSError, ValueError, ImportError) as error:
        parser.error(f"cannot export {args.agent!r}: {error}")
    print(
        f"{args.agent} -> {path} (run it with "
        f"formation_env.agents.load_policy({str(path)!r}))"
    )
    return 0
