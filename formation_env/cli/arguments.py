"""Argument types of the ``formation`` command, shared with the agents' CLIs.

A leaf module: of the project it imports only the leaf
``formation_env.storage.reading`` (the bounds of a value read from outside), so that
any command-line front end (``formation``, the RLlib backend of
``formation train``) can use it without loading the others.
"""

from __future__ import annotations

import argparse
import ast
import math
from typing import Any

from ..storage.reading import MAX_INTEGER, InputFileError, check_plain, shorten

MAX_OPTION_LENGTH = 4096
"""The longest ``--option KEY=VALUE``, characters."""


def parse_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--option``: VALUE as a Python literal, else as text.

    The literal is held to ``formation_env.storage.reading``'s bounds (nesting,
    integers), and the whole option to ``MAX_OPTION_LENGTH`` characters.
    """
    if len(text) > MAX_OPTION_LENGTH:
        raise argparse.ArgumentTypeError(
            f"KEY=VALUE must be at most {MAX_OPTION_LENGTH:,} characters, got "
            f"{len(text):,}: {shorten(text)}"
        )
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {shorten(text)}")
    try:
        literal = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value
    except (MemoryError, RecursionError):  # the parser's own nesting limits
        raise argparse.ArgumentTypeError(
            f"{key}: the value is nested too deep: {shorten(value)}"
        ) from None
    try:
        check_plain(literal, key)
    except InputFileError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return key, literal


def integer_type(low: int, high: int = MAX_INTEGER) -> Any:
    """An argparse type: an integer in ``low..high``, or an error that says so."""

    def parse(text: str) -> int:
        try:
            value = int(text) if len(text) <= 40 else None
        except ValueError:
            value = None
        if value is None:
            raise argparse.ArgumentTypeError(
                f"expected an integer >= {low}, got {shorten(text)}"
            )
        if value < low:
            raise argparse.ArgumentTypeError(
                f"expected an integer >= {low}, got {value}"
            )
        if value > high:
            raise argparse.ArgumentTypeError(
                f"expected an integer from {low} to {high:,}, got {shorten(value)}"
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
