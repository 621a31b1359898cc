"""Kanayama tracking error, its dynamics and the paper's costs.

Errors have shape ``(..., 3)`` as ``(x_e, y_e, theta_e)``: the desired pose
seen from the robot's body frame, eq. (5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .unicycle import FloatArray, wrap_angle


def kanayama_error(
    pose: ArrayLike,
    desired: ArrayLike,
    *,
    out: FloatArray | None = None,
) -> FloatArray:
    """Tracking error of eq. (5): ``e = R(theta)^T (p_d - p)``, heading wrapped.

    Args:
        pose: ``(..., 3)`` actual poses ``(x, y, theta)``.
        desired: ``(..., 3)`` desired poses ``(x_d, y_d, theta_d)``.
        out: Optional float64 array of the broadcast shape ``(..., 3)``.

    Returns:
        ``(..., 3)`` errors ``(x_e, y_e, theta_e)`` with
        ``x_e = cos(th) dx + sin(th) dy``, ``y_e = -sin(th) dx + cos(th) dy``,
        ``theta_e = wrap(theta_d - theta)``.
    """
    pose = np.asarray(pose, dtype=np.float64)
    diff = np.subtract(desired, pose, dtype=np.float64)
    cos_t, sin_t = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    if out is None:
        out = np.empty(diff.shape)
    dx, dy = diff[..., 0], diff[..., 1]
    x_e, y_e = out[..., 0], out[..., 1]
    np.multiply(cos_t, dx, out=x_e)
    x_e += np.multiply(sin_t, dy)
    np.multiply(cos_t, dy, out=y_e)
    y_e -= np.multiply(sin_t, dx)
    wrap_angle(diff[..., 2], out=out[..., 2])
    return out


def error_dynamics(
    error: ArrayLike, v_r: ArrayLike, omega_r: ArrayLike, action: ArrayLike
) -> FloatArray:
    """Time derivative of the tracking error, eq. (6).

    ``x_e' = v_r cos(theta_e) - v + y_e omega``,
    ``y_e' = v_r sin(theta_e) - x_e omega``, ``theta_e' = omega_r - omega``.

    Args:
        error: ``(..., 3)`` errors ``(x_e, y_e, theta_e)``.
        v_r: ``(...)`` reference linear velocities.
        omega_r: ``(...)`` reference angular velocities.
        action: ``(..., 2)`` applied inputs ``(v, omega)``.

    Returns:
        ``(..., 3)`` error derivatives.
    """
    error = np.asarray(error, dtype=np.float64)
    action = np.asarray(action, dtype=np.float64)
    x_e, y_e, theta_e = error[..., 0], error[..., 1], error[..., 2]
    v, omega = action[..., 0], action[..., 1]
    return np.stack(
        np.broadcast_arrays(
            v_r * np.cos(theta_e) - v + y_e * omega,
            v_r * np.sin(theta_e) - x_e * omega,
            omega_r - omega,
        ),
        axis=-1,
    )


@dataclass(frozen=True)
class CostWeights:
    """Diagonal of the state weight Q of the stage cost, eq. (13).

    The defaults are the paper's (section 4): ``q1 = q2 = 0.1``, ``q3 = 0.05``.
    """

    q1: float = 0.1
    q2: float = 0.1
    q3: float = 0.05

    def __post_init__(self) -> None:
        values = (self.q1, self.q2, self.q3)
        if not all(np.isfinite(values)) or min(values) < 0:
            raise ValueError(
                "weights must be three finite numbers (q1, q2, q3) >= 0 of the cost "
                f"(13), got {values}"
            )

    def as_array(self) -> FloatArray:
        """The weights as an array ``[q1, q2, q3]``."""
        return np.array([self.q1, self.q2, self.q3])


PAPER_WEIGHTS = CostWeights()
"""The paper's weights of the stage cost (13): ``q = (0.1, 0.1, 0.05)``."""


def stage_cost(
    error: ArrayLike,
    weights: CostWeights = PAPER_WEIGHTS,
    out: FloatArray | None = None,
) -> FloatArray:
    """Stage cost of eq. (13): ``L = q1 x_e^2 + q2 y_e^2 + q3 theta_e^2``."""
    error = np.asarray(error, dtype=np.float64)
    q = _WEIGHT_ARRAYS.get(weights)
    if q is None:
        q = _WEIGHT_ARRAYS.setdefault(weights, weights.as_array())
    return np.asarray(np.matmul(np.square(error), q, out=out))


_WEIGHT_ARRAYS: dict[CostWeights, FloatArray] = {}
"""``weights.as_array()`` per (frozen, hashable) ``CostWeights``, made once."""


def terminal_cost(error: ArrayLike) -> FloatArray:
    """Terminal penalty of eq. (12): ``g = (x_e^2 + y_e^2 + theta_e^2) / 2``."""
    error = np.asarray(error, dtype=np.float64)
    return np.asarray(0.5 * np.sum(np.square(error), axis=-1))
