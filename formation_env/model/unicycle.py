"""Unicycle kinematics, eq. (1), integrated exactly under a zero-order hold.

Poses have shape ``(..., 3)`` as ``(x, y, theta)``; actions ``(..., 2)`` as
``(v, omega)``. The array functions broadcast over leading dimensions. The
exact step itself is one compiled function of scalars, ``step_row``;
``unicycle_step`` runs it over arrays, and compiled callers (the
simulator's kernels, the receding-horizon search of ``baselines``) call it
directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..compiled import compiled

FloatArray = NDArray[np.float64]


TWO_PI = 2.0 * np.pi


BELOW_PI = float(np.nextafter(np.pi, 0.0))
"""The largest float below pi: the top of the wrapped range ``[-pi, pi)``."""


def wrap_angle(angle: ArrayLike, out: FloatArray | None = None) -> FloatArray:
    """Wrap angles to ``[-pi, pi)``.

    Just below ``-pi`` the sum ``angle + pi`` rounds so that the remainder is
    ``2 pi``: such angles come out as the float just below ``pi`` (which is
    what they are, to round-off). With ``out`` and at least
    ``FLOOR_WRAP_SIZE`` angles, ``angle - 2 pi floor((angle + pi) / 2 pi)``
    (clamped to the range) replaces ``np.mod``, which is ten times slower
    there; the two agree to round-off.

    Args:
        angle: Angles in rad, any shape.
        out: Optional float64 array to write the result to (may be ``angle``).
    """
    if out is None:
        wrapped = np.mod(np.asarray(angle, dtype=np.float64) + np.pi, TWO_PI) - np.pi
        return np.minimum(wrapped, BELOW_PI)
    if out.size >= FLOOR_WRAP_SIZE:
        turns = np.add(angle, np.pi)
        turns *= 1.0 / TWO_PI
        np.floor(turns, out=turns)
        turns *= TWO_PI
        np.subtract(angle, turns, out=out)
        np.maximum(out, -np.pi, out=out)
    else:
        np.add(angle, np.pi, out=out)
        np.mod(out, TWO_PI, out=out)
        np.subtract(out, np.pi, out=out)
    return np.minimum(out, BELOW_PI, out=out)


FLOOR_WRAP_SIZE = 256
"""From this many angles on, ``wrap_angle(..., out=)`` uses ``floor``, not ``mod``."""


def wrap_float(angle: float) -> float:
    """One Python float wrapped to ``[-pi, pi)``: ``wrap_angle``'s number, to the bit.

    Python's float ``%`` is numpy's ``mod`` (``fmod``, then the divisor's
    sign); for the few angles of one formation it costs a third of
    ``wrap_angle``'s array calls (the auto-resets of a batched env draw
    thousands of formations a step).
    """
    return min((angle + math.pi) % TWO_PI - math.pi, BELOW_PI)


@dataclass(frozen=True)
class InputLimits:
    """Velocity input limits, eq. (22) (the set U of eq. (17)).

    Attributes:
        v_min: Lowest linear velocity in m/s (the paper's ``-v_min``).
        v_max: Highest linear velocity in m/s.
        omega_min: Lowest angular velocity in rad/s.
        omega_max: Highest angular velocity in rad/s.
    """

    v_min: float = -0.5
    v_max: float = 0.6
    omega_min: float = -0.5
    omega_max: float = 0.5

    def __post_init__(self) -> None:
        values = (self.v_min, self.v_max, self.omega_min, self.omega_max)
        if not all(np.isfinite(values)):
            raise ValueError(f"input limits must be finite, got {values}")
        if not (self.v_min < self.v_max and self.omega_min < self.omega_max):
            raise ValueError(
                "input limits need v_min < v_max and omega_min < omega_max, got "
                f"v in [{self.v_min}, {self.v_max}], "
                f"omega in [{self.omega_min}, {self.omega_max}]"
            )

    @property
    def low(self) -> FloatArray:
        """Lower bounds ``[v_min, omega_min]``."""
        return np.array([self.v_min, self.omega_min])

    @property
    def high(self) -> FloatArray:
        """Upper bounds ``[v_max, omega_max]``."""
        return np.array([self.v_max, self.omega_max])


PAPER_LIMITS = InputLimits()
"""The limits (22) of the paper's simulation."""


def clip_action(action: ArrayLike, limits: InputLimits = PAPER_LIMITS) -> FloatArray:
    """Clip ``(..., 2)`` actions ``(v, omega)`` to the input limits (22)."""
    return np.clip(np.asarray(action, dtype=np.float64), limits.low, limits.high)


def unicycle_derivative(pose: ArrayLike, action: ArrayLike) -> FloatArray:
    """Right-hand side of the unicycle kinematics, eq. (1).

    Args:
        pose: ``(..., 3)`` poses ``(x, y, theta)``.
        action: ``(..., 2)`` inputs ``(v, omega)``.

    Returns:
        ``(..., 3)`` time derivatives ``(v cos theta, v sin theta, omega)``.
    """
    pose = np.asarray(pose, dtype=np.float64)
    action = np.asarray(action, dtype=np.float64)
    v, omega = action[..., 0], action[..., 1]
    theta = pose[..., 2]
    return np.stack(
        np.broadcast_arrays(v * np.cos(theta), v * np.sin(theta), omega), -1
    )


@compiled(inline="always")
def wrap_row(angle: float) -> float:
    """One angle wrapped to ``[-pi, pi)``: ``wrap_angle`` below 256 angles, compiled.

    ``(angle + pi) mod 2 pi - pi``, capped at the float below ``pi`` (see
    ``wrap_angle``). Where ``angle + pi`` is already in ``[0, 2 pi)`` the
    ``mod`` is that number itself (``fmod`` is exact), so it is skipped: the
    same bits, without a ``fmod`` call for the angles of a step.
    """
    shifted = angle + math.pi
    if 0.0 <= shifted < TWO_PI:
        return min(shifted - math.pi, BELOW_PI)
    return min(shifted % TWO_PI - math.pi, BELOW_PI)


SMALL_TURN = 0.0625
"""Up to this half turn ``|h|`` (rad) ``half_turn_sincos`` sums Taylor series:
``|omega| <= 1.25`` rad/s at the paper's ``dt`` = 0.1 s (its limits (22) say
0.5)."""


@compiled(inline="always")
def half_turn_sincos(half_turn: float) -> tuple[float, float, float]:
    """``sin(h)``, ``cos(h)`` and ``sin(h) / h`` of the half turn of a step.

    For ``|h| <= SMALL_TURN`` the Taylor series of ``sin(h) / h`` (to
    ``h^8 / 9!``) and ``cos(h)`` (to ``h^10 / 10!``) in ``z = h^2`` by
    Horner's rule: the first term left out is below ``2.5e-20`` relative,
    and the sum is within an ulp of libm's (``tests/test_unicycle.py``
    holds both to a 50-digit sum), at the cost of a few multiply-adds,
    where a step's two ``sincos`` calls were most of its time. Above it,
    libm's ``sin`` and ``cos``, and ``sin(h) / h`` (``sin_ratio``'s number).
    At ``h = 0``: ``0, 1, 1``.
    """
    if abs(half_turn) <= SMALL_TURN:
        z = half_turn * half_turn
        ratio = z * (1.0 / 362880.0)
        ratio += -1.0 / 5040.0
        ratio *= z
        ratio += 1.0 / 120.0
        ratio *= z
        ratio += -1.0 / 6.0
        ratio *= z
        ratio += 1.0
        cos_h = z * (-1.0 / 3628800.0)
        cos_h += 1.0 / 40320.0
        cos_h *= z
        cos_h += -1.0 / 720.0
        cos_h *= z
        cos_h += 1.0 / 24.0
        cos_h *= z
        cos_h += -0.5
        cos_h *= z
        cos_h += 1.0
        return half_turn * ratio, cos_h, ratio
    sin_h = math.sin(half_turn)
    return sin_h, math.cos(half_turn), sin_h / half_turn


@compiled(inline="always")
def sin_ratio(angle: float) -> float:
    """``sin(a) / a``, 1 at ``a = 0``, for one angle (compiled).

    Evaluated as ``sin(|a|) / |a|`` with ``|a|`` at least 1e-20, where it is
    1 to the last bit: no branch, and smooth through 0. The gain ``k2`` of
    (23) (``formation_env.model.control.margin_law_row``) is this number, and
    so is the chord's ratio of the exact step above ``SMALL_TURN``
    (``half_turn_sincos``).
    """
    safe = max(abs(angle), 1e-20)
    return math.sin(safe) / safe


@compiled
def step_row(
    x: float, y: float, theta: float, v: float, omega: float, dt: float
) -> tuple[float, float, float]:
    """The exact zero-order-hold step of eq. (1) for one unicycle (compiled).

    With the half turn ``h = omega dt / 2`` the unicycle moves along a
    circular arc whose chord has length ``c = v dt sin(h) / h`` and direction
    ``theta + h``, and turns by ``2 h``: ``x + c cos(theta + h)``, ``y + c
    sin(theta + h)``, ``theta + 2 h`` wrapped to ``[-pi, pi)``. The straight
    line ``omega -> 0`` is the exact, smooth limit (``sin_ratio``).

    This is the one exact step: ``unicycle_step``, the simulator's kernels and
    the receding-horizon prediction (``formation_env.baselines.receding_horizon``) call
    it (``step_heading_row`` with ``cos(theta)``, ``sin(theta)``).

    Args:
        x: Position in m.
        y: Position in m.
        theta: Heading in rad.
        v: Linear velocity in m/s, held for ``dt``.
        omega: Angular velocity in rad/s, held for ``dt``.
        dt: The control period (the paper's delta) in s.

    Returns:
        ``(x, y, theta)`` after ``dt``.
    """
    x, y, theta, _, _ = step_heading_row(
        x, y, theta, math.cos(theta), math.sin(theta), v, omega, dt
    )
    return x, y, theta


@compiled(inline="always")
def step_heading_row(
    x: float,
    y: float,
    theta: float,
    cos_theta: float,
    sin_theta: float,
    v: float,
    omega: float,
    dt: float,
) -> tuple[float, float, float, float, float]:
    """``step_row`` from the heading's cosine and sine, and theirs after the step.

    The arc of eq. (1) by the angle-addition formulas: with ``h = omega dt /
    2``, ``(cos, sin)(theta + h)`` is ``(cos, sin)(theta)`` turned by ``h``
    and ``(cos, sin)(theta + 2 h)`` that turned by ``h`` again, so a step
    costs the cosine and sine of ``h`` (``half_turn_sincos``: a few
    multiply-adds for the turns of the limits (22)) and those of ``theta``
    that the caller has (the simulator reuses the new ones for the tracking
    errors (5)). The chord's ratio ``sin(h) / h`` is 1 at ``h = 0``.

    Returns:
        ``(x, y, theta, cos(theta), sin(theta))`` after ``dt``, ``theta``
        wrapped to ``[-pi, pi)``.
    """
    half_turn = omega * (0.5 * dt)
    sin_h, cos_h, chord = half_turn_sincos(half_turn)
    chord *= v
    chord *= dt
    cos_mid = cos_theta * cos_h - sin_theta * sin_h
    sin_mid = sin_theta * cos_h + cos_theta * sin_h
    return (
        x + cos_mid * chord,
        y + sin_mid * chord,
        wrap_row(theta + half_turn + half_turn),
        cos_mid * cos_h - sin_mid * sin_h,
        sin_mid * cos_h + cos_mid * sin_h,
    )


@compiled
def _step_rows(
    pose: FloatArray, action: FloatArray, dt: float, out: FloatArray
) -> None:
    """``step_row`` on ``(M, 3)`` poses and ``(M, 2)`` actions, into ``out``."""
    for r in range(pose.shape[0]):
        out[r, 0], out[r, 1], out[r, 2] = step_row(
            pose[r, 0], pose[r, 1], pose[r, 2], action[r, 0], action[r, 1], dt
        )


def unicycle_step(
    pose: ArrayLike, action: ArrayLike, dt: float, out: FloatArray | None = None
) -> FloatArray:
    """Advance unicycles by ``dt`` under constant inputs: exact solution of eq. (1).

    ``step_row`` on every pose of the broadcast: the chord ``v dt sin(h) / h``
    along ``theta + h`` with ``h = omega dt / 2``, then ``theta + 2 h``
    wrapped to ``[-pi, pi)``.

    Args:
        pose: ``(..., 3)`` poses ``(x, y, theta)``.
        action: ``(..., 2)`` inputs ``(v, omega)``, held for ``dt``.
        dt: The control period (the paper's delta) in seconds.
        out: Optional float64 array of the broadcast shape ``(..., 3)`` to
            write the result to; it may be ``pose`` itself.

    Returns:
        ``(..., 3)`` poses after ``dt``, heading wrapped to ``[-pi, pi)``.
    """
    pose = np.asarray(pose, dtype=np.float64)
    action = np.asarray(action, dtype=np.float64)
    lead = np.broadcast_shapes(pose.shape[:-1], action.shape[:-1])
    rows = np.broadcast_to(pose, lead + (3,)).reshape(-1, 3)
    inputs = np.broadcast_to(action, lead + (2,)).reshape(-1, 2)
    stepped = np.empty((rows.shape[0], 3))
    _step_rows(rows, inputs, float(dt), stepped)
    if out is None:
        return stepped.reshape(lead + (3,))
    out[...] = stepped.reshape(lead + (3,))
    return out
