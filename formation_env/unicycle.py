"""Unicycle kinematics, eq. (1), integrated exactly under a zero-order hold.

Poses have shape ``(..., 3)`` as ``(x, y, theta)``; actions ``(..., 2)`` as
``(v, omega)``. Every function broadcasts over leading dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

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


def sin_ratio(angle: FloatArray) -> FloatArray:
    """``sin(a) / a``, 1 at ``a = 0``: ``np.sinc(a / pi)`` in fewer numpy calls."""
    # sin(a) / a is even: take |a|, and 1e-20 for |a| < 1e-20 (where it is 1).
    safe = np.maximum(np.abs(angle), 1e-20)
    ratio = np.sin(safe)
    ratio /= safe
    return ratio


def unicycle_step(
    pose: ArrayLike, action: ArrayLike, dt: float, out: FloatArray | None = None
) -> FloatArray:
    """Advance unicycles by ``dt`` under constant inputs: exact solution of eq. (1).

    With ``h = omega dt / 2`` the robot moves along a circular arc whose chord
    has length ``v dt sin(h) / h`` and direction ``theta + h``; ``sin(h) / h``
    is evaluated as ``sin(|h|) / |h|`` with ``|h|`` at least 1e-20 (where it
    is 1 to the last bit), so the straight-line limit ``omega -> 0`` is exact
    and smooth, with no branch.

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
    if out is None:
        out = np.empty(np.broadcast(pose[..., 0], action[..., 0]).shape + (3,))
    half_turn = action[..., 1] * (0.5 * dt)
    chord = sin_ratio(half_turn)
    chord *= action[..., 0]
    chord *= dt
    mid_heading = pose[..., 2] + half_turn
    step = np.cos(mid_heading)
    step *= chord
    np.add(pose[..., 0], step, out=out[..., 0])
    step = np.sin(mid_heading)
    step *= chord
    np.add(pose[..., 1], step, out=out[..., 1])
    heading = out[..., 2]
    np.add(mid_heading, half_turn, out=heading)
    wrap_angle(heading, out=heading)
    return out
