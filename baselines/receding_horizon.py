"""The receding-horizon step of RH-LF: the paper's Fig. 4 procedure, vectorized.

At each control instant ``t_i`` (Fig. 4, steps 1-4):

1. measure the error ``q_e(t_i)`` (the observation);
2. for every candidate input sequence over the horizon ``[t_i, t_i + T]``,
   predict the error with (6) and price it with ``J`` (9): the terminal cost
   (12) plus the integral of the stage cost (13); keep the cheapest;
3. apply its first ``dt``; 4. repeat at ``t_i + dt``.

The candidates are the feedback law (14) with gains inside the feasible set
(16): ``k1 = m1 + q1 + q2 y_e^2 / x_e^2``, ``k2 = m2 + v_r sin(theta_e) /
theta_e``, ``k3 = m3 + q3`` for margins ``m > 0`` from a grid, each input
clipped to the limits (17). Every candidate thus satisfies the stability
condition (11) wherever it does not saturate (the paper's feasible,
suboptimal RH solution, section 3.3). The grid contains the paper's margins
``(0.1, 0.1, 0.1)`` (the gains (23)), so the chosen input never has a larger
predicted ``J`` than the feedback law's own.

The prediction holds ``v_r, omega_r`` at their observed values (a policy sees
the observation only) and integrates (6) exactly under a zero-order hold: over
one ``dt`` both the robot and its desired pose move along circular arcs, and
the new error is the desired pose seen from the robot's new body frame. All
candidates and all robots roll out at once, a fixed handful of numpy calls per
prediction step.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_env.control import BRANCH_GUARD, BRANCH_RHLF, BRANCH_SWITCH, RHLFGains
from formation_env.unicycle import FloatArray

PAPER_MARGINS = (0.1, 0.1, 0.1)
"""The margins of the gains (23) over the bounds (16)."""


@dataclass(frozen=True)
class RecedingHorizonConfig:
    """Parameters of the receding-horizon search.

    Attributes:
        horizon: The prediction horizon ``T`` of (9) in s.
        dt: The control period (the paper's delta) in s: the prediction step
            and the time each chosen input is held.
        k1_margins: Margins ``m1`` of ``k1`` over its bound (16).
        k2_margins: Margins ``m2`` of ``k2`` over its bound (16).
        k3_margins: Margins ``m3`` of ``k3`` over its bound (16).

    The candidates are every combination of the three margin grids, plus the
    paper's ``(0.1, 0.1, 0.1)`` if the grids miss it. The defaults (27
    candidates over 3 s in steps of 0.1 s, about 2 ms per control step of a
    3-robot formation) were picked on ``paper`` and ``random`` seeds 0-5:
    longer horizons or finer grids change ``J`` by a few percent.
    """

    horizon: float = 3.0
    dt: float = 0.1
    k1_margins: tuple[float, ...] = (0.1, 0.7, 5.0)
    k2_margins: tuple[float, ...] = (0.1, 0.7, 5.0)
    k3_margins: tuple[float, ...] = (0.1, 0.7, 5.0)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be > 0 s, got {self.dt}")
        if not (np.isfinite(self.horizon) and self.horizon >= self.dt):
            raise ValueError(
                f"horizon T must be at least one step dt = {self.dt} s, "
                f"got {self.horizon}"
            )
        for name in ("k1_margins", "k2_margins", "k3_margins"):
            values = getattr(self, name)
            if not values or not all(np.isfinite(m) and m > 0 for m in values):
                raise ValueError(
                    f"{name} must be margins > 0 over the bounds (16), got {values}"
                )

    @property
    def steps(self) -> int:
        """Prediction steps in the horizon: ``round(T / dt)``."""
        return max(1, round(self.horizon / self.dt))

    @cached_property
    def candidates(self) -> FloatArray:
        """``(C, 3)`` the candidates' margins; row 0 is the paper's (23)."""
        grid = np.stack(
            np.meshgrid(
                self.k1_margins, self.k2_margins, self.k3_margins, indexing="ij"
            ),
            axis=-1,
        ).reshape(-1, 3)
        paper = np.array(PAPER_MARGINS)
        rest = grid[~np.all(np.isclose(grid, paper), axis=-1)]
        out = np.concatenate((paper[None], rest))
        out.flags.writeable = False
        return out


class Plan(NamedTuple):
    """The receding-horizon choice for each robot."""

    action: FloatArray  # (N, 2) the first input of the cheapest candidate
    margins: FloatArray  # (N, 3) its margins (m1, m2, m3)
    cost: FloatArray  # (N,) its predicted J (9)
    feedback_cost: FloatArray  # (N,) the predicted J of the gains (23)
    branch: NDArray[np.int8]  # (N,) the law's branch at the first input
    saturated: NDArray[np.bool_]  # (N,) the first input was clipped to (17)
    gains: FloatArray  # (N, 3) k1, k2, k3 of the first input


class LawOutput(NamedTuple):
    """The law (14) on error components: inputs, gains and branch masks."""

    v: FloatArray  # clipped to (17)
    omega: FloatArray  # clipped to (17)
    saturated: NDArray[np.bool_]  # the unclipped input left (17)
    gains: tuple[FloatArray, FloatArray, FloatArray]  # k1, k2, k3
    switch: NDArray[np.bool_]  # the switch of section 3.2 ran


def feedback_law(
    error: tuple[FloatArray, FloatArray, FloatArray],
    v_r: FloatArray,
    omega_r: FloatArray,
    margins: FloatArray,
    gains: RHLFGains,
) -> LawOutput:
    """The law (14) with margins ``(..., 3)`` over (16), on error components.

    The same law as ``formation_env.control.rhlf_feedback`` (the switch of
    section 3.2, ``k1`` capped at ``k1_max``, inputs clipped to (17)), with
    one margin per gain, broadcast, so that all candidates run at once:
    ``k1 = m1 + q1 + q2 y_e^2 / x_e^2``, ``k2 = m2 + v_r sin(theta_e) /
    theta_e``, ``k3 = m3 + q3``.
    """
    x_e, y_e, theta_e = error
    q, lim = gains.weights, gains.limits
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratio = np.where(x_e != 0.0, (y_e / x_e) ** 2, np.inf)
        sin_ratio = np.where(theta_e == 0.0, 1.0, np.sin(theta_e) / theta_e)
    k1 = np.minimum(margins[..., 0] + q.q1 + q.q2 * ratio, gains.k1_max)
    k2 = margins[..., 1] + v_r * sin_ratio
    k3 = margins[..., 2] + q.q3
    omega_raw = omega_r + k2 * y_e + k3 * theta_e
    omega = np.minimum(np.maximum(omega_raw, lim.omega_min), lim.omega_max)
    switch = (np.abs(x_e) <= gains.x_eps) & (np.abs(y_e) >= gains.y_eps)
    v_raw = v_r * np.cos(theta_e) + np.where(switch, y_e * omega, k1 * x_e)
    v = np.minimum(np.maximum(v_raw, lim.v_min), lim.v_max)
    saturated = (v != v_raw) | (omega != omega_raw)
    return LawOutput(v, omega, saturated, (k1, k2, k3), switch)


def arc(v: ArrayLike, omega: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    """The arc of a unicycle (1) under constant inputs for ``dt``.

    Returns:
        The chord ``c = v dt sin(h) / h`` and the half turn ``h = omega dt / 2``:
        the unicycle moves by ``c`` along its heading plus ``h`` and turns by
        ``2 h``.
    """
    half = 0.5 * dt * np.asarray(omega, dtype=np.float64)
    return dt * np.asarray(v, dtype=np.float64) * np.sinc(half / np.pi), half


def error_step(
    error: tuple[FloatArray, FloatArray, FloatArray],
    robot: tuple[FloatArray, FloatArray],
    reference: tuple[FloatArray, FloatArray],
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The error (6) after ``dt`` under constant inputs: the exact ZOH solution.

    In the robot's body frame the robot moves along its ``arc`` to
    ``c (cos h, sin h)`` and turns by ``2 h``; its desired pose moves from
    ``(x_e, y_e, theta_e)`` along the arc of ``v_r, omega_r``. The new error
    is the difference seen from the robot's new heading, and ``theta_e``
    gains ``(omega_r - omega) dt``.

    Args:
        error: ``(x_e, y_e, theta_e)``, broadcastable arrays.
        robot: ``arc(v, omega, dt)`` of the robot's inputs.
        reference: ``arc(v_r, omega_r, dt)`` of the reference velocities.
        dt: The step in s.
    """
    x_e, y_e, theta_e = error
    chord, half = robot
    chord_r, half_r = reference
    dx = x_e + chord_r * np.cos(theta_e + half_r) - chord * np.cos(half)
    dy = y_e + chord_r * np.sin(theta_e + half_r) - chord * np.sin(half)
    turn = 2.0 * half
    cos_t, sin_t = np.cos(turn), np.sin(turn)
    theta = theta_e + 2.0 * (half_r - half)
    return (
        cos_t * dx + sin_t * dy,
        -sin_t * dx + cos_t * dy,
        np.mod(theta + np.pi, 2.0 * np.pi) - np.pi,
    )


def plan(
    observation: ArrayLike, gains: RHLFGains, config: RecedingHorizonConfig
) -> Plan:
    """Choose each robot's input by the receding-horizon search (Fig. 4).

    Every candidate's closed loop is predicted over ``T`` with (6) and priced
    with ``J = g(e(t + T)) + sum_k L(e(t_k)) dt``, eqs. (9), (12), (13) (the
    integral as the env's reward sums it: ``L`` after each step).

    Args:
        observation: ``(N, 5)`` observations ``(x_e, y_e, theta_e, v_r, omega_r)``.
        gains: The law's weights, switch, guard and limits.
        config: Horizon, step and the margin grids.

    Returns:
        The cheapest candidate's first input and diagnostics, per robot.
    """
    obs = np.asarray(observation, dtype=np.float64)
    margins = config.candidates[:, None, :]  # (C, 1, 3)
    v_r, omega_r = obs[:, 3], obs[:, 4]  # (N,)
    q = gains.weights
    dt = config.dt
    reference = arc(v_r, omega_r, dt)  # the desired pose's motion, held over T
    now = (obs[:, 0], obs[:, 1], obs[:, 2])
    error = now
    cost = np.zeros((margins.shape[0], obs.shape[0]))  # (C, N)
    for _ in range(config.steps):
        law = feedback_law(error, v_r, omega_r, margins, gains)
        error = error_step(error, arc(law.v, law.omega, dt), reference, dt)
        # stage cost (13), summed on the error after each step
        cost += dt * (q.q1 * error[0] ** 2 + q.q2 * error[1] ** 2)
        cost += (dt * q.q3) * error[2] ** 2
    cost += 0.5 * (error[0] ** 2 + error[1] ** 2 + error[2] ** 2)  # terminal (12)
    best = np.argmin(cost, axis=0)  # (N,); ties go to row 0, the gains (23)
    robots = np.arange(obs.shape[0])
    chosen = margins[best, 0]  # (N, 3)
    law = feedback_law(now, v_r, omega_r, chosen, gains)
    k1 = law.gains[0]
    guard = ~law.switch & (k1 >= gains.k1_max)
    branch = np.where(
        law.switch, BRANCH_SWITCH, np.where(guard, BRANCH_GUARD, BRANCH_RHLF)
    )
    return Plan(
        action=np.stack((law.v, law.omega), axis=-1),
        margins=chosen,
        cost=cost[best, robots],
        feedback_cost=cost[0],
        branch=branch.astype(np.int8),
        saturated=law.saturated,
        gains=np.stack(law.gains, axis=-1),
    )
