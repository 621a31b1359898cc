"""Nonlinear model-predictive control of a follower, on its observation alone.

At each control instant, for every robot, the open-loop problem of (9) over
the horizon ``T``: minimize the stage cost (13) summed over the prediction
steps (exactly as the env's reward sums ``J``: ``L`` after each step, with
the same weights), plus an optional terminal cost and a small penalty on
the input's changes (``rate_weight``, a regularizer of the plan), subject
to the exact motion (1) of the robot under its inputs inside (22); apply
the first input, and repeat at the next instant (the receding horizon of
the paper's Fig. 4, with the input sequence itself as the decision, not the
gains of (14)).

The prediction is made in the robot's body frame at the instant, where the
robot sits at the origin and its desired pose at the error ``(x_e, y_e,
theta_e)`` (5). The robot moves by the exact step of (1); the desired pose
moves with a constant body twist (``reference_motion``):

- ``"measured"`` (the default): the twist the desired pose moved with over
  the last control period, measured from the last two observations and the
  input applied in between (``measured_twist``): a follower's desired pose
  moves with its leaders' actual motion, not with the reference velocities
  ``v_r, omega_r``, most of all in the transient and for an SSOC follower,
  whose desired point moves with the errors of its leaders;
- ``"observed"``: ``(v_r, 0, omega_r)``, the reference velocities of the
  observation held over the horizon (the error dynamics (6), as
  ``formation_env.baselines.receding_horizon.error_step`` predicts).

Either way the policy uses only what it observes: its observations (the
current and the last) and its own inputs, nothing of its leaders' states.
The terminal cost is none by default (``terminal_time=0``), or the paper's
(12), or ``terminal_time`` times the stage cost (13). What each choice is
worth on ``paper`` and on held-out ``random`` seeds is in
``docs/comparison.md`` ("NMPC: what mattered"). The problem is solved by
IPOPT through CasADi (the ``mpc`` extra), with exact derivatives, for all
robots of a call in one NLP (its Hessian is block-diagonal), warm-started
from the previous call's solution shifted by one prediction step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from formation_env.model.symbolic import (
    exact_step,
    require_casadi,
    stage_cost,
    terminal_cost,
    tracking_error,
)
from formation_env.model.tracking import PAPER_WEIGHTS, CostWeights
from formation_env.model.unicycle import (
    PAPER_LIMITS,
    FloatArray,
    InputLimits,
    unicycle_step,
    wrap_angle,
)
from formation_env.policy import ArrayPolicy, check_observation

REFERENCE_MOTIONS = ("measured", "observed")
"""How the desired pose moves over the horizon (``NMPCConfig.reference_motion``)."""

MAX_MEASURED_SPEED = 2.0
"""A measured twist faster than this (m/s, or rad/s for the turn rate) is not a
leader's motion (a new episode, a jump of the desired pose): the observed
``(v_r, 0, omega_r)`` is used instead."""


@dataclass(frozen=True)
class NMPCConfig:
    """The open-loop problem and its solver.

    Attributes:
        horizon: The prediction horizon ``T`` of (9) in s.
        step: The prediction step in s: each planned input is held this long.
            It is also the control period the measured twist is taken over,
            so it must be the env's ``dt`` (0.1 s by default).
        reference_motion: ``"measured"`` or ``"observed"`` (the module's
            docstring).
        measured_jump: The measured twist is used only while it moved by at
            most this (m/s, rad/s, in each component) since the last
            measurement, else ``(v_r, 0, omega_r)``: a twist measured from
            noisy or delayed poses jumps from step to step, and held over
            the horizon it would send the follower after the noise
            (``None``: always used).
        terminal_time: ``None`` for the paper's terminal cost (12)
            ``|e|^2 / 2``, else the terminal cost ``terminal_time * L(e)``
            (13) in s; 0 (the default): none, the horizon's own stage costs
            are the whole objective, as in ``J``.
        rate_weight: The weight (per s, on inputs in m/s and rad/s) of the
            squared change of the input from one prediction step to the
            next, the first from the input applied last: a regularizer of
            the optimizer only (``J`` has ``R = 0``), which keeps the plans
            from chattering between flat optima, and the leaders' followers
            (whose desired poses move with them) from measuring that.
        tolerance: IPOPT's convergence tolerance (``tol``).
        max_iterations: IPOPT's iteration cap per control step; on reaching
            it the best iterate so far is applied (it is inside (22)).
    """

    horizon: float = 1.5
    step: float = 0.1
    reference_motion: str = "measured"
    measured_jump: float | None = 0.05
    terminal_time: float | None = 0.0
    rate_weight: float = 0.01
    tolerance: float = 1e-6
    max_iterations: int = 100

    def __post_init__(self) -> None:
        if not (np.isfinite(self.step) and 0 < self.step <= 1):
            raise ValueError(f"step must be in (0, 1] s, got {self.step}")
        if not (np.isfinite(self.horizon) and self.horizon >= self.step):
            raise ValueError(
                f"horizon T must be at least one step = {self.step} s, "
                f"got {self.horizon}"
            )
        if self.reference_motion not in REFERENCE_MOTIONS:
            raise ValueError(
                f"reference_motion must be one of {REFERENCE_MOTIONS}, got "
                f"{self.reference_motion!r}"
            )
        if self.measured_jump is not None and not (
            np.isfinite(self.measured_jump) and self.measured_jump > 0
        ):
            raise ValueError(
                f"measured_jump must be None or > 0, got {self.measured_jump}"
            )
        if self.terminal_time is not None and not (
            np.isfinite(self.terminal_time) and self.terminal_time >= 0
        ):
            raise ValueError(
                f"terminal_time must be None (the paper's (12)) or >= 0 s, got "
                f"{self.terminal_time}"
            )
        if not (np.isfinite(self.rate_weight) and self.rate_weight >= 0):
            raise ValueError(f"rate_weight must be >= 0, got {self.rate_weight}")
        if not (np.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError(f"tolerance must be > 0, got {self.tolerance}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")

    @property
    def steps(self) -> int:
        """Prediction steps in the horizon: ``round(T / step)``."""
        return max(1, round(self.horizon / self.step))


def twist_step(pose: FloatArray, twist: FloatArray, dt: float) -> FloatArray:
    """Poses ``(..., 3)`` after ``dt`` of a constant body twist ``(..., 3)``.

    The twist ``(u, w, omega)`` is the velocity along the pose's heading,
    across it (to the left) and the turn rate. With ``h = omega dt / 2`` the
    exact solution moves the pose by the chord ``dt sin(h) / h R(theta + h)
    (u, w)`` and turns it by ``2 h``: the exact step of (1) when ``w = 0``
    (``formation_env.model.unicycle.unicycle_step``).
    """
    half = twist[..., 2] * (dt / 2)
    chord = dt * np.sinc(half / np.pi)
    mid = pose[..., 2] + half
    cos_m, sin_m = np.cos(mid), np.sin(mid)
    u, w = twist[..., 0], twist[..., 1]
    return np.stack(
        (
            pose[..., 0] + chord * (u * cos_m - w * sin_m),
            pose[..., 1] + chord * (u * sin_m + w * cos_m),
            pose[..., 2] + 2 * half,
        ),
        axis=-1,
    )


def measured_twist(
    previous: FloatArray, current: FloatArray, applied: FloatArray, dt: float
) -> FloatArray:
    """The body twist ``(..., 3)`` the desired pose moved with over the last ``dt``.

    ``previous`` and ``current`` are errors (5) ``(..., 3)``: the desired pose
    in the robot's body frame before and after the step, ``applied`` the
    robot's inputs ``(..., 2)`` over it. The robot's own move is the exact
    step of (1); in the robot's earlier frame the desired pose went from
    ``previous`` to that move composed with ``current``; the constant twist
    that carries one onto the other (``twist_step`` inverted) is returned.
    """
    origin = np.zeros_like(previous)
    moved = unicycle_step(origin, applied, dt)
    cos_r, sin_r = np.cos(moved[..., 2]), np.sin(moved[..., 2])
    goal_x = moved[..., 0] + cos_r * current[..., 0] - sin_r * current[..., 1]
    goal_y = moved[..., 1] + sin_r * current[..., 0] + cos_r * current[..., 1]
    dx, dy = goal_x - previous[..., 0], goal_y - previous[..., 1]
    cos_p, sin_p = np.cos(previous[..., 2]), np.sin(previous[..., 2])
    along, across = cos_p * dx + sin_p * dy, cos_p * dy - sin_p * dx
    turn = wrap_angle(moved[..., 2] + current[..., 2] - previous[..., 2])
    half = turn / 2
    scale = 1.0 / (dt * np.sinc(half / np.pi))
    cos_h, sin_h = np.cos(half), np.sin(half)
    return np.stack(
        (
            scale * (cos_h * along + sin_h * across),
            scale * (cos_h * across - sin_h * along),
            turn / dt,
        ),
        axis=-1,
    )


def goal_trajectory(
    error: FloatArray, twist: FloatArray, steps: int, step: float
) -> FloatArray:
    """The desired pose ``(..., steps, 3)`` after each prediction step.

    From the error ``(..., 3)`` (the desired pose in the robot's frame at
    the instant) under the constant body twist ``(..., 3)`` (``twist_step``).
    """
    out = np.empty(error.shape[:-1] + (steps, 3))
    goal = np.asarray(error, dtype=np.float64)
    for k in range(steps):
        goal = twist_step(goal, twist, step)
        out[..., k, :] = goal
    return out


def horizon_cost(
    inputs: Any,
    goals: Any,
    steps: int,
    step: float,
    weights: CostWeights,
    terminal_time: float | None = None,
) -> Any:
    """The predicted cost of one robot's input sequence, a CasADi expression.

    ``J = g(e_N) + sum_k L(e_k) step`` over ``k = 1 .. N``: the stage cost
    (13) after each prediction step of the robot from the origin (the exact
    step (1)) against the desired pose ``goals[k]``, and the terminal cost
    (12), or ``terminal_time * L(e_N)``.

    Args:
        inputs: ``(2 N,)`` the inputs ``(v_1, omega_1, v_2, ...)``.
        goals: ``(3 N,)`` the desired poses ``(x_1, y_1, theta_1, x_2, ...)``
            in the robot's frame at the instant (``goal_trajectory``).
        steps: ``N``.
        step: The prediction step in s.
        weights: ``q1, q2, q3`` of (13).
        terminal_time: ``None`` for (12), else the weight of ``L`` at the end.
    """
    ca = require_casadi()
    q = (weights.q1, weights.q2, weights.q3)
    robot = ca.SX.zeros(3)
    cost = 0
    error = None
    for k in range(steps):
        robot = exact_step(robot, inputs[2 * k : 2 * k + 2], step)
        error = tracking_error(robot, goals[3 * k : 3 * k + 3])
        cost += step * stage_cost(error, q)
    if terminal_time is None:
        return cost + terminal_cost(error)
    return cost + terminal_time * stage_cost(error, q)


def rate_cost(
    inputs: Any, previous: Any, steps: int, step: float, weight: float
) -> Any:
    """``weight step sum_k |u_k - u_(k-1)|^2``, ``u_0`` the input applied last.

    A regularizer of the plan, not part of ``J``: CasADi expressions of the
    ``(2 N,)`` inputs and the ``(2,)`` previous input.
    """
    ca = require_casadi()
    cost = 0
    before = previous
    for k in range(steps):
        now = inputs[2 * k : 2 * k + 2]
        cost += weight * step * ca.sumsqr(now - before)
        before = now
    return cost


class NMPCPolicy(ArrayPolicy):
    """Nonlinear MPC of each follower on its observation, solved by IPOPT.

    Every call solves, for each observation row, the problem of the module's
    docstring over ``config.horizon`` with the inputs inside (22), and
    returns the first input. The rows of a call are one NLP. The solution is
    kept, shifted by one prediction step, as the next call's starting point
    for the same number of rows, and so are the observation and the input
    (for the measured twist); ``reset`` forgets them. After a call,
    ``last_status``, ``last_iterations`` and ``last_cost`` (the predicted
    objective summed over the rows) describe its solve.

    Args:
        config: Horizon, prediction step, the desired pose's motion, the
            terminal cost and solver settings.
        weights: ``q1, q2, q3`` of (13) (the paper's by default).
        limits: The input limits (22).

    Raises:
        ImportError: without CasADi (the ``mpc`` extra), on the first ``act``.
    """

    name = "nmpc"

    def __init__(
        self,
        config: NMPCConfig | None = None,
        *,
        weights: CostWeights = PAPER_WEIGHTS,
        limits: InputLimits = PAPER_LIMITS,
    ) -> None:
        self.config = config or NMPCConfig()
        self.weights = weights
        self.limits = limits
        self._solvers: dict[int, Any] = {}
        self._guess: dict[int, FloatArray] = {}
        self._last: dict[int, tuple[FloatArray, FloatArray]] = {}
        self._measured: dict[int, FloatArray] = {}
        self.last_status: str = ""
        self.last_iterations: int = 0
        self.last_cost: float = float("nan")

    def __repr__(self) -> str:
        return f"NMPCPolicy(config={self.config}, limits={self.limits})"

    def reset(self) -> None:
        """Start of an episode: forget the warm start and the last observation."""
        self._guess.clear()
        self._last.clear()
        self._measured.clear()

    def record_applied(self, obs: ArrayLike, applied: ArrayLike) -> None:
        """After ``act(obs)``: the inputs that were applied were ``applied``.

        The next call measures the twist and prices the rate penalty from
        these instead of its own first inputs: ``nmpc`` run in the shadow of
        another follower (the one that drives), as DAgger labels its states
        (``formation_env.agents.nmpc_distill_training``). The warm start
        stays its own plan.

        Raises:
            ValueError: no ``act`` on as many rows before, or shapes that
                are not ``(..., 5)`` and ``(..., 2)`` of the same rows.
        """
        flat = check_observation(obs).reshape(-1, 5)
        inputs = np.asarray(applied, dtype=np.float64).reshape(-1, 2)
        if len(inputs) != len(flat) or len(flat) not in self._last:
            raise ValueError(
                f"record_applied needs the {len(flat)} rows of the last act and as "
                f"many inputs, got {len(inputs)} inputs"
                + ("" if len(flat) in self._last else " (and no act on them)")
            )
        self._last[len(flat)] = (flat[:, :3].copy(), inputs.copy())

    def _solver(self, rows: int) -> Any:
        """The NLP of ``rows`` robots (built once per row count)."""
        solver = self._solvers.get(rows)
        if solver is not None:
            return solver
        ca = require_casadi()
        n, step = self.config.steps, self.config.step
        one_u, one_goals = ca.SX.sym("u", 2 * n), ca.SX.sym("goals", 3 * n + 2)
        objective = horizon_cost(
            one_u, one_goals, n, step, self.weights, self.config.terminal_time
        ) + rate_cost(one_u, one_goals[3 * n :], n, step, self.config.rate_weight)
        one = ca.Function("horizon_cost", [one_u, one_goals], [objective])
        inputs = ca.SX.sym("inputs", 2 * n, rows)
        goals = ca.SX.sym("goals", 3 * n + 2, rows)
        cost = ca.sum2(one.map(rows)(inputs, goals))
        nlp = {"x": ca.vec(inputs), "p": ca.vec(goals), "f": cost}
        options = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": self.config.tolerance,
            "ipopt.max_iter": self.config.max_iterations,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-3,
        }
        solver = ca.nlpsol("nmpc", "ipopt", nlp, options)
        self._solvers[rows] = solver
        return solver

    def _twist(self, flat: FloatArray) -> FloatArray:
        """The desired pose's body twist ``(rows, 3)`` over the horizon."""
        observed = np.column_stack((flat[:, 3], np.zeros(len(flat)), flat[:, 4]))
        last = self._last.get(len(flat))
        if self.config.reference_motion == "observed" or last is None:
            return observed
        previous, applied = last
        twist = measured_twist(previous, flat[:, :3], applied, self.config.step)
        plausible = np.all(np.abs(twist) <= MAX_MEASURED_SPEED, axis=-1)
        jump = self.config.measured_jump
        if jump is not None:
            before = self._measured.get(len(flat))
            self._measured[len(flat)] = twist
            steady = before is not None and np.all(
                np.abs(twist - before) <= jump, axis=-1
            )
            plausible = plausible & steady
        return np.where(plausible[:, None], twist, observed)

    def _previous_input(self, flat: FloatArray) -> FloatArray:
        """The input applied last ``(rows, 2)`` (at the start: the reference's)."""
        last = self._last.get(len(flat))
        if last is None:
            return np.clip(flat[:, 3:5], self.limits.low, self.limits.high)
        return last[1]

    def act(self, obs: ArrayLike) -> FloatArray:
        """First inputs ``(..., 2)`` inside (22) of the optimal plans.

        The observations pass ``formation_env.policy.check_observation``.
        """
        array = check_observation(obs)
        lead = array.shape[:-1]
        flat = array.reshape(-1, 5)
        rows = flat.shape[0]
        if rows == 0:
            return np.empty(lead + (2,))
        n = self.config.steps
        low, high = self.limits.low, self.limits.high
        guess = self._guess.get(rows)
        if guess is None:
            # hold the reference velocities, clipped to (22)
            start = np.clip(flat[:, 3:5], low, high)
            guess = np.repeat(start[:, None, :], n, axis=1)
        goals = goal_trajectory(flat[:, :3], self._twist(flat), n, self.config.step)
        solver = self._solver(rows)
        result = solver(
            x0=guess.reshape(-1),
            p=np.concatenate(
                (goals.reshape(rows, -1), self._previous_input(flat)), axis=1
            ).reshape(-1),
            lbx=np.tile(low, rows * n),
            ubx=np.tile(high, rows * n),
        )
        stats = solver.stats()
        self.last_status = str(stats["return_status"])
        self.last_iterations = int(stats["iter_count"])
        self.last_cost = float(result["f"])
        plan = np.clip(np.asarray(result["x"]).reshape(rows, n, 2), low, high)
        if not np.all(np.isfinite(plan)):
            raise RuntimeError(
                f"IPOPT returned a non-finite plan ({self.last_status}) for "
                f"observations {flat}"
            )
        self._guess[rows] = np.concatenate((plan[:, 1:], plan[:, -1:]), axis=1)
        self._last[rows] = (flat[:, :3].copy(), plan[:, 0].copy())
        return plan[:, 0].reshape(lead + (2,))
