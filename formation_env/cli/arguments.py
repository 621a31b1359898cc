"""Argument types of the ``formation`` command, shared with the agents' CLIs.

A leaf module: it imports nothing of the project, so that any command-line
front end (``formation``, the RLlib backend of ``formation train``) can use
it without loading the others.
"""

from __future__ import annotations

import argparse
import ast
import math
from typing import Any


def parse_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--option``: VALUE as a Python literal, else as text."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value


def integer_type(low: int) -> Any:
    """An argparse type: an integer ``>= low``, or an error that says so."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected an integer >= {low}, got {text!r}"
            ) from None
        if value < low:
            raise argparse.ArgumentTypeError(
                f"expected an integer >= {low}, got {value}"
            )
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def number_type(positive: bool) -> Any:
    """An argparse type: a finite number ``> 0`` (or ``>= 0``)."""
    bound = "> 0" if positive else ">= 0"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or value < 0 or (positive and value == 0):
            raise argparse.ArgumentTypeError(
                f"expected a finite number {bound}, got {text!r}"
            )
        return value

    parse.__name__ = f"number {bound}"
    return parse


def add_option_argument(parser: Any, help_text: str) -> None:
    """Add the repeatable ``--option KEY=VALUE`` (into ``args.options``)."""
    parser.add_argument(
        "--option",
        dest="options",
        metavar="KEY=VALUE",
        type=parse_option,
        action="append",
        default=[],
        help=help_text,
    )
