"""Nonlinear model-predictive control of a follower, on its observation alone.

At each control instant, for every robot, the open-loop problem of (9) over
the horizon ``T``: minimize the terminal cost (12) plus the stage cost (13)
summed over the prediction steps, subject to the error dynamics (6) with
``v_r, omega_r`` held at their observed values (all a policy can know) and
the inputs inside (22); apply the first input, and repeat at the next
instant (the receding horizon of the paper's Fig. 4, with the input
sequence itself as the decision, not the gains of (14)).

The prediction is the exact zero-order-hold solution of (6), as
``formation_env.baselines.receding_horizon.error_step``: in the robot's body frame at
the
instant, the desired pose moves from the error ``(x_e, y_e, theta_e)`` under
``(v_r, omega_r)`` and the robot from the origin under its inputs, both by
the exact step of (1); the error after each step is (5) between them. The
problem is solved by IPOPT through CasADi (the ``mpc`` extra), with exact
derivatives, for all robots of a call in one NLP (its Hessian is
block-diagonal), warm-started from the previous call's solution shifted by
one prediction step.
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
from formation_env.model.unicycle import PAPER_LIMITS, FloatArray, InputLimits
from formation_env.policy import ArrayPolicy, check_observation


@dataclass(frozen=True)
class NMPCConfig:
    """The open-loop problem and its solver.

    Attributes:
        horizon: The prediction horizon ``T`` of (9) in s.
        step: The prediction step in s: each planned input is held this long
            (the env's control period ``dt`` by default).
        tolerance: IPOPT's convergence tolerance (``tol``).
        max_iterations: IPOPT's iteration cap per control step; on reaching
            it the best iterate so far is applied (it is inside (22)).
    """

    horizon: float = 1.5
    step: float = 0.1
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
        if not (np.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError(f"tolerance must be > 0, got {self.tolerance}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")

    @property
    def steps(self) -> int:
        """Prediction steps in the horizon: ``round(T / step)``."""
        return max(1, round(self.horizon / self.step))


def horizon_cost(
    inputs: Any, observation: Any, steps: int, step: float, weights: CostWeights
) -> Any:
    """The predicted ``J`` (9) of one robot's input sequence, a CasADi expression.

    ``J = g(e_N) + sum_k L(e_k) step`` over ``k = 1 .. N``: the terminal cost
    (12) and the stage cost (13) after each prediction step, as
    ``formation_env.baselines.receding_horizon.plan`` prices its candidates.

    Args:
        inputs: ``(2 N,)`` the inputs ``(v_1, omega_1, v_2, ...)``.
        observation: ``(5,)`` ``(x_e, y_e, theta_e, v_r, omega_r)``.
        steps: ``N``.
        step: The prediction step in s.
        weights: ``q1, q2, q3`` of (13).
    """
    ca = require_casadi()
    q = (weights.q1, weights.q2, weights.q3)
    robot = ca.SX.zeros(3)
    goal = observation[0:3]
    reference = observation[3:5]
    cost = 0
    error = None
    for k in range(steps):
        robot = exact_step(robot, inputs[2 * k : 2 * k + 2], step)
        goal = exact_step(goal, reference, step)
        error = tracking_error(robot, goal)
        cost += step * stage_cost(error, q)
    return cost + terminal_cost(error)


class NMPCPolicy(ArrayPolicy):
    """Nonlinear MPC of each follower on its observation, solved by IPOPT.

    Every call solves, for each observation row, the problem of (9) with the
    terminal cost (12) and the stage cost (13) over ``config.horizon``, the
    error dynamics (6) with ``v_r, omega_r`` held, and the inputs inside
    (22); it returns the first input. The rows of a call are one NLP. The
    solution is kept, shifted by one prediction step, as the next call's
    starting point for the same number of rows; ``reset`` forgets it. After
    a call, ``last_status``, ``last_iterations`` and ``last_cost`` (the
    predicted ``J`` summed over the rows) describe its solve.

    Args:
        config: Horizon, prediction step and solver settings.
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
        self.last_status: str = ""
        self.last_iterations: int = 0
        self.last_cost: float = float("nan")

    def __repr__(self) -> str:
        return f"NMPCPolicy(config={self.config}, limits={self.limits})"

    def reset(self) -> None:
        """Start of an episode: forget the warm start."""
        self._guess.clear()

    def _solver(self, rows: int) -> Any:
        """The NLP of ``rows`` robots (built once per row count)."""
        solver = self._solvers.get(rows)
        if solver is not None:
            return solver
        ca = require_casadi()
        n = self.config.steps
        one_u, one_obs = ca.SX.sym("u", 2 * n), ca.SX.sym("obs", 5)
        one = ca.Function(
            "horizon_cost",
            [one_u, one_obs],
            [horizon_cost(one_u, one_obs, n, self.config.step, self.weights)],
        )
        inputs = ca.SX.sym("inputs", 2 * n, rows)
        observations = ca.SX.sym("observations", 5, rows)
        cost = ca.sum2(one.map(rows)(inputs, observations))
        nlp = {"x": ca.vec(inputs), "p": ca.vec(observations), "f": cost}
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
        solver = self._solver(rows)
        result = solver(
            x0=guess.reshape(-1),
            p=flat.reshape(-1),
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
        return plan[:, 0].reshape(lead + (2,))
