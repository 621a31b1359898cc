"""Output file names from user input: safe, distinct, under ``--out``, listed."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..storage.files import atomic_write_text, distinct_names, safe_name

__all__ = ["distinct_names", "safe_name", "write_manifest"]


def write_manifest(path: Path, entries: list[dict[str, Any]]) -> Path:
    """A JSON list of what each written file holds (``policy``, ``scenario``, ...)."""
    return atomic_write_text(path, json.dumps(entries, indent=1))
