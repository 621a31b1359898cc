"""Formation shapes as body-frame offsets from ``R_1``, and their schedule.

An offset ``(a, b)`` puts a robot ``a`` metres ahead of ``R_1`` and ``b``
metres to its left, in ``R_1``'s reference body frame. A schedule starts in
one shape and switches to others, each switch blended over a window with a
raised cosine, so the offsets have continuous first derivatives.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..model.unicycle import FloatArray


def collateral(n: int, spacing: float = 1.0) -> FloatArray:
    """Line abreast: ``R_2`` left of ``R_1``, ``R_3`` right, then further out."""
    k = np.arange(1, n)
    return _with_leader(0.0 * k, spacing * ((k + 1) // 2) * (-1.0) ** (k + 1))


def sequential(n: int, spacing: float = 1.0) -> FloatArray:
    """Column: every robot ``spacing`` behind the one before."""
    k = np.arange(1, n)
    return _with_leader(-spacing * k, 0.0 * k)


def wedge(n: int, spacing: float = 1.0) -> FloatArray:
    """A V opening backwards: pairs at ``(-k, +k)`` and ``(-k, -k)``."""
    k = np.arange(1, n)
    rank = (k + 1) // 2
    return _with_leader(-spacing * rank, spacing * rank * (-1.0) ** (k + 1))


def echelon(n: int, spacing: float = 1.0) -> FloatArray:
    """A diagonal line behind and to the right of ``R_1``."""
    k = np.arange(1, n)
    return _with_leader(-spacing * k, -spacing * k)


def _with_leader(ahead: NDArray[np.floating], left: NDArray[np.floating]) -> FloatArray:
    """Offsets ``(n, 2)``: ``R_1`` at the origin, then the followers' ``(a, b)``."""
    offsets = np.zeros((ahead.size + 1, 2))
    offsets[1:, 0] = ahead
    offsets[1:, 1] = left
    return offsets


SHAPES: Mapping[str, Callable[..., FloatArray]] = {
    "collateral": collateral,
    "sequential": sequential,
    "wedge": wedge,
    "echelon": echelon,
}
"""Shape families by name: ``SHAPES[name](n, spacing)`` gives ``(n, 2)`` offsets."""


def make_shape(name: str, n: int, spacing: float = 1.0) -> FloatArray:
    """The offsets ``(n, 2)`` of a named shape of ``n`` robots."""
    if not isinstance(name, str) or name not in SHAPES:
        raise ValueError(
            f"unknown shape {name!r}: a shape is one name of {sorted(SHAPES)}"
        )
    return SHAPES[name](n, spacing)


def raised_cosine(
    time: ArrayLike, start: float, end: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Blend progress ``s(t) = (1 - cos(pi u)) / 2``, ``u = (t - start)/(end - start)``.

    Returns ``(s, ds/dt, d2s/dt2)``; ``s`` is 0 before ``start`` and 1 after
    ``end``, and its derivatives are 0 outside the window.
    """
    time = np.asarray(time, dtype=np.float64)
    width = end - start
    phase = np.pi * np.minimum(np.maximum((time - start) / width, 0.0), 1.0)
    cos_phase = np.cos(phase)
    inside = (time > start) & (time < end)
    s = 0.5 * (1.0 - cos_phase)
    ds = np.where(inside, 0.5 * np.pi / width * np.sin(phase), 0.0)
    d2s = np.where(inside, 0.5 * (np.pi / width) ** 2 * cos_phase, 0.0)
    return s, ds, d2s


class Offsets(NamedTuple):
    """Offsets and their time derivatives, each of shape ``(T, n, 2)``."""

    value: FloatArray
    rate: FloatArray
    accel: FloatArray


@dataclass(frozen=True)
class ShapeSwitch:
    """A switch to ``shape``, blended from ``start`` to ``end`` (seconds)."""

    start: float
    end: float
    shape: str


@dataclass(frozen=True)
class FormationSchedule:
    """The formation shape over time.

    Attributes:
        shapes: Shape name to ``(n, 2)`` offsets (row 0, ``R_1``, is zero).
        initial: The shape at ``t = 0``.
        switches: Non-overlapping switches in time order.
    """

    shapes: Mapping[str, FloatArray]
    initial: str
    switches: tuple[ShapeSwitch, ...] = ()

    def __post_init__(self) -> None:
        names = [self.initial] + [s.shape for s in self.switches]
        missing = sorted(set(names) - set(self.shapes))
        if missing:
            raise ValueError(
                f"schedule names unknown shapes {missing}; "
                f"defined: {sorted(self.shapes)}"
            )
        sizes = {np.shape(v) for v in self.shapes.values()}
        if len(sizes) != 1 or len(next(iter(sizes))) != 2 or next(iter(sizes))[1] != 2:
            raise ValueError(f"all shapes must be (n, 2) arrays of one n, got {sizes}")
        last = -np.inf
        for s in self.switches:
            if not (np.isfinite(s.start) and np.isfinite(s.end) and s.start < s.end):
                raise ValueError(f"a switch needs finite start < end, got {s}")
            if s.start < last:
                raise ValueError(f"switches must not overlap and be in time order: {s}")
            last = s.end

    @property
    def n_robots(self) -> int:
        """Number of robots in every shape."""
        return int(np.shape(self.shapes[self.initial])[0])

    def offsets(self, times: ArrayLike) -> Offsets:
        """Offsets and their first two derivatives at ``times`` (shape ``(T,)``)."""
        times = np.asarray(times, dtype=np.float64)
        current = np.asarray(self.shapes[self.initial], dtype=np.float64)
        # Value, rate and accel together, ``(3, n, 2, T)``: time last, so each
        # switch adds its step times its blend along contiguous rows. They
        # are handed out as ``(T, n, 2)`` views.
        along_time = current.shape + (1,) * times.ndim
        total = np.zeros((3,) + current.shape + times.shape)
        total[0] = current.reshape(along_time)
        for switch in self.switches:
            target = np.asarray(self.shapes[switch.shape], dtype=np.float64)
            blend = np.array(raised_cosine(times, switch.start, switch.end))
            total += (target - current).reshape(along_time) * blend[:, None, None]
            current = target
        time_axes = tuple(range(3, total.ndim))
        value, rate, accel = total.transpose((0, *time_axes, 1, 2))
        return Offsets(value, rate, accel)
