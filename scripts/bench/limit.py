"""The flop-count limit of the batched step: its operations against this core's peak.

``PAPER_STEP`` counts, from the formulas of ``formation_env.sim.kernels.step``
(``paper``: 3 robots, the leader on the RH-LF law, R2 SBOC on R1, R3 SSOC
on R1 and R2, every realism stage off, no formation parameters), the
operations of one formation-step: flops (an add, a multiply, a compare, a
min or max: one each), divisions and square roots, and calls of libm
(``sin``, ``cos``, the ``sincos`` that LLVM makes of a sine and a cosine
of one angle, ``hypot``). The wrap of an angle in range costs no ``fmod``
(``unicycle.wrap_row``); a prediction inside the SSOC side band (rare)
costs one more square root.

``measure_costs`` times, live, in compiled loops on this core: the peak
flop rate (independent multiply-adds that LLVM vectorizes: the core's FMA
units full), and the time of one division, square root and libm call at
its best throughput (independent inputs in the cache). The limit is the
step with nothing but that work at those rates: ``1 / (flops / peak +
sum(calls x time))`` formation-steps/s; the benchmark prints the fraction
of it that the batched env reaches at B = 4096.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numba import njit


class Count(NamedTuple):
    """Operations of one stage of a formation-step."""

    stage: str
    flops: int
    divisions: int  # divisions and square roots
    sin: int
    cos: int
    sincos: int
    hypot: int


PAPER_STEP = (
    Count(
        "clip to (22): 3 robots x 2 inputs (min, max, sub, abs, cmp)", 30, 0, 0, 0, 0, 0
    ),
    Count("leader: the RH-LF law (14)/(23), sin and cos of theta_e", 26, 2, 0, 0, 1, 0),
    Count(
        "advance (1): 3 x step_heading_row (cos, sin of theta; the half turn's "
        "series; chord; two turns by h; wrap)",
        144,
        0,
        0,
        0,
        3,
        0,
    ),
    Count("SBOC points (4) of R2, R3: offset turned, wrap", 28, 0, 0, 0, 0, 0),
    Count("SSOC point of R3: axis, chord foot, half chord, side", 42, 6, 0, 0, 0, 0),
    Count("errors (5) and cost (13): 3 robots (cos, sin: advance)", 66, 0, 0, 0, 0, 0),
)
"""One ``paper`` formation-step of ``kernels.step``, stage by stage."""


def total(counts: tuple[Count, ...] = PAPER_STEP) -> Count:
    """The counts summed over the stages."""
    return Count(
        "formation-step",
        *(sum(getattr(c, field) for c in counts) for field in Count._fields[1:]),
    )


@njit(fastmath=True)
def _fma_loop(seed: float, reps: int) -> float:
    # 16 independent multiply-add chains: LLVM packs them into vector FMAs
    a0, a1, a2, a3 = seed, seed + 1.0, seed + 2.0, seed + 3.0
    a4, a5, a6, a7 = seed + 4.0, seed + 5.0, seed + 6.0, seed + 7.0
    b0, b1, b2, b3 = seed + 8.0, seed + 9.0, seed + 10.0, seed + 11.0
    b4, b5, b6, b7 = seed + 12.0, seed + 13.0, seed + 14.0, seed + 15.0
    m, c = 0.999999, 1e-6
    for _ in range(reps):
        a0 = a0 * m + c
        a1 = a1 * m + c
        a2 = a2 * m + c
        a3 = a3 * m + c
        a4 = a4 * m + c
        a5 = a5 * m + c
        a6 = a6 * m + c
        a7 = a7 * m + c
        b0 = b0 * m + c
        b1 = b1 * m + c
        b2 = b2 * m + c
        b3 = b3 * m + c
        b4 = b4 * m + c
        b5 = b5 * m + c
        b6 = b6 * m + c
        b7 = b7 * m + c
    return a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7 + b0 + b1 + b2 + b3 + b4 + b5 + b6 + b7


FMA_FLOPS = 32
"""Flops of one pass of ``_fma_loop`` (16 multiply-adds)."""


@njit
def _calls(kind: int, x: np.ndarray, reps: int) -> float:
    # one libm call (or division, square root) per element, independent inputs
    total = 0.0
    for _ in range(reps):
        for i in range(x.shape[0]):
            v = x[i]
            if kind == 0:
                total += math.sin(v)
            elif kind == 1:
                total += math.cos(v)
            elif kind == 2:
                total += math.sin(v) * math.cos(v)
            elif kind == 3:
                total += math.hypot(v, 0.5)
            elif kind == 4:
                total += 1.0 / v
            elif kind == 5:
                total += math.sqrt(v)
            else:
                total += v
    return total


CALLS = ("sin", "cos", "sincos", "hypot", "division", "sqrt", "empty")
"""The kinds ``_calls`` times, in its order (``empty``: the loop alone)."""


def _timed(function: Callable[..., float], *args: Any) -> float:
    """CPU seconds of ``function(*args)``."""
    start = time.process_time()
    function(*args)
    return time.process_time() - start


def _best(
    function: Callable[..., float], seconds: float, *args: Any
) -> tuple[float, int]:
    """The best of 3 timings of ``function(*args, reps)``, about ``seconds`` each."""
    reps = 8
    while _timed(function, *args, reps) < seconds / 4:
        reps *= 2
    return min(_timed(function, *args, reps) for _ in range(3)), reps


def measure_costs(seconds: float = 0.2) -> dict[str, float]:
    """This core's peak ``flops`` per second and each call's time in s (live).

    Each is the best of three timings of about ``seconds`` CPU seconds.
    """
    _fma_loop(1.0, 10)
    elapsed, reps = _best(_fma_loop, seconds, 1.0)
    costs = {"flops": FMA_FLOPS * reps / elapsed}
    x = np.random.default_rng(0).uniform(0.1, 3.0, 4096)
    per_call: dict[str, float] = {}
    for kind, name in enumerate(CALLS):
        _calls(kind, x, 1)
        elapsed, reps = _best(_calls, seconds, kind, x)
        per_call[name] = elapsed / (reps * x.shape[0])
    empty = per_call.pop("empty")
    for name, value in per_call.items():
        costs[name] = max(value - empty, 0.0)
    return costs


def limit_rate(costs: dict[str, float], count: Count | None = None) -> float:
    """Formation-steps/s of a step that does ``count``'s work at ``costs``' rates."""
    c = total() if count is None else count
    seconds = (
        c.flops / costs["flops"]
        + c.divisions * 0.5 * (costs["division"] + costs["sqrt"])
        + c.sin * costs["sin"]
        + c.cos * costs["cos"]
        + c.sincos * costs["sincos"]
        + c.hypot * costs["hypot"]
    )
    return 1.0 / seconds
