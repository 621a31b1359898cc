"""Rows of metrics as CSV, JSON and plain-text tables.

Non-finite numbers (a follower that never settled) are empty cells in the
CSV, ``null`` in the JSON and ``-`` in the text table.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..storage.files import atomic_open, atomic_write_text


def _json_value(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_rows(
    rows: Sequence[Mapping[str, Any]], path_stem: str | Path
) -> tuple[Path, Path]:
    """Write rows of metrics as ``<stem>.csv`` and ``<stem>.json``.

    Non-finite numbers are empty cells in the CSV and ``null`` in the JSON.
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    columns: list[str] = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    csv_path, json_path = stem.with_suffix(".csv"), stem.with_suffix(".json")
    json_rows = [{k: _json_value(v) for k, v in row.items()} for row in rows]
    text = json.dumps(json_rows, indent=1, allow_nan=False) + "\n"
    with atomic_open(csv_path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row.get(k)) for k in columns})
    atomic_write_text(json_path, text)
    return csv_path, json_path


def _csv_value(value: Any) -> Any:
    if isinstance(value, float):
        return "" if not math.isfinite(value) else repr(value)
    return value


def format_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str],
    digits: int = 4,
) -> str:
    """A plain-text table of ``rows`` with the given columns (no rows: the header)."""

    def cell(value: Any) -> str:
        if isinstance(value, float):
            return "-" if not math.isfinite(value) else f"{value:.{digits}g}"
        return str(value)

    body = [[cell(row.get(c, "")) for c in columns] for row in rows]
    widths = [max([len(c)] + [len(r[i]) for r in body]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines.extend(
        "  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)) for r in body
    )
    return "\n".join(lines)
