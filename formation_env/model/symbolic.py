"""CasADi expressions of the model: the exact step (1), the error (5), the costs.

The same formulas as ``formation_env.model.unicycle.step_row``,
``formation_env.model.tracking.kanayama_error`` and ``stage_cost``, written as
CasADi ``SX`` functions so that IPOPT gets exact first and second
derivatives. ``formation_env.baselines.nmpc`` predicts with them and
``formation_env.evaluation.optimum`` optimizes whole episodes with them.

CasADi is the optional ``mpc`` extra, imported when a function here is first
called (``require_casadi``).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from ..extras import install_hint


def require_casadi() -> Any:
    """The ``casadi`` module, or an ``ImportError`` naming the extra to install."""
    try:
        import casadi
    except ImportError as error:
        raise ImportError(
            "NMPC and the episode optimum need CasADi (with IPOPT), the mpc "
            f"extra: {install_hint('mpc')}"
        ) from error
    return casadi


def chord_ratio(half_turn: Any) -> Any:
    """``sin(h) / h`` as its Taylor polynomial to ``h^8``, smooth through 0.

    ``step_row`` evaluates ``sin(h) / h`` by the same series to ``h^8 / 9!``
    up to ``|h| = SMALL_TURN`` and as libm's ``sin(h) / h`` above
    (``unicycle.half_turn_sincos``); here the polynomial avoids the
    removable singularity, which a symbolic derivative cannot. With ``|h| =
    |omega| dt / 2 <= 0.25`` (``|omega| <= 0.5`` rad/s and ``dt <= 1`` s)
    the omitted term ``h^10 / 11!`` is below 3e-14.
    """
    h2 = half_turn * half_turn
    return 1 - h2 / 6 * (1 - h2 / 20 * (1 - h2 / 42 * (1 - h2 / 72)))


def exact_step(pose: Any, action: Any, dt: Any) -> Any:
    """The exact zero-order-hold step of eq. (1) on CasADi ``(3,)`` poses.

    As ``step_row``: with ``h = omega dt / 2`` the chord ``v dt sin(h) / h``
    along ``theta + h``, then the heading ``theta + 2 h``, here *not* wrapped
    (a smooth heading for the optimizer; the costs wrap the heading error).
    """
    ca = require_casadi()
    half_turn = action[1] * dt / 2
    chord = action[0] * dt * chord_ratio(half_turn)
    mid = pose[2] + half_turn
    return ca.vertcat(
        pose[0] + ca.cos(mid) * chord,
        pose[1] + ca.sin(mid) * chord,
        pose[2] + 2 * half_turn,
    )


def wrapped(angle: Any) -> Any:
    """``angle`` wrapped to ``(-pi, pi]`` as ``atan2(sin, cos)``: smooth off ``pi``."""
    ca = require_casadi()
    return ca.atan2(ca.sin(angle), ca.cos(angle))


def tracking_error(pose: Any, desired: Any) -> Any:
    """The Kanayama error (5) ``R(theta)^T (p_d - p)``, ``wrap(theta_d - theta)``."""
    ca = require_casadi()
    dx = desired[0] - pose[0]
    dy = desired[1] - pose[1]
    cos_t, sin_t = ca.cos(pose[2]), ca.sin(pose[2])
    return ca.vertcat(
        cos_t * dx + sin_t * dy, cos_t * dy - sin_t * dx, wrapped(desired[2] - pose[2])
    )


def stage_cost(error: Any, weights: tuple[float, float, float]) -> Any:
    """The stage cost (13) ``q1 x_e^2 + q2 y_e^2 + q3 theta_e^2``."""
    q1, q2, q3 = weights
    return q1 * error[0] ** 2 + q2 * error[1] ** 2 + q3 * error[2] ** 2


def terminal_cost(error: Any) -> Any:
    """The terminal penalty (12) ``(x_e^2 + y_e^2 + theta_e^2) / 2``."""
    return (error[0] ** 2 + error[1] ** 2 + error[2] ** 2) / 2


@lru_cache(maxsize=8)
def step_function(dt: float) -> Any:
    """``F(pose (3), action (2)) -> pose (3)``: ``exact_step`` as a CasADi Function."""
    ca = require_casadi()
    pose, action = ca.SX.sym("pose", 3), ca.SX.sym("action", 2)
    return ca.Function("exact_step", [pose, action], [exact_step(pose, action, dt)])


@lru_cache(maxsize=8)
def cost_function(weights: tuple[float, float, float]) -> Any:
    """``L(pose (3), desired (3)) -> (13)`` of the error (5), a CasADi Function."""
    ca = require_casadi()
    pose, desired = ca.SX.sym("pose", 3), ca.SX.sym("desired", 3)
    cost = stage_cost(tracking_error(pose, desired), weights)
    return ca.Function("stage_cost", [pose, desired], [cost])
