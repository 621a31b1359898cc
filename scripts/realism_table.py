"""RH-LF on the paper scenario under pose-measurement noise and delay: a J table.

::

    .venv/bin/python scripts/realism_table.py [--seeds 5] [--actuator STD]

runs ``baselines.RHLFPolicy`` (feedback mode) with the harness
(``formation_env.evaluation.evaluate``) on ``paper`` for every pose-noise
std ``s`` (``pose_noise = (s, s, s)``: m, m and rad) and every measurement
delay, over seeds ``0 .. N-1``, and prints a markdown table of the mean
(and the spread, min-max) of the total ``J`` over the seeds, the RMS
position error from 20 s and the fraction of saturated inputs. The
leader's RH-LF law sees the same noise and delay as the followers.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from formation_env.baselines import RHLFPolicy
from formation_env.evaluation import evaluate

NOISE = (0.0, 0.01, 0.02, 0.05, 0.1)
DELAYS = (0, 1, 2, 5)


def measure(
    seeds: int, actuator: float = 0.0
) -> dict[tuple[float, int], dict[str, float]]:
    """``(noise, delay) -> {J, J_min, J_max, rms, saturated}`` over the seeds."""
    out = {}
    for noise in NOISE:
        for delay in DELAYS:
            result = evaluate(
                {"rhlf": RHLFPolicy()},
                ["paper"],
                range(seeds),
                {
                    "pose_noise": (noise, noise, noise),
                    "delay": delay,
                    "actuator_noise": actuator,
                },
            )
            total = [r for r in result.rows if r["robot"] == "total"]
            j = np.array([r["J"] for r in total])
            out[noise, delay] = {
                "J": float(j.mean()),
                "J_min": float(j.min()),
                "J_max": float(j.max()),
                "rms": float(np.mean([r["rms_position_error"] for r in total])),
                "saturated": float(np.mean([r["saturated_fraction"] for r in total])),
            }
    return out


def markdown(table: dict[tuple[float, int], dict[str, float]], seeds: int) -> str:
    """The J table (rows: noise; columns: delay) and the RMS error table."""
    head = "| pose noise std | " + " | ".join(f"delay {d}" for d in DELAYS) + " |"
    rule = "|---|" + "---|" * len(DELAYS)
    lines = [f"Total J (mean over {seeds} seeds; min-max):", "", head, rule]
    for noise in NOISE:
        cells = []
        for delay in DELAYS:
            m = table[noise, delay]
            spread = (
                ""
                if m["J_max"] - m["J_min"] < 5e-4
                else f" ({m['J_min']:.2f}-{m['J_max']:.2f})"
            )
            cells.append(f"{m['J']:.3f}{spread}")
        label = f"{noise:g} m, {noise:g} rad" if noise else "0 (the paper)"
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", "RMS position error from t = 20 s (m), saturated inputs:", ""]
    lines += [head, rule]
    for noise in NOISE:
        cells = [
            f"{table[noise, d]['rms']:.3f}, {100 * table[noise, d]['saturated']:.0f}%"
            for d in DELAYS
        ]
        lines.append(f"| {noise:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (5)")
    parser.add_argument(
        "--actuator", type=float, default=0.0, help="actuator noise std (0)"
    )
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.actuator < 0:
        parser.error("--seeds must be >= 1 and --actuator >= 0")
    start = time.perf_counter()
    table = measure(args.seeds, args.actuator)
    print(markdown(table, args.seeds))
    print(f"\n({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
