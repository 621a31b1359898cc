"""Learned followers against the classical controllers at size: a J table.

::

    .venv/bin/python scripts/size_comparison.py [--seeds 10] [--n-robots 8]
        [--classical rhlf rhlf-rh kanayama nmpc]
        [--learned ppo gain-schedule ppo-residual] [--json FILE]

runs every policy with the harness (``formation_env.evaluation.evaluate``) on
``fig1`` (six robots, fixed start poses: every seed is the same episode, so
seed 0 only) and on ``straight`` and ``circle`` with ``--n-robots`` robots
(their default shapes, ``wedge`` and ``collateral``, the default star graph
and start noise 0.3 m / 0.3 rad) over the held-out seeds ``1000000000 ...``
that ``formation compare`` uses. It prints a markdown table of the mean total
``J`` of (13) per policy and scenario, the best classical controller's, and
for every learned agent its ratio to that and whether it pays at most it;
then the RMS position error of all followers from 20 s, m. A policy is a
``--policy`` spec (a baseline, a shipped agent, the path of a trained
agent), optionally as ``LABEL=SPEC``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.evaluation import evaluate
from formation_env.evaluation.comparison import HELD_OUT_SEED_START
from formation_env.evaluation.policies import resolve_policy

CLASSICAL = ("rhlf", "rhlf-rh", "kanayama", "nmpc")
LEARNED = ("ppo", "gain-schedule", "ppo-residual")


@dataclass(frozen=True)
class Case:
    """One column of the table: a scenario, its options and its seeds."""

    label: str
    scenario: str
    options: Mapping[str, Any]
    seeds: tuple[int, ...]


def cases(n_robots: int, n_seeds: int) -> list[Case]:
    """``fig1`` on seed 0; ``straight``, ``circle`` at ``n_robots``, held-out seeds."""
    if n_seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {n_seeds}")
    held_out = tuple(range(HELD_OUT_SEED_START, HELD_OUT_SEED_START + n_seeds))
    sized = {"n_robots": n_robots}
    return [
        Case("fig1", "fig1", {}, (0,)),
        Case(f"straight n={n_robots}", "straight", sized, held_out),
        Case(f"circle n={n_robots}", "circle", sized, held_out),
    ]


def labelled(specs: Sequence[str]) -> dict[str, str]:
    """``LABEL=SPEC`` or ``SPEC`` (label: its last path part) -> {label: spec}."""
    out: dict[str, str] = {}
    for item in specs:
        label, sep, spec = item.partition("=")
        if not sep:
            spec, label = item, Path(item.rstrip("/")).name or item
        if not label or not spec:
            raise ValueError(f"bad policy {item!r}: give SPEC or LABEL=SPEC")
        if label in out:
            raise ValueError(f"policy label {label!r} given twice")
        out[label] = spec
    return out


def measure(
    classical: Mapping[str, str],
    learned: Mapping[str, str],
    columns: Sequence[Case],
) -> dict[str, Any]:
    """Mean total J and RMS position error per policy and case, and the verdicts.

    Returns:
        ``{"J": {policy: {case: J}}, "J_per_seed": {policy: {case: [J]}},
        "below": {learned: {case: seeds}}, "rms": {...}, "seconds": {policy:
        s}, "best": {case: (policy, J)}, "ratio": {learned: {case: J / best}},
        "meets": {learned: {case: bool}}}``: ``J`` and ``rms`` are means over
        the case's seeds, ``best`` the classical controller of least mean
        ``J``, ``below`` the number of seeds on which the learned agent pays
        at most that controller.
    """
    overlap = set(classical) & set(learned)
    if overlap:
        raise ValueError(f"labels both classical and learned: {sorted(overlap)}")
    if not classical:
        raise ValueError("give at least one classical controller")
    specs = {**classical, **learned}
    j: dict[str, dict[str, float]] = {}
    rms: dict[str, dict[str, float]] = {}
    per_seed: dict[str, dict[str, list[float]]] = {}
    seconds: dict[str, float] = {}
    for label, spec in specs.items():
        start = time.perf_counter()
        j[label], rms[label], per_seed[label] = {}, {}, {}
        for case in columns:
            result = evaluate(
                {label: resolve_policy(spec)}, [case.scenario], case.seeds, case.options
            )
            total = [r for r in result.rows if r["robot"] == "total"]
            if len(total) != len(case.seeds):
                raise RuntimeError(f"{label} on {case.label}: {len(total)} episodes")
            per_seed[label][case.label] = [float(r["J"]) for r in total]
            j[label][case.label] = float(np.mean(per_seed[label][case.label]))
            rms[label][case.label] = float(
                np.mean([r["rms_position_error"] for r in total])
            )
        seconds[label] = time.perf_counter() - start
        print(f"{label}: {seconds[label]:.0f} s", file=sys.stderr, flush=True)
    best: dict[str, tuple[str, float]] = {}
    for case in columns:
        name = min(classical, key=lambda c: j[c][case.label])
        best[case.label] = (name, j[name][case.label])
    ratio = {
        p: {c.label: j[p][c.label] / best[c.label][1] for c in columns} for p in learned
    }
    meets = {
        p: {c.label: j[p][c.label] <= best[c.label][1] for c in columns}
        for p in learned
    }
    below = {
        p: {
            c.label: sum(
                mine <= theirs
                for mine, theirs in zip(
                    per_seed[p][c.label],
                    per_seed[best[c.label][0]][c.label],
                    strict=True,
                )
            )
            for c in columns
        }
        for p in learned
    }
    return {
        "J": j,
        "J_per_seed": per_seed,
        "below": below,
        "rms": rms,
        "seconds": seconds,
        "best": best,
        "ratio": ratio,
        "meets": meets,
    }


def markdown(result: Mapping[str, Any], columns: Sequence[Case]) -> str:
    """The J table (with the best classical and the verdicts) and the RMS table."""
    labels = [c.label for c in columns]
    head = "| policy | " + " | ".join(f"`{c}`" for c in labels) + " |"
    rule = "|---|" + "---|" * len(labels)
    learned = list(result["meets"])
    j, best, j_seeds = result["J"], result["best"], result["J_per_seed"]
    lines = [
        "Mean total J (learned: J / best classical, whether <= 1; the seeds on "
        "which it pays at most the best classical):",
        "",
        head,
    ]
    lines.append(rule)
    for policy in j:
        cells = []
        for c in labels:
            cell = f"{j[policy][c]:.3f}"
            if policy in learned:
                mark = "yes" if result["meets"][policy][c] else "no"
                wins = f"{result['below'][policy][c]}/{len(j_seeds[policy][c])}"
                cell += f" ({result['ratio'][policy][c]:.3f}, {mark}; {wins})"
            elif best[c][0] == policy:
                cell = f"**{cell}**"
            cells.append(cell)
        lines.append(f"| {policy} | " + " | ".join(cells) + " |")
    lines.append(
        "| best classical | "
        + " | ".join(f"{best[c][1]:.3f} ({best[c][0]})" for c in labels)
        + " |"
    )
    lines += ["", "At most the best classical on every column:", ""]
    for policy in learned:
        every = all(result["meets"][policy].values())
        lines.append(f"- {policy}: {'yes' if every else 'no'}")
    lines += ["", "RMS position error of all followers from 20 s (m), mean over seeds:"]
    lines += ["", head, rule]
    for policy, row in result["rms"].items():
        rms_cells = " | ".join(f"{row[c]:.4f}" for c in labels)
        lines.append(f"| {policy} | {rms_cells} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=10, help="held-out seeds (10)")
    parser.add_argument("--n-robots", type=int, default=8, help="straight/circle (8)")
    parser.add_argument("--classical", nargs="+", default=list(CLASSICAL))
    parser.add_argument("--learned", nargs="*", default=list(LEARNED))
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    args = parser.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # only the baselines then
        pass
    try:
        columns = cases(args.n_robots, args.seeds)
        classical, learned = labelled(args.classical), labelled(args.learned)
        load = os.getloadavg()[0]
        start = time.perf_counter()
        result = measure(classical, learned, columns)
    except ValueError as error:
        parser.exit(2, f"size_comparison: {error}\n")
    wall = time.perf_counter() - start
    seeds = columns[1].seeds
    print(
        f"`fig1`: seed 0; `straight`/`circle`: seeds {seeds[0]} ... {seeds[-1]}; "
        f"{wall:.0f} s wall, load average {load:.1f} at start.\n"
    )
    print(markdown(result, columns))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
