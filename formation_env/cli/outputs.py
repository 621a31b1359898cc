"""Output file names from user input: safe, distinct, under ``--out``, listed."""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ..files import atomic_write_text

UNSAFE = re.compile(r"[^A-Za-z0-9_-]+")
MAX_NAME = 60


def safe_name(text: str) -> str:
    """A file-name part for ``text``: letters, digits, ``_`` and ``-`` only.

    Every other run of characters (``/``, ``.``, ``:``, spaces) becomes one
    ``-``, so that the name cannot leave its directory, hide a suffix or be
    empty: ``"../x.py:policy"`` gives ``"x-py-policy"``.
    """
    name = UNSAFE.sub("-", str(text)).strip("-")[:MAX_NAME].strip("-")
    return name or "unnamed"


def distinct_names(items: Iterable[str]) -> dict[str, str]:
    """``safe_name`` of each item, made distinct (``-2``, ``-3``, ... on a clash)."""
    names: dict[str, str] = {}
    used: set[str] = set()
    for item in dict.fromkeys(items):
        base = name = safe_name(item)
        count = 1
        while name in used:
            count += 1
            name = f"{base}-{count}"
        used.add(name)
        names[item] = name
    return names


def write_manifest(path: Path, entries: list[dict[str, Any]]) -> Path:
    """A JSON list of what each written file holds (``policy``, ``scenario``, ...)."""
    return atomic_write_text(path, json.dumps(entries, indent=1))
