"""RH-LF on ``random`` at every size: the tail RMS position error, by depth too.

::

    .venv/bin/python scripts/random_convergence.py [--seeds 3] [--max-depth 2|none]

runs RH-LF in both modes (``rhlf``, feedback; ``rhlf-rh``, receding
horizon) on ``random`` with ``n_robots`` from 2 to 12, over the first
``--seeds`` held-out seeds of ``formation compare``
(``HELD_OUT_SEED_START + k``), and prints two markdown tables: the largest
over the seeds of the RMS position error of all followers after
``SETTLE`` s (of the 40 s episode), per size and mode; and that error per
depth in the drawn graph (links from ``R_1``), over every size and seed.
``--max-depth`` is the scenario's option (``none``: chains as deep as the
formation, the draw before the bound).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from typing import Any

import numpy as np

import formation_env
from formation_env.evaluation.comparison import HELD_OUT_SEED_START
from formation_env.evaluation.policies import resolve_policy
from formation_env.sim.layout import GRAPH_FIRST, GRAPH_SECOND, GRAPH_SSOC

SETTLE = 30.0
"""s after which the error is measured (the ``random`` episodes last 40 s)."""

MODES = ("rhlf", "rhlf-rh")
SIZES = range(2, 13)


def depths(env: formation_env.FormationEnv) -> dict[str, int]:
    """Agent to its links from ``R_1`` in the episode's interaction graph."""
    graph = env.unwrapped.sim.graph[:, 0]
    depth = [0]
    for j in range(1, graph.shape[1]):
        lead = [int(graph[GRAPH_FIRST, j])]
        if graph[GRAPH_SSOC, j]:
            lead.append(int(graph[GRAPH_SECOND, j]))
        depth.append(1 + max(depth[i] for i in lead))
    return {f"robot_{j + 1}": d for j, d in enumerate(depth) if j > 0}


def tail_errors(
    mode: str, n: int, seed: int, options: dict[str, Any], settle: float = SETTLE
) -> tuple[dict[str, float], dict[str, int]]:
    """Agent to its RMS position error after ``settle`` s, and its depth."""
    env = formation_env.parallel_env("random", n_robots=n, **options)
    policy = resolve_policy(mode)
    observations, _ = env.reset(seed=seed)
    depth = depths(env)
    squares: dict[str, list[float]] = defaultdict(list)
    step = 0
    while env.agents:
        observations, *_ = env.step(policy(observations))
        step += 1
        if step * env.unwrapped.sim.dt > settle:
            for agent, o in observations.items():
                squares[agent].append(float(o[0] ** 2 + o[1] ** 2))
    return {a: float(np.sqrt(np.mean(s))) for a, s in squares.items()}, depth


def measure(
    seeds: int, options: dict[str, Any]
) -> tuple[dict[tuple[str, int], float], dict[tuple[str, int], list[float]]]:
    """``(mode, n) -> worst tail RMS`` over seeds, ``(mode, depth) -> errors``."""
    worst: dict[tuple[str, int], float] = {}
    by_depth: dict[tuple[str, int], list[float]] = defaultdict(list)
    for mode in MODES:
        for n in SIZES:
            for k in range(seeds):
                errors, depth = tail_errors(mode, n, HELD_OUT_SEED_START + k, options)
                total = float(np.sqrt(np.mean(np.square(list(errors.values())))))
                worst[mode, n] = max(worst.get((mode, n), 0.0), total)
                for agent, error in errors.items():
                    by_depth[mode, depth[agent]].append(error)
    return worst, by_depth


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--max-depth", default="2")
    args = parser.parse_args(argv)
    depth = None if args.max_depth.lower() == "none" else int(args.max_depth)
    began = time.perf_counter()
    worst, by_depth = measure(args.seeds, {"max_depth": depth})
    print(
        f"random, max_depth={depth}, held-out seeds {HELD_OUT_SEED_START} + 0.."
        f"{args.seeds - 1}: the largest RMS position error (m) after {SETTLE:g} s\n"
    )
    print("| mode | " + " | ".join(f"n={n}" for n in SIZES) + " |")
    print("|---|" + "---|" * len(SIZES))
    for mode in MODES:
        cells = " | ".join(f"{worst[mode, n]:.3f}" for n in SIZES)
        print(f"| {mode} | {cells} |")
    print("\nper follower, by depth (links from R1): median / largest (followers)\n")
    levels = sorted({d for _, d in by_depth})
    print("| mode | " + " | ".join(f"depth {d}" for d in levels) + " |")
    print("|---|" + "---|" * len(levels))
    for mode in MODES:
        by_level: list[str] = []
        for d in levels:
            e = by_depth.get((mode, d), [])
            by_level.append(
                f"{np.median(e):.3f} / {max(e):.3f} ({len(e)})" if e else "-"
            )
        print(f"| {mode} | " + " | ".join(by_level) + " |")
    print(f"\n({time.perf_counter() - began:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
