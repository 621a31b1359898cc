"""The receding-horizon step of RH-LF: the paper's Fig. 4 procedure, compiled.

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
the new error is the desired pose seen from the robot's new body frame
(``error_step``). The search is one compiled loop over robots, candidates
and prediction steps that calls the one law,
``formation_env.model.control.margin_law_row`` (also the env's and the feedback
mode's), and the one exact step, ``formation_env.model.unicycle.step_row`` (also
the simulator's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_env.compiled import compiled
from formation_env.model.control import (
    BRANCH_GUARD,
    BRANCH_RHLF,
    BRANCH_SWITCH,
    RHLFGains,
    law_parameters,
    margin_law_row,
)
from formation_env.model.unicycle import FloatArray, step_row, wrap_row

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
    candidates over 3 s in steps of 0.1 s, about 0.15 ms per control step
    of a 3-robot formation) were picked on ``paper`` and ``random`` seeds
    0-5: longer horizons or finer grids change ``J`` by a few percent.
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


@compiled
def error_step(
    x_e: float,
    y_e: float,
    theta_e: float,
    v: float,
    omega: float,
    v_r: float,
    omega_r: float,
    dt: float,
) -> tuple[float, float, float]:
    """The error (6) after ``dt`` under constant inputs: the exact ZOH solution.

    In the robot's body frame at the start of the step the robot sits at the
    origin, heading 0, and its desired pose at the error ``(x_e, y_e,
    theta_e)``. Both move by the exact step of (1) (``step_row``), the robot
    under ``(v, omega)``, the desired pose under ``(v_r, omega_r)``; the new
    error is the Kanayama error (5) between them: the desired pose seen from
    the robot's new body frame (compiled).

    Args:
        x_e: Error along the robot's heading (5), m.
        y_e: Error across it, m.
        theta_e: Heading error in rad.
        v: The robot's linear velocity in m/s, held for ``dt``.
        omega: Its angular velocity in rad/s, held for ``dt``.
        v_r: The reference linear velocity in m/s, held for ``dt``.
        omega_r: The reference angular velocity in rad/s, held for ``dt``.
        dt: The step in s.

    Returns:
        ``(x_e, y_e, theta_e)`` after ``dt``, ``theta_e`` in ``[-pi, pi)``.
    """
    robot_x, robot_y, turn = step_row(0.0, 0.0, 0.0, v, omega, dt)
    goal_x, goal_y, goal_theta = step_row(x_e, y_e, theta_e, v_r, omega_r, dt)
    dx = goal_x - robot_x
    dy = goal_y - robot_y
    cos_t, sin_t = math.cos(turn), math.sin(turn)
    return cos_t * dx + sin_t * dy, cos_t * dy - sin_t * dx, wrap_row(goal_theta - turn)


@compiled
def _search(
    obs: FloatArray,
    candidates: FloatArray,
    params: FloatArray,
    dt: float,
    steps: int,
    action: FloatArray,
    margins: FloatArray,
    cost: FloatArray,
    feedback_cost: FloatArray,
    branch: NDArray[np.int8],
    saturated: NDArray[np.bool_],
    gains: FloatArray,
) -> None:
    """``plan`` on ``(N, 5)`` observations and ``(C, 3)`` candidate margins.

    For each robot and candidate, ``steps`` steps of the law
    (``margin_law_row``) and the exact error step (``error_step``), priced
    with the stage cost (13) after each step and the terminal cost (12);
    the first candidate of least ``J`` (so row 0 on ties) gives the action,
    and the diagnostics, at the observation.
    """
    q1, q2, q3, k1_max = params[0], params[1], params[2], params[6]
    theta_weight = dt * q3
    for r in range(obs.shape[0]):
        x0, y0, theta0, v_r, omega_r = (
            obs[r, 0],
            obs[r, 1],
            obs[r, 2],
            obs[r, 3],
            obs[r, 4],
        )
        best, best_cost = 0, 0.0
        for c in range(candidates.shape[0]):
            m1, m2, m3 = candidates[c, 0], candidates[c, 1], candidates[c, 2]
            x_e, y_e, theta_e = x0, y0, theta0
            j = 0.0
            for _ in range(steps):
                v, omega, _, _, _, _, _, _ = margin_law_row(
                    x_e, y_e, theta_e, v_r, omega_r, m1, m2, m3, params
                )
                x_e, y_e, theta_e = error_step(
                    x_e, y_e, theta_e, v, omega, v_r, omega_r, dt
                )
                j += dt * (q1 * (x_e * x_e) + q2 * (y_e * y_e))  # stage cost (13)
                j += theta_weight * (theta_e * theta_e)
            j += 0.5 * ((x_e * x_e + y_e * y_e) + theta_e * theta_e)  # terminal (12)
            if c == 0:
                feedback_cost[r] = j
                best_cost = j
            elif j < best_cost:
                best, best_cost = c, j
        m1, m2, m3 = candidates[best, 0], candidates[best, 1], candidates[best, 2]
        v, omega, v_raw, omega_raw, switch, k1, k2, k3 = margin_law_row(
            x0, y0, theta0, v_r, omega_r, m1, m2, m3, params
        )
        action[r, 0] = v
        action[r, 1] = omega
        margins[r, 0] = m1
        margins[r, 1] = m2
        margins[r, 2] = m3
        cost[r] = best_cost
        if switch:
            branch[r] = BRANCH_SWITCH
        elif k1 >= k1_max:
            branch[r] = BRANCH_GUARD
        else:
            branch[r] = BRANCH_RHLF
        saturated[r] = v != v_raw or omega != omega_raw
        gains[r, 0] = k1
        gains[r, 1] = k2
        gains[r, 2] = k3


def plan(
    observation: ArrayLike, gains: RHLFGains, config: RecedingHorizonConfig
) -> Plan:
    """Choose each robot's input by the receding-horizon search (Fig. 4).

    Every candidate's closed loop is predicted over ``T`` with (6) and priced
    with ``J = g(e(t + T)) + sum_k L(e(t_k)) dt``, eqs. (9), (12), (13) (the
    integral as the env's reward sums it: ``L`` after each step). One
    compiled loop over robots and candidates; the first of least ``J`` wins,
    so ties go to row 0, the gains (23).

    Args:
        observation: ``(N, 5)`` observations ``(x_e, y_e, theta_e, v_r, omega_r)``.
        gains: The law's weights, switch, guard and limits.
        config: Horizon, step and the margin grids.

    Returns:
        The cheapest candidate's first input and diagnostics, per robot.
    """
    obs = np.asarray(observation, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != 5:
        raise ValueError(
            "observations must have shape (N, 5) = (x_e, y_e, theta_e, v_r, "
            f"omega_r), got {obs.shape}"
        )
    n = obs.shape[0]
    out = Plan(
        action=np.empty((n, 2)),
        margins=np.empty((n, 3)),
        cost=np.empty(n),
        feedback_cost=np.empty(n),
        branch=np.empty(n, dtype=np.int8),
        saturated=np.empty(n, dtype=np.bool_),
        gains=np.empty((n, 3)),
    )
    _search(
        obs,
        config.candidates,
        law_parameters(gains),
        float(config.dt),
        config.steps,
        *out,
    )
    return out
