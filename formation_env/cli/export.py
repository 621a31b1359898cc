"""``formation export DIR --onnx FILE``: a trained follower for a robot, as ONNX.

The exporter lives in the ``agents`` package; this module names it by a
``module:attribute`` string and imports it when the command runs (the
``formation`` tools import no agent at module level).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..extras import install_hint
from .train import load_attribute

LOAD_POLICY = "agents:load_policy"
"""Loads the trained agent to export (no code from its files runs)."""

EXPORT_ONNX = "agents.onnx_policy:export_onnx"
"""Writes the agent's deterministic policy as one ONNX graph."""


def add_export_parser(commands: Any) -> None:
    """Add ``formation export``."""
    ex = commands.add_parser(
        "export",
        help="write a trained PPO follower as ONNX (runs with onnxruntime, no torch)",
        description="Write the deterministic policy of a trained ppo agent "
        "(normalization, network, the map onto the limits (22)) as one ONNX "
        "graph; agents.load_policy('FILE.onnx') runs it with onnxruntime.",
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
        load, export = load_attribute(LOAD_POLICY), load_attribute(EXPORT_ONNX)
    except ImportError as error:
        parser.error(f"export needs the rl extra ({install_hint('rl')}): {error}")
    try:
        policy = load(args.agent)
        path = export(policy, args.onnx)
    except (OSError, ValueError, ImportError) as error:
        parser.error(f"cannot export {args.agent!r}: {error}")
    print(f"{args.agent} -> {path} (run it with agents.load_policy({str(path)!r}))")
    return 0
