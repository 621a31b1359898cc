"""Unicycle kinematics, eq. (1), integrated exactly under a zero-order hold.

Poses have shape ``(..., 3)`` as ``(x, y, theta)``; actions ``(..., 2)`` as
``(v, omega)``. Every function broadcasts over leading dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles to ``[-pi, pi)``."""
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    # Just below -pi, the sum rounds so that mod returns 2 pi: map pi to -pi.
    return np.where(wrapped >= np.pi, -np.pi, wrapped)[()]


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


def unicycle_step(pose: ArrayLike, action: ArrayLike, dt: float) -> FloatArray:
    """Advance unicycles by ``dt`` under constant inputs: exact solution of eq. (1).

    With ``h = omega dt / 2`` the robot moves along a circular arc whose chord
    has length ``v dt sin(h) / h`` and direction ``theta + h``; ``sin(h) / h``
    is evaluated with ``np.sinc``, so the straight-line limit ``omega -> 0`` is
    exact and smooth, with no branch.

    Args:
        pose: ``(..., 3)`` poses ``(x, y, theta)``.
        action: ``(..., 2)`` inputs ``(v, omega)``, held for ``dt``.
        dt: The control period (the paper's delta) in seconds.

    Returns:
        ``(..., 3)`` poses after ``dt``, heading wrapped to ``[-pi, pi)``.
    """
    pose = np.asarray(pose, dtype=np.float64)
    action = np.asarray(action, dtype=np.float64)
    half_turn = 0.5 * dt * action[..., 1]
    chord = dt * action[..., 0] * np.sinc(half_turn / np.pi)
    mid_heading = pose[..., 2] + half_turn
    return np.stack(
        np.broadcast_arrays(
            pose[..., 0] + chord * np.cos(mid_heading),
            pose[..., 1] + chord * np.sin(mid_heading),
            wrap_angle(mid_heading + half_turn),
        ),
        axis=-1,
    )
