"""The group leader's reference motion from speed and turn-rate profiles.

The leader ``R_1`` follows a path given by its speed ``v(t)`` and angular
velocity ``omega(t) = v(t) kappa(t)``, both piecewise linear in time: straight
lines (``omega = 0``), arcs (constant ``omega``) and linear curvature ramps
between them. The heading is integrated in closed form (piecewise quadratic);
the position by Gauss-Legendre quadrature on every piece between profile
knots, where the integrand is analytic, so the reference is exact to
round-off.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .unicycle import FloatArray

_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(8)
MAX_PIECE = 1.0
"""Longest quadrature piece (s): 8-point Gauss-Legendre is exact to round-off
on it for turn rates up to a few rad/s (the limits (22) allow 0.5)."""


@dataclass(frozen=True)
class PiecewiseLinear:
    """A function of time, linear between knots and constant outside them.

    Attributes:
        knots: Strictly increasing times in seconds.
        values: The function's values at the knots.
    """

    knots: tuple[float, ...]
    values: tuple[float, ...]
    _t: FloatArray = field(init=False, repr=False, compare=False)
    _f: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.knots, dtype=np.float64)
        f = np.asarray(self.values, dtype=np.float64)
        if t.ndim != 1 or t.shape != f.shape or t.size == 0:
            raise ValueError(
                "a profile needs as many knots as values (at least one), got "
                f"{t.size} knots and {f.size} values"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(f))):
            raise ValueError("profile knots and values must be finite")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"profile knots must increase strictly, got {self.knots}")
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_f", f)

    @classmethod
    def constant(cls, value: float) -> PiecewiseLinear:
        """A constant profile."""
        return cls((0.0,), (float(value),))

    def __call__(self, time: ArrayLike) -> FloatArray:
        """The value at ``time``."""
        return np.interp(np.asarray(time, dtype=np.float64), self._t, self._f)

    def slope(self, time: ArrayLike) -> FloatArray:
        """The time derivative at ``time`` (right derivative at a knot)."""
        time = np.asarray(time, dtype=np.float64)
        if self._t.size == 1:
            return np.zeros_like(time)
        slopes = np.diff(self._f) / np.diff(self._t)
        piece = np.searchsorted(self._t, time, side="right") - 1
        inside = (piece >= 0) & (piece < slopes.size)
        return np.where(inside, slopes[np.clip(piece, 0, slopes.size - 1)], 0.0)

    def integral(self, time: ArrayLike) -> FloatArray:
        """``int_0^time f(s) ds``, in closed form (exact for linear pieces)."""
        time = np.asarray(time, dtype=np.float64)
        return self._antiderivative(time) - self._antiderivative(np.zeros(()))

    def _antiderivative(self, s: FloatArray) -> FloatArray:
        """An antiderivative ``F`` with ``F(knots[0]) = 0``."""
        t, f = self._t, self._f
        if t.size == 1:
            return (s - t[0]) * f[0]
        cum = np.concatenate(([0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))))
        piece = np.clip(np.searchsorted(t, s, side="right") - 1, 0, t.size - 2)
        t0, f0 = t[piece], f[piece]
        slope = (f[piece + 1] - f0) / (t[piece + 1] - t0)
        ds = s - t0
        inner = cum[piece] + f0 * ds + 0.5 * slope * ds**2
        before = (s - t[0]) * f[0]
        after = cum[-1] + (s - t[-1]) * f[-1]
        return np.where(s < t[0], before, np.where(s > t[-1], after, inner))

    @property
    def knot_times(self) -> FloatArray:
        """The knots as an array."""
        return self._t

    def max_abs(self) -> float:
        """The largest ``|f|`` anywhere."""
        return float(np.max(np.abs(self._f)))


class LeaderMotion(NamedTuple):
    """The leader's reference at a set of times (arrays of shape ``(T,)``)."""

    pose: FloatArray  # (T, 3)
    speed: FloatArray  # v
    accel: FloatArray  # dv/dt
    turn_rate: FloatArray  # omega
    turn_accel: FloatArray  # d omega / dt


@dataclass(frozen=True)
class LeaderPath:
    """The group leader's reference: start pose, speed and turn-rate profiles.

    Attributes:
        start: Reference pose ``(x, y, theta)`` at ``t = 0``.
        speed: ``v(t)`` in m/s; it must stay positive.
        turn_rate: ``omega(t)`` in rad/s.
    """

    start: tuple[float, float, float]
    speed: PiecewiseLinear
    turn_rate: PiecewiseLinear

    def heading(self, time: ArrayLike) -> FloatArray:
        """Reference heading ``theta_1(t) = theta_1(0) + int omega``, unwrapped."""
        return self.start[2] + self.turn_rate.integral(time)

    def evaluate(self, times: ArrayLike) -> LeaderMotion:
        """The reference pose and its derivatives at ``times >= 0``.

        The position is ``p(0) + int_0^t v (cos theta, sin theta) ds``, with the
        integral split at every knot of either profile, at every requested
        time and every ``MAX_PIECE`` seconds, and each piece done by 8-point
        Gauss-Legendre quadrature.
        """
        times = np.asarray(times, dtype=np.float64)
        if times.ndim != 1 or np.any(times < 0) or not np.all(np.isfinite(times)):
            raise ValueError("times must be a 1-D array of finite values >= 0")
        order = np.argsort(times, kind="stable")
        knots = np.concatenate((self.speed.knot_times, self.turn_rate.knot_times))
        top = times.max(initial=0.0)
        # Pieces of at most MAX_PIECE seconds keep the quadrature exact to
        # round-off however sparse the requested times are.
        grid = np.arange(0.0, top, MAX_PIECE)
        breaks = np.unique(
            np.concatenate(([0.0], times, knots[(knots > 0) & (knots < top)], grid))
        )
        lo, hi = breaks[:-1], breaks[1:]
        half = 0.5 * (hi - lo)
        nodes = (lo + half)[:, None] + half[:, None] * _GAUSS_NODES  # (P, 8)
        speed = self.speed(nodes)
        heading = self.heading(nodes)
        dx = half * ((speed * np.cos(heading)) @ _GAUSS_WEIGHTS)
        dy = half * ((speed * np.sin(heading)) @ _GAUSS_WEIGHTS)
        xs = self.start[0] + np.concatenate(([0.0], np.cumsum(dx)))
        ys = self.start[1] + np.concatenate(([0.0], np.cumsum(dy)))
        where = np.searchsorted(breaks, times[order])
        pose = np.empty((times.size, 3))
        pose[order, 0] = xs[where]
        pose[order, 1] = ys[where]
        pose[:, 2] = self.heading(times)
        return LeaderMotion(
            pose=pose,
            speed=self.speed(times),
            accel=self.speed.slope(times),
            turn_rate=self.turn_rate(times),
            turn_accel=self.turn_rate.slope(times),
        )


def ramped_turn_rate(
    segments: list[tuple[float, float]], ramp: float
) -> PiecewiseLinear:
    """A turn-rate profile from ``(start_time, omega)`` segments with linear ramps.

    Each change of ``omega`` at a nominal time ``t`` is spread over a ramp of
    ``ramp`` seconds centred on ``t``, so the integral (the heading change) of
    every segment is kept exactly.

    Args:
        segments: ``(start_time, omega)`` pairs, the first at time 0,
            start times increasing by more than ``ramp``.
        ramp: Duration of each ramp in seconds (> 0).
    """
    if ramp <= 0:
        raise ValueError(f"ramp must be > 0 s, got {ramp}")
    starts = [s for s, _ in segments]
    if not segments or starts[0] != 0.0 or np.any(np.diff(starts) <= ramp):
        raise ValueError(
            "segments must start at t=0 and be longer than the ramp "
            f"({ramp} s), got start times {starts}"
        )
    knots: list[float] = [0.0]
    values: list[float] = [segments[0][1]]
    for (t, omega), (_, previous) in zip(segments[1:], segments[:-1], strict=True):
        knots += [t - 0.5 * ramp, t + 0.5 * ramp]
        values += [previous, omega]
    return PiecewiseLinear(tuple(knots), tuple(values))
