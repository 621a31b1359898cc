"""What every figure of the benchmark shares: the clock, the repeats, the printing.

A figure is measured ``repeats`` times (``measure``: figures taken in
turns) on this process's CPU clock, and printed as the median with the
min-max over the repeats (``line``); a figure that could not be measured is
a ``NotMeasured`` with the reason, never a stand-in number. ``Run`` carries
one run's options, peers and results from section to section.
"""

from __future__ import annotations

import importlib
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import Any

CLOCK = time.process_time
"""Rates are per second of this process's CPU time (one thread): what one idle
core gives, even when other work shares the machine; the wall-clock share is
printed with each section."""

cpu_share: list[float] = []


class NotMeasured(Exception):
    """A figure that could not be measured; the message says why."""


def reason_of(error: BaseException) -> str:
    """One line: the exception's type and message."""
    if isinstance(error, NotMeasured):
        return str(error)
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}".rstrip(": ")


@dataclass
class Figure:
    """One figure's values over the repeats (the median is the figure)."""

    values: list[float] = dataclass_field(default_factory=list)

    @property
    def median(self) -> float:
        return float(statistics.median(self.values))

    @property
    def low(self) -> float:
        return float(min(self.values))

    @property
    def high(self) -> float:
        return float(max(self.values))

    def spread(self, fmt: str = ",.0f", suffix: str = "") -> str:
        """``[min - max over k]`` of the repeats."""
        k = len(self.values)
        if k == 1:
            return "[1 run]"
        return (
            f"[{self.low:{fmt}}{suffix} - {self.high:{fmt}}{suffix}, "
            f"{k} run{'s' if k != 1 else ''}]"
        )


Result = Figure | NotMeasured


def paired_ratio(ours: Result | None, theirs: Result | None) -> Result:
    """Ours/theirs per repeat (measured in turns), or why it is not measured."""
    for name, result in (("ours", ours), ("the peer", theirs)):
        if result is None:
            return NotMeasured(f"{name}: not run")
        if isinstance(result, NotMeasured):
            return NotMeasured(f"{name}: {result}")
    assert isinstance(ours, Figure) and isinstance(theirs, Figure)
    pairs = list(zip(ours.values, theirs.values, strict=False))
    if not pairs:
        return NotMeasured("no repeat measured both")
    return Figure([a / b for a, b in pairs])


def package() -> Any:
    """``formation_env``, imported on first use (a failure is a reason, not a crash).

    Raises:
        NotMeasured: it does not import.
    """
    try:
        return importlib.import_module("formation_env")
    except Exception as error:
        raise NotMeasured(
            f"formation_env does not import: {reason_of(error)}"
        ) from error


def timed_loop(step: Callable[[int], Any], seconds: float, min_iters: int = 3) -> float:
    """Iterations per CPU second of ``step(i)``, run for about ``seconds``."""
    step(0)  # warm-up
    start, wall = CLOCK(), time.perf_counter()
    iters = 0
    while iters < min_iters or CLOCK() - start < seconds:
        step(iters)
        iters += 1
    used = CLOCK() - start
    cpu_share.append(used / max(time.perf_counter() - wall, 1e-9))
    return iters / used


Setup = Callable[[], tuple[Callable[[int], Any], float]]
"""Builds a figure's loop: ``(step, scale)``; the figure is ``scale`` x its rate."""


def measure(
    setups: Sequence[tuple[str, Setup]], repeats: int, seconds: float
) -> dict[str, Result]:
    """Each figure ``repeats`` times, in turns (a, b, a, b, ...)."""
    out: dict[str, Result] = {}
    loops: dict[str, tuple[Callable[[int], Any], float]] = {}
    for key, setup in setups:
        try:
            loops[key] = setup()
            out[key] = Figure()
        except Exception as error:  # reported, never substituted
            out[key] = NotMeasured(reason_of(error))
    for _ in range(repeats):
        for key, (step, scale) in loops.items():
            figure = out[key]
            if not isinstance(figure, Figure):
                continue
            try:
                figure.values.append(scale * timed_loop(step, seconds))
            except Exception as error:
                out[key] = NotMeasured(reason_of(error))
    return out


def say(text: str = "") -> None:
    print(text, flush=True)


def line(label: str, result: Result, unit: str, extra: str = "") -> None:
    """A figure: its median, unit and spread; or why it is not measured."""
    if isinstance(result, NotMeasured):
        say(f"  {label:<44s} not measured: {result}")
    else:
        say(
            f"  {label:<44s} {result.median:>14,.0f} {unit:<20s}"
            f"{result.spread()}{extra}"
        )


def ratio_text(ratio: Result) -> str:
    if isinstance(ratio, NotMeasured):
        return ""
    return f"  ours/theirs = {ratio.median:,.1f}x {ratio.spread('.1f', 'x')}"


@dataclass
class Run:
    """One benchmark run: its options, its peers, and what was measured so far.

    Each section reads the options and the peers and records its figures
    (``record``); the targets are judged on ``results`` at the end, and a
    figure in ``missing`` makes the run incomplete (exit status 1).
    """

    repeats: int
    seconds: float
    quick: bool = False
    soak_steps: int = 0
    skipped: dict[str, str] = dataclass_field(default_factory=dict)
    mpe2: Any = None  # (module, what) or NotMeasured
    vmas: Any = None  # (torch, vmas, what) or NotMeasured
    results: dict[str, Result] = dataclass_field(default_factory=dict)
    missing: list[str] = dataclass_field(default_factory=list)
    notes: dict[str, Any] = dataclass_field(default_factory=dict)

    def record(self, key: str, label: str, result: Result) -> Result:
        """Keep figure ``key``; a figure not measured is also ``missing``."""
        self.results[key] = result
        if isinstance(result, NotMeasured):
            self.missing.append(f"{label}: {result}")
        return result

    def result(self, key: str, section: str) -> Result:
        """Figure ``key`` of ``section``, or why it is not there."""
        if key in self.results:
            return self.results[key]
        return NotMeasured(self.skipped.get(section, "not run"))

    def measure(self, setups: Sequence[tuple[str, Setup]]) -> dict[str, Result]:
        """``measure`` with this run's repeats and seconds."""
        return measure(setups, self.repeats, self.seconds)
