"""Where each learned follower leads a classical controller and where it does not.

Derived from the metrics ``formation compare`` writes (``OUT/paper_metrics.json``
and ``OUT/random_metrics.json``, rows of ``metrics.episode_metrics``), never
typed: for each learned policy ``L`` and each classical controller ``C``
(the baselines of ``policies.BUILTIN_POLICIES`` found in both files),

* the total ``J`` (9) with ``R = 0`` of each on ``paper`` (seed 0), and which
  is lower;
* over the held-out ``random`` seeds both ran, the median of the per-seed
  ratio ``J_L / J_C`` and the number of seeds where it is below 1;
* where the rows have them, the total RMS position error from
  ``metrics.DEFAULT_SETTLE_TIME`` (20 s) on, and the control effort
  ``sum (v^2 + omega^2) dt``: on ``paper``, and their means over those seeds.

``L`` **leads** ``C`` when it pays less ``J`` on ``paper`` and its median
ratio is below 1; otherwise it **does not lead**. The RMS error and the
effort are reported, with which side is lower, but not scored (``J`` does
not weigh the effort: ``R = 0``). ``standing`` returns one JSON-ready record
per learned policy (the ``standing`` entry of its ``train.json``) and
``markdown_lines`` the block of the comparison page.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..storage.reading import InputFileError, parse_json, read_text
from .metrics import DEFAULT_SETTLE_TIME
from .policies import BUILTIN_POLICIES

PAPER_FILE = "paper_metrics.json"
"""``formation compare``'s rows on ``paper`` (seed 0), in its ``--out``."""
RANDOM_FILE = "random_metrics.json"
"""``formation compare``'s rows on the held-out ``random`` seeds."""
MAX_METRICS_BYTES = 1 << 28
"""The largest metrics file read (256 MiB: a million seeds of seven policies
would be more; ``formation compare`` writes about 10 kB per seed)."""

CLASSICAL = tuple(BUILTIN_POLICIES)
"""The classical controllers a learned policy is set against, in this order."""

STANDING_KEY = "standing"
"""The key of ``train.json`` that holds an agent's standing."""

RULE = (
    "leads a classical controller when its J on paper is lower and its median "
    "per-seed J / J_c over the held-out random seeds is below 1; the RMS "
    f"position error from {DEFAULT_SETTLE_TIME:g} s and the control effort are "
    "reported, not scored (J has R = 0)"
)
"""The rule of ``leads``, recorded with every standing."""

SIDE_METRICS = (
    ("rms_position_error", "rms_position_error_after_20s"),
    ("effort", "effort"),
)
"""(metrics column, standing key): the metrics reported beside ``J``."""


class MetricsError(ValueError):
    """A metrics file that is missing, unreadable or not ``formation compare``'s."""


def _number(value: Any) -> float | None:
    """A finite float, or None (a missing value, ``null``, a non-number)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def read_metrics(path: str | Path, scenario: str) -> list[dict[str, Any]]:
    """The rows of a ``formation compare`` metrics file of ``scenario``, checked.

    Every row must be an object with a string ``policy`` and ``robot``, an
    integer ``seed``, a finite ``J`` and (where it has one) the ``scenario``
    asked for; there must be a ``total`` row, and at most one per policy and
    seed.

    Raises:
        MetricsError: naming the file and what is wrong with it.
    """
    file = Path(path)
    if not file.exists():
        raise MetricsError(
            f"{file} does not exist: give the --out of formation compare, which "
            f"writes {PAPER_FILE} and {RANDOM_FILE}"
        )
    try:
        rows = parse_json(read_text(file, "metrics file", MAX_METRICS_BYTES), str(file))
    except (OSError, InputFileError) as error:
        raise MetricsError(f"cannot read {file}: {error}") from None
    if not isinstance(rows, list) or not rows:
        raise MetricsError(
            f"{file} is not a metrics file of formation compare: expected a "
            "non-empty list of rows"
        )
    seen: set[tuple[str, int]] = set()
    for k, row in enumerate(rows):
        where = f"{file}, row {k}"
        if not isinstance(row, dict):
            raise MetricsError(f"{where} is not an object")
        for key, kind in (("policy", str), ("robot", str), ("seed", int)):
            value = row.get(key)
            if not isinstance(value, kind) or isinstance(value, bool):
                raise MetricsError(f"{where} has no {kind.__name__} {key!r}")
        if _number(row.get("J")) is None:
            raise MetricsError(f"{where} has no finite 'J'")
        if row.get("scenario", scenario) != scenario:
            raise MetricsError(
                f"{where} is of scenario {row['scenario']!r}, not {scenario!r}: "
                f"is it the other metrics file?"
            )
        if row["robot"] == "total":
            total = (row["policy"], row["seed"])
            if total in seen:
                raise MetricsError(
                    f"{where}: a second total row of {total[0]} on seed {total[1]}"
                )
            seen.add(total)
    if not seen:
        raise MetricsError(f"{file} has no 'total' row")
    return rows


def load_metrics(directory: str | Path) -> tuple[list[dict[str, Any]], ...]:
    """``(paper rows, random rows)`` of a ``formation compare`` output folder."""
    folder = Path(directory)
    if not folder.is_dir():
        raise MetricsError(
            f"{folder} is not a folder: give the --out of formation compare"
        )
    return read_metrics(folder / PAPER_FILE, "paper"), read_metrics(
        folder / RANDOM_FILE, "random"
    )


def _totals(
    rows: Sequence[Mapping[str, Any]],
) -> dict[str, dict[int, Mapping[str, Any]]]:
    """Policy -> seed -> its total row."""
    out: dict[str, dict[int, Mapping[str, Any]]] = {}
    for row in rows:
        if row["robot"] == "total":
            out.setdefault(str(row["policy"]), {})[int(row["seed"])] = row
    return out


def _round(value: float | None) -> float | None:
    return None if value is None else round(value, 6)


def _pair(a: float | None, b: float | None) -> dict[str, Any] | None:
    """``{"agent", "classical", "lower"}`` of two values, or None if one lacks."""
    if a is None or b is None:
        return None
    lower = "agent" if a < b else "classical" if b < a else "equal"
    return {"agent": _round(a), "classical": _round(b), "lower": lower}


def _mean(rows: Sequence[Mapping[str, Any]], key: str) -> float | None:
    values = [_number(r.get(key)) for r in rows]
    if not values or any(v is None for v in values):
        return None
    return float(np.mean([v for v in values if v is not None]))


def against(
    paper: Mapping[int, Mapping[str, Any]],
    held_out: Mapping[int, Mapping[str, Any]],
    paper_c: Mapping[int, Mapping[str, Any]],
    held_out_c: Mapping[int, Mapping[str, Any]],
) -> dict[str, Any]:
    """One learned policy against one classical controller, from their total rows.

    Args:
        paper: The learned policy's total rows on ``paper``, seed to row.
        held_out: Its total rows on the held-out seeds.
        paper_c: The classical controller's, on ``paper``.
        held_out_c: The classical controller's, on the held-out seeds.

    Raises:
        MetricsError: no ``paper`` seed 0, or no held-out seed in common.
    """
    if 0 not in paper or 0 not in paper_c:
        raise MetricsError("the paper metrics have no seed 0 of both")
    seeds = sorted(s for s in held_out if s in held_out_c and held_out_c[s]["J"] > 0)
    if not seeds:
        raise MetricsError("no held-out seed was run by both")
    ratios = np.array([held_out[s]["J"] / held_out_c[s]["J"] for s in seeds])
    j_paper = _pair(_number(paper[0]["J"]), _number(paper_c[0]["J"]))
    median = float(np.median(ratios))
    record: dict[str, Any] = {
        "J_paper": j_paper,
        "held_out": {
            "median_ratio": _round(median),
            "below": int(np.sum(ratios < 1.0)),
            "seeds": len(seeds),
        },
    }
    mine = [held_out[s] for s in seeds]
    theirs = [held_out_c[s] for s in seeds]
    for column, key in SIDE_METRICS:
        on_paper = _pair(_number(paper[0].get(column)), _number(paper_c[0].get(column)))
        mean = _pair(_mean(mine, column), _mean(theirs, column))
        if on_paper is not None or mean is not None:
            record[key] = {"paper": on_paper, "held_out_mean": mean}
    assert j_paper is not None  # both J are checked finite by read_metrics
    leads = j_paper["lower"] == "agent" and median < 1.0
    record["standing"] = "leads" if leads else "does not lead"
    return record


def standing(
    paper_rows: Sequence[Mapping[str, Any]],
    random_rows: Sequence[Mapping[str, Any]],
    learned: Sequence[str],
    classical: Sequence[str] = CLASSICAL,
) -> dict[str, dict[str, Any]]:
    """Each learned policy's standing against each classical controller.

    Args:
        paper_rows: ``formation compare``'s rows on ``paper`` (``read_metrics``).
        random_rows: Its rows on the held-out ``random`` seeds.
        learned: The learned policies, as the rows name them.
        classical: The classical controllers to set them against; those not
            in both files are left out (and listed in ``"not_compared"``).

    Returns:
        Learned policy to ``{"rule", "held_out_seeds", "against": {C: ...},
        "leads": [...], "does_not_lead": [...], "not_compared": [...],
        "summary"}``: ``against`` as ``against`` gives it, ``summary`` one
        sentence with the numbers.

    Raises:
        MetricsError: a learned policy missing from a file, or no classical
            controller in both.
    """
    paper, held_out = _totals(paper_rows), _totals(random_rows)
    for name in learned:
        for what, table in (("paper", paper), ("random", held_out)):
            if name not in table:
                raise MetricsError(
                    f"the {what} metrics have no rows of {name!r} (they have "
                    f"{', '.join(sorted(table))}); run formation compare with "
                    f"--policy {name} too"
                )
    present = [c for c in classical if c in paper and c in held_out]
    if not present:
        raise MetricsError(
            f"the metrics have none of the classical controllers {', '.join(classical)}"
        )
    out = {}
    for name in learned:
        records = {}
        for c in present:
            try:
                records[c] = against(paper[name], held_out[name], paper[c], held_out[c])
            except MetricsError as error:
                raise MetricsError(f"{name} against {c}: {error}") from None
        leads = [c for c, r in records.items() if r["standing"] == "leads"]
        seeds = sorted(held_out[name])
        out[name] = {
            "rule": RULE,
            "held_out_seeds": f"random {seeds[0]} ... {seeds[-1]} ({len(seeds)})",
            "against": records,
            "leads": leads,
            "does_not_lead": [c for c in records if c not in leads],
            "not_compared": [c for c in classical if c not in present],
            "summary": summary(name, records),
        }
    return out


def _cell(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _because(record: Mapping[str, Any]) -> str:
    """The numbers of one comparison: J on paper and over the held-out seeds."""
    j, h = record["J_paper"], record["held_out"]
    return (
        f"J on paper {_cell(j['agent'])} against {_cell(j['classical'])}, median "
        f"J / J_c {_cell(h['median_ratio'])}, below 1 on {h['below']} of "
        f"{h['seeds']} held-out seeds"
    )


def summary(name: str, records: Mapping[str, Mapping[str, Any]]) -> str:
    """One sentence: where ``name`` leads and where it does not, with the numbers."""
    parts = []
    for verdict in ("leads", "does not lead"):
        items = [
            f"{c}: {_because(r)}"
            for c, r in records.items()
            if r["standing"] == verdict
        ]
        if items:
            parts.append(f"{name} {verdict} " + "; ".join(items))
    return ". ".join(parts) + "."


def _lower_than(records: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Sentences on the side metrics: which controllers the learned one is below."""
    lines = []
    for key, what in (
        (
            "rms_position_error_after_20s",
            f"Smaller RMS position error after {DEFAULT_SETTLE_TIME:g} s than",
        ),
        ("effort", "Less control effort than"),
    ):
        parts = []
        for where, scope in (
            ("paper", "on `paper`"),
            ("held_out_mean", "over the held-out seeds (mean)"),
        ):
            found = {c: (r.get(key) or {}).get(where) for c, r in records.items()}
            pairs = {c: p for c, p in found.items() if p is not None}
            if pairs:
                below = [f"`{c}`" for c, p in pairs.items() if p["lower"] == "agent"]
                parts.append(f"{scope}, " + (", ".join(below) if below else "none"))
        if parts:
            lines.append(f"{what}: " + "; ".join(parts) + ".")
    return lines


def markdown_lines(records: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The page's block: per learned policy, a table and where it leads."""
    lines = [
        f"A learned follower {RULE}. Each cell is the learned follower's "
        "value / the classical controller's; J / J_c is the median over the "
        "held-out seeds of the per-seed ratio, with the seeds where it is below 1.",
    ]
    for name, record in records.items():
        against_ = record["against"]
        n = next(iter(against_.values()))["held_out"]["seeds"]
        lines += [
            "",
            f"#### `{name}`",
            "",
            f"| against | J on paper | J / J_c, {n} held-out seeds (below 1 on) "
            f"| RMS pos after {DEFAULT_SETTLE_TIME:g} s on paper (m) "
            "| mean RMS pos, held-out (m) | effort on paper "
            "| mean effort, held-out | standing |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for c, r in against_.items():
            rms = r.get("rms_position_error_after_20s") or {}
            effort = r.get("effort") or {}
            cells = [
                _both(r["J_paper"], 3),
                f"{_cell(r['held_out']['median_ratio'])} ({r['held_out']['below']})",
                _both(rms.get("paper"), 4),
                _both(rms.get("held_out_mean"), 4),
                _both(effort.get("paper"), 2),
                _both(effort.get("held_out_mean"), 2),
                f"**{r['standing']}**" if r["standing"] == "leads" else r["standing"],
            ]
            lines.append(f"| `{c}` | " + " | ".join(cells) + " |")
        leads = ", ".join(f"`{c}`" for c in record["leads"]) or "none"
        not_ = "; ".join(
            f"`{c}`: {_because(against_[c])}" for c in record["does_not_lead"]
        )
        lines += ["", f"Where it leads: {leads}. Where it does not: {not_ or 'none'}."]
        lines += _lower_than(against_)
        if record["not_compared"]:
            lines.append(
                "Not in the metrics: "
                + ", ".join(f"`{c}`" for c in record["not_compared"])
                + "."
            )
    return lines


def _both(pair: Mapping[str, Any] | None, digits: int) -> str:
    """``agent / classical``, the lower in bold; ``-`` where a value lacks."""
    if pair is None:
        return "-"
    a, c = _cell(pair["agent"], digits), _cell(pair["classical"], digits)
    if pair["lower"] == "agent":
        a = f"**{a}**"
    elif pair["lower"] == "classical":
        c = f"**{c}**"
    return f"{a} / {c}"


TRAIN_FILE = "train.json"
"""The record of a training run, in a trained agent's folder."""


def check_agent(directory: str | Path) -> dict[str, Any]:
    """The ``train.json`` of a trained agent, which ``write_standing`` may update.

    The folder must be marked as ``formation train``'s output
    (``storage.output_folder``) and hold a ``train.json`` that is a JSON
    object.

    Raises:
        MetricsError: naming the folder and what is wrong.
    """
    from ..agents.checkpoints import TRAIN_COMMAND
    from ..storage.output_folder import read_marker

    folder = Path(directory)
    marker = read_marker(folder) if folder.is_dir() else None
    if marker is None or marker["command"] != TRAIN_COMMAND:
        what = (
            "not a folder"
            if not folder.is_dir()
            else (
                "not marked as a training run's folder"
                if marker is None
                else f"an output of {marker['command']}"
            )
        )
        raise MetricsError(
            f"{folder} is {what}: a standing is written only into the "
            f"{TRAIN_FILE} of a folder {TRAIN_COMMAND} wrote"
        )
    path = folder / TRAIN_FILE
    try:
        record = parse_json(read_text(path, TRAIN_FILE), str(path))
    except (OSError, InputFileError) as error:
        raise MetricsError(f"cannot read {path}: {error}") from None
    if not isinstance(record, dict):
        raise MetricsError(f"{path} is not a JSON object")
    return record


def write_standing(directory: str | Path, entry: Mapping[str, Any]) -> Path:
    """Set the ``standing`` key of the agent's ``train.json``; nothing else changes.

    Under the folder's lock (a training run writing it holds the same lock:
    the write is then refused), the file is read again, checked
    (``check_agent``), given ``entry`` as its ``standing`` (in place if it
    had one, else last) and written atomically, as training writes it
    (``json.dumps(..., indent=2)``).

    Raises:
        MetricsError: as ``check_agent``.
        formation_env.storage.output_folder.DirectoryBusyError: another
            command holds the folder's lock.
    """
    from ..storage.files import atomic_write_text
    from ..storage.output_folder import folder_lock

    folder = Path(directory)
    with folder_lock(folder, "formation standing"):
        record = check_agent(folder)
        record[STANDING_KEY] = dict(entry)
        return atomic_write_text(folder / TRAIN_FILE, json.dumps(record, indent=2))
