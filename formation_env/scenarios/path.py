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

import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..model.unicycle import FloatArray

_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(8)
MAX_PIECE = 1.0
"""Longest quadrature piece (s): 8-point Gauss-Legendre is exact to round-off
on it for turn rates up to a few rad/s (the limits (22) allow 0.5)."""


class _Pieces(NamedTuple):
    """A ``PiecewiseLinear``'s closed-form coefficients on its ``n + 1`` pieces.

    Piece ``k = 0..n`` runs from knot ``k - 1`` to knot ``k`` (the first and
    the last are unbounded). Each is anchored at ``a = knots[max(k - 1, 0)]``:
    its start, or for the first piece its end. The outer pieces have zero
    slope and zero width.
    """

    bounds: FloatArray  # (n,) the knots, the last nudged up to close its piece
    start: FloatArray  # (n + 1,) the anchor a
    value: FloatArray  # (n + 1,) f(a)
    cumulative: FloatArray  # (n + 1,) F(a), with F(knots[0]) = 0
    half_slope: FloatArray  # (n + 1,) half the slope df/dt on the piece
    width: FloatArray  # (n + 1,) the piece's length (0 for the outer pieces)

    @classmethod
    def of(cls, t: FloatArray, f: FloatArray, slope: FloatArray) -> _Pieces:
        """The coefficients for knots ``t``, values ``f``, piece slopes ``slope``."""
        widths = t[1:] - t[:-1]
        areas = 0.5 * (f[1:] + f[:-1]) * widths
        return cls(
            bounds=np.concatenate((t[:-1], [np.nextafter(t[-1], np.inf)])),
            start=np.concatenate((t[:1], t)),
            value=np.concatenate((f[:1], f)),
            cumulative=np.concatenate(([0.0, 0.0], np.cumsum(areas))),
            half_slope=0.5 * slope,
            width=np.concatenate(([0.0], widths, [0.0])),
        )


@dataclass(frozen=True)
class PiecewiseLinear:
    """A function of time, linear between knots and constant outside them.

    The slopes and the integral up to every knot are computed once, on
    first use.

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
        if not (np.isfinite(t).all() and np.isfinite(f).all()):
            raise ValueError("profile knots and values must be finite")
        if (t[1:] <= t[:-1]).any():
            raise ValueError(f"profile knots must increase strictly, got {self.knots}")
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_f", f)

    @functools.cached_property
    def _slopes(self) -> FloatArray:
        """``(n + 1,)`` the slope on every piece (0 on the outer two)."""
        t, f = self._t, self._f
        return np.concatenate(([0.0], (f[1:] - f[:-1]) / (t[1:] - t[:-1]), [0.0]))

    @functools.cached_property
    def _pieces(self) -> _Pieces:
        """The closed-form coefficients on every piece."""
        return _Pieces.of(self._t, self._f, self._slopes)

    @functools.cached_property
    def _at_zero(self) -> float:
        """``F(0)``: ``integral`` is ``F(t) - F(0)`` (0 if the knots start at 0)."""
        if self._t[0] == 0.0:
            return 0.0
        return float(self._antiderivative(np.zeros(())))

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
        # Knot k opens piece k + 1, so a knot takes the slope on its right.
        return np.asarray(self._slopes[np.searchsorted(self._t, time, "right")])

    def integral(self, time: ArrayLike) -> FloatArray:
        """``int_0^time f(s) ds``, in closed form (exact for linear pieces)."""
        time = np.asarray(time, dtype=np.float64)
        return self._from_zero(self._antiderivative(time))

    def _piece_of(self, time: ArrayLike) -> NDArray[np.intp]:
        """The piece ``0..n`` of ``time`` for ``_integral_on``.

        Piece ``k`` runs from knot ``k - 1`` to knot ``k``: every knot but
        the last opens the piece after it; the last closes the piece before.
        """
        return np.searchsorted(self._pieces.bounds, time, side="right")

    def _integral_on(self, time: FloatArray, piece: NDArray[np.intp]) -> FloatArray:
        """``integral(time)`` given ``_piece_of(time)`` (broadcastable to ``time``).

        For finite times: where many share a few pieces (quadrature nodes),
        finding the pieces once for all of them saves the search.
        """
        return self._from_zero(self._antiderivative(time, piece))

    def _from_zero(self, antiderivative: FloatArray) -> FloatArray:
        """``F(t) - F(0)`` from ``F(t)``: nothing to subtract when ``F(0) = 0``."""
        return antiderivative - self._at_zero if self._at_zero else antiderivative

    def _antiderivative(
        self, s: FloatArray, piece: NDArray[np.intp] | None = None
    ) -> FloatArray:
        """An antiderivative ``F`` with ``F(knots[0]) = 0``.

        ``F(s) = F(a) + f(a) (s - a) + slope (s - a)^2 / 2`` from the anchor
        ``a`` of the piece of ``s`` (given for finite ``s``, or found).
        """
        pieces = self._pieces
        if piece is None:
            piece = self._piece_of(s)
            ds = s - pieces.start[piece]
            # The square clipped to the piece (a no-op for a finite s in it),
            # so an infinite s stays on the constant ends.
            inside = np.minimum(np.maximum(ds, 0.0), pieces.width[piece])
        else:
            ds = inside = s - pieces.start[piece]
        return (
            pieces.cumulative[piece]
            + pieces.value[piece] * ds
            + pieces.half_slope[piece] * inside**2
        )

    @property
    def knot_times(self) -> FloatArray:
        """The knots as an array."""
        return self._t


class LeaderRates(NamedTuple):
    """The leader's reference velocities at a set of times (each ``(T,)``)."""

    speed: FloatArray  # v
    accel: FloatArray  # dv/dt
    turn_rate: FloatArray  # omega
    turn_accel: FloatArray  # d omega / dt


class LeaderMotion(NamedTuple):
    """The leader's reference at a set of times (arrays of shape ``(T,)``)."""

    pose: FloatArray  # (T, 3)
    speed: FloatArray  # v
    accel: FloatArray  # dv/dt
    turn_rate: FloatArray  # omega
    turn_accel: FloatArray  # d omega / dt


def _sorted_unique(values: FloatArray) -> FloatArray:
    """``np.unique`` of a 1-D float array without NaN, in fewer steps."""
    ordered = np.sort(values)
    return ordered[np.concatenate(([True], ordered[1:] != ordered[:-1]))]


def _check_times(times: ArrayLike) -> FloatArray:
    """``times`` as a float array, or an error unless 1-D, finite and >= 0."""
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or (times < 0).any() or not np.isfinite(times).all():
        raise ValueError("times must be a 1-D array of finite values >= 0")
    return times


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
        times = _check_times(times)
        return LeaderMotion(self.pose(times), *self.rates(times))

    def rates(self, times: ArrayLike) -> LeaderRates:
        """The speed, turn rate and their derivatives at ``times >= 0``.

        All that the robots' reference velocities need: no position integral.
        """
        times = _check_times(times)
        return LeaderRates(
            speed=self.speed(times),
            accel=self.speed.slope(times),
            turn_rate=self.turn_rate(times),
            turn_accel=self.turn_rate.slope(times),
        )

    def pose(self, times: ArrayLike) -> FloatArray:
        """The reference pose ``(T, 3)`` at ``times >= 0`` (see ``evaluate``)."""
        times = _check_times(times)
        knots = np.concatenate((self.speed.knot_times, self.turn_rate.knot_times))
        top = times.max(initial=0.0)
        # Pieces of at most MAX_PIECE seconds keep the quadrature exact to
        # round-off however sparse the requested times are.
        grid = np.arange(0.0, top, MAX_PIECE)
        breaks = _sorted_unique(
            np.concatenate(([0.0], times, knots[(knots > 0) & (knots < top)], grid))
        )
        lo, hi = breaks[:-1], breaks[1:]
        half = 0.5 * (hi - lo)
        middle = lo + half
        # The nodes (8, P) node by node, the pieces along contiguous rows.
        nodes = middle + _GAUSS_NODES[:, None] * half
        # No knot is inside a piece: all its nodes share its middle's piece
        # of the turn-rate profile.
        turn_piece = self.turn_rate._piece_of(middle)
        speed = self.speed(nodes)
        heading = self.start[2] + self.turn_rate._integral_on(nodes, turn_piece)
        # The weighted sums piece by piece, (P, 8) @ (8,).
        dx = half * (np.ascontiguousarray((speed * np.cos(heading)).T) @ _GAUSS_WEIGHTS)
        dy = half * (np.ascontiguousarray((speed * np.sin(heading)).T) @ _GAUSS_WEIGHTS)
        at_times = np.searchsorted(breaks, times)
        pose = np.empty((times.size, 3))
        pose[:, 0] = self.start[0] + np.concatenate(([0.0], np.cumsum(dx)))[at_times]
        pose[:, 1] = self.start[1] + np.concatenate(([0.0], np.cumsum(dy)))[at_times]
        heading_at = self.turn_rate._integral_on(times, self.turn_rate._piece_of(times))
        pose[:, 2] = self.start[2] + heading_at  # = self.heading(times)
        return pose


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
    steps = zip(starts[:-1], starts[1:], strict=True)
    if not segments or starts[0] != 0.0 or any(b - a <= ramp for a, b in steps):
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
