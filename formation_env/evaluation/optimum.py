"""The episode optimum ``J*``: the least cost any followers could pay on an episode.

The leader's motion does not depend on the followers (it runs the RH-LF law
on its own reference, or follows it exactly), so it and the scenario's
reference rows are recorded once (``record_motion``). What is left is an
optimal-control problem over the followers' inputs for the whole episode:
the exact step (1) of every follower, the inputs inside (22), and exactly
the cost the env pays, ``J_j = sum_t L(e_j(t)) dt`` (13) on the error (5)
after each step, with the desired poses of SBOC (4) and SSOC from the
leaders' actual poses. It is solved by IPOPT (CasADi, the ``mpc`` extra) in
multiple-shooting form, in two stages:

1. **Graph order.** Followers in index order (leaders come first): with its
   leaders' motion fixed, a follower's desired trajectory is known and its
   problem is smooth, even for SSOC, whose desired point is only
   piecewise smooth in the leaders' positions. Each is solved from several
   starts (the inputs of a few policies' rollouts, ``DEFAULT_STARTS``): a
   follower led by ``R_1`` alone gets its own exact minimum, a bound on its
   ``J`` under any policy.
2. **Joint refinement.** A follower led by another follower could pay more
   so that the one it leads pays less. All followers together, from the
   graph-order solution, with the SSOC intersection smoothed by ``eps``
   (the clip of the chord's foot and the floor of the half chord's square
   made smooth), ``eps`` decreasing (a homotopy, ``DEFAULT_SMOOTHING``);
   after each stage the inputs are replayed in the env. The problem is
   built once per graph and episode length, the episode's numbers its
   parameters (``_joint_solver``).

``optimum_table`` solves many seeds in parallel processes into one JSON
file, which ``formation compare --optimum-table`` reads.

Every candidate is replayed through ``parallel_env(scenario)`` reset with
the seed: the replayed ``J`` is the truth, and the least replayed total is
the optimum reported. The IPOPT status, iterations and final primal and
dual infeasibility of every solve are kept as convergence evidence.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import RealismOptions
from ..env import FormationEnv
from ..model.geometry import (
    COINCIDENT_BAND,
    SIDE_BAND,
    TANGENT_BAND,
    sboc_desired_pose,
    ssoc_desired_position,
)
from ..model.symbolic import cost_function, require_casadi, step_function
from ..model.unicycle import FloatArray, unicycle_step
from ..sim.layout import (
    GRAPH_FIRST,
    GRAPH_SECOND,
    GRAPH_SSOC,
    REF_BEARING,
    REF_DEVIATION,
    REF_SEPARATION,
    REF_SEPARATION2,
    STATE_ROWS,
)
from ..storage.files import atomic_write_bytes, atomic_write_text
from .policies import resolve_policy

DEFAULT_STARTS = ("rhlf-rh", "kanayama")
"""Starting inputs of the graph-order solves: the rollouts of these policies
(``hold``: zero inputs)."""

DEFAULT_SMOOTHING = (1e-2, 1e-3, 1e-4)
"""The homotopy of the joint refinement: the smoothing ``eps`` (m) per stage."""

TOLERANCE = 1e-10
"""IPOPT's ``tol`` (scaled KKT error) for every solve."""

LARGE_PROBLEM = 3_000
"""Followers times steps above which the solves take minutes: a warning first
(7 followers over 600 steps took about 3 minutes on a 2-core machine)."""

MAX_PROBLEM = 100_000
"""Followers times steps above which ``J*`` is refused (hours of IPOPT and
gigabytes for the joint problem): shorten the episode (``max_cycles``)."""

Report = Callable[[str], None]
"""Where the progress lines go (one line each), e.g. ``print``."""


@dataclass(frozen=True)
class EpisodeMotion:
    """An episode's data besides the followers' inputs: what ``J*`` is given.

    Attributes:
        scenario: The scenario's name.
        seed: The reset seed.
        options: The env and scenario options.
        agents: ``possible_agents`` (the followers ``robot_j``).
        robots: Each agent's robot index (``robot_j`` is ``j - 1``).
        start: ``(n, 3)`` start poses.
        leader: ``(T + 1, 3)`` the poses of ``R_1`` at every step.
        rows: ``(T + 1, F, n)`` the reference rows at every step
            (``layout.ROW_FIELDS``).
        first: ``(n,)`` each robot's first leader.
        second: ``(n,)`` its second leader (SSOC).
        ssoc: ``(n,)`` whether it uses SSOC.
        low: ``(n, 2)`` input lower limits (22).
        high: ``(n, 2)`` input upper limits (22).
        weights: ``q1, q2, q3`` of (13).
        dt: The control period in s.
    """

    scenario: str
    seed: int
    options: Mapping[str, Any]
    agents: tuple[str, ...]
    robots: tuple[int, ...]
    start: FloatArray
    leader: FloatArray
    rows: FloatArray
    first: np.ndarray
    second: np.ndarray
    ssoc: np.ndarray
    low: FloatArray
    high: FloatArray
    weights: tuple[float, float, float]
    dt: float

    @property
    def steps(self) -> int:
        """The episode's steps ``T``."""
        return int(self.leader.shape[0] - 1)


def _env(scenario: str, options: Mapping[str, Any]) -> Any:
    env = FormationEnv(scenario=scenario, **dict(options))
    config = env.unwrapped.config
    if config.leader == "agent":
        raise ValueError(
            "the episode optimum needs a leader that moves on its own "
            "(leader='rhlf' or 'ideal'), got leader='agent'"
        )
    realism = dataclasses.replace(config.realism, robot_limits=None)
    if realism != RealismOptions():
        raise ValueError(
            "the episode optimum is for the ideal env: no noise, delay, safety "
            f"radius or avoidance (only robot_limits may be set), got {realism}"
        )
    return env


def record_motion(
    scenario: str, seed: int, options: Mapping[str, Any] | None = None
) -> EpisodeMotion:
    """The leader's poses and the reference rows of an episode, and its set-up.

    The followers hold still while it runs; the leader's motion and the
    references do not depend on them.

    Raises:
        ValueError: for a leader driven by an agent, or a non-ideal env.
    """
    options = dict(options or {})
    env = _env(scenario, options)
    env.reset(seed=seed)
    sim = env.unwrapped.sim
    leader, rows = [sim.poses[0, 0].copy()], [sim.state[STATE_ROWS, 0].copy()]
    start = sim.poses[0].copy()
    hold = {a: np.zeros(2) for a in env.possible_agents}
    while env.agents:
        env.step(hold)
        leader.append(sim.poses[0, 0].copy())
        rows.append(sim.state[STATE_ROWS, 0].copy())
    graph = sim.graph[:, 0]
    low, high = sim.input_limits
    weights = sim.weights
    return EpisodeMotion(
        scenario=scenario,
        seed=int(seed),
        options=options,
        agents=tuple(env.possible_agents),
        robots=tuple(int(a.rpartition("_")[2]) - 1 for a in env.possible_agents),
        start=start,
        leader=np.array(leader),
        rows=np.array(rows),
        first=graph[GRAPH_FIRST].copy(),
        second=graph[GRAPH_SECOND].copy(),
        ssoc=graph[GRAPH_SSOC].astype(bool),
        low=low[0].copy(),
        high=high[0].copy(),
        weights=(weights.q1, weights.q2, weights.q3),
        dt=float(sim.dt),
    )


def episode_cost(
    scenario: str,
    seed: int,
    actions: FloatArray,
    options: Mapping[str, Any] | None = None,
) -> dict[str, float]:
    """``J`` per agent of replaying ``actions (T, m, 2)`` in the env: the truth.

    ``J_j = -(sum of robot_j's rewards)``, from ``parallel_env(scenario)``
    reset with ``seed``.
    """
    env = FormationEnv(scenario=scenario, **dict(options or {}))
    env.reset(seed=seed)
    agents = list(env.possible_agents)
    if actions.ndim != 3 or actions.shape[1:] != (len(agents), 2):
        raise ValueError(
            f"actions must have shape (T, {len(agents)}, 2) for agents {agents}, "
            f"got {actions.shape}"
        )
    cost = dict.fromkeys(agents, 0.0)
    for t in range(actions.shape[0]):
        if not env.agents:
            raise ValueError(
                f"actions has {actions.shape[0]} steps, the episode only {t}"
            )
        _, rewards, *_ = env.step({a: actions[t, i] for i, a in enumerate(agents)})
        for agent, reward in rewards.items():
            cost[agent] -= reward
    if env.agents:
        raise ValueError(f"actions has {actions.shape[0]} steps, the episode more")
    return cost


def policy_actions(motion: EpisodeMotion, spec: str) -> FloatArray:
    """``(T, m, 2)`` the actions a policy takes on the episode (``hold``: zeros)."""
    if spec == "hold":
        return np.zeros((motion.steps, len(motion.agents), 2))
    policy = resolve_policy(spec)
    env = FormationEnv(scenario=motion.scenario, **dict(motion.options))
    observations, _ = env.reset(seed=motion.seed)
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()
    out = []
    while env.agents:
        actions = policy(observations)
        out.append([np.asarray(actions[a], dtype=np.float64) for a in env.agents])
        observations, *_ = env.step(actions)
    robots = list(motion.robots)
    return np.clip(np.array(out), motion.low[robots], motion.high[robots])


def rollout(start: FloatArray, actions: FloatArray, dt: float) -> FloatArray:
    """``(T + 1, 3)`` poses from ``start`` under ``actions (T, 2)``, exact (1)."""
    poses = [np.asarray(start, dtype=np.float64)]
    for action in actions:
        poses.append(unicycle_step(poses[-1], action, dt))
    return np.array(poses)


def desired_poses(motion: EpisodeMotion, poses: FloatArray, j: int) -> FloatArray:
    """``(T, 3)`` robot ``j``'s desired poses after each step, as the env's.

    SBOC (4) from its first leader, and for SSOC the circles' intersection
    (``geometry.ssoc_desired_position``) with the SBOC position as the
    prediction; ``poses (T + 1, n, 3)`` holds every robot's poses (the
    leader's from ``motion``).
    """
    rows = motion.rows[1:, :, j]
    lead = poses[1:, motion.first[j]]
    sboc = sboc_desired_pose(
        lead, rows[:, REF_SEPARATION], rows[:, REF_BEARING], rows[:, REF_DEVIATION]
    )
    if motion.ssoc[j]:
        sboc[:, :2] = ssoc_desired_position(
            lead,
            poses[1:, motion.second[j]],
            rows[:, REF_SEPARATION],
            rows[:, REF_SEPARATION2],
            sboc,
        )
    return sboc


@dataclass
class SolveRecord:
    """One IPOPT solve: what it was and how it ended."""

    stage: str
    robot: str
    start: str
    status: str
    iterations: int
    objective: float
    primal_infeasibility: float
    dual_infeasibility: float
    seconds: float
    replayed: dict[str, float] = field(default_factory=dict)


def _solve_record(solver: Any, result: Any, seconds: float, **what: str) -> SolveRecord:
    stats = solver.stats()
    iterations = stats.get("iterations", {})

    def last(key: str) -> float:
        return float(iterations[key][-1]) if iterations.get(key) else np.nan

    return SolveRecord(
        status=str(stats["return_status"]),
        iterations=int(stats["iter_count"]),
        objective=float(result["f"]),
        primal_infeasibility=last("inf_pr"),
        dual_infeasibility=last("inf_du"),
        seconds=seconds,
        **what,  # type: ignore[arg-type]
    )


_IPOPT = {
    "print_time": False,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": TOLERANCE,
    "ipopt.max_iter": 3000,
}

JOINT_MAX_ITER = 500
"""IPOPT's iteration cap of a joint solve. A stage that has not converged by
then ends the homotopy (its replayed inputs still count as a candidate):
on some ``random`` episodes the last, least smoothed stage cycles to 3000
iterations (100 s) and gains nothing over the stage before."""


@functools.lru_cache(maxsize=8)
def _tracking_solver(steps: int, dt: float, weights: tuple[float, float, float]) -> Any:
    """The NLP of one follower tracking a given desired trajectory.

    Decision ``(U (2, T), X (3, T))``, parameters ``(start (3), D (3, T))``:
    ``X_t = F(X_{t-1}, U_t)`` (exact (1)), cost ``sum_t L(X_t, D_t) dt``.
    """
    ca = require_casadi()
    inputs, poses = ca.SX.sym("U", 2, steps), ca.SX.sym("X", 3, steps)
    start, desired = ca.SX.sym("start", 3), ca.SX.sym("D", 3, steps)
    previous = ca.horzcat(start, poses[:, :-1])
    dynamics = step_function(dt).map(steps)(previous, inputs) - poses
    cost = ca.sum2(cost_function(weights).map(steps)(poses, desired)) * dt
    nlp = {
        "x": ca.vertcat(ca.vec(inputs), ca.vec(poses)),
        "p": ca.vertcat(start, ca.vec(desired)),
        "f": cost,
        "g": ca.vec(dynamics),
    }
    return ca.nlpsol("tracking", "ipopt", nlp, _IPOPT)


def _tracking_cost(
    motion: EpisodeMotion, poses: FloatArray, desired: FloatArray
) -> float:
    """``sum_t L(poses_t, desired_t) dt`` (13) of ``(T, 3)`` poses: the objective."""
    ca = require_casadi()
    cost = cost_function(motion.weights).map(motion.steps)(poses.T, desired.T)
    return float(ca.sum2(cost)) * motion.dt


def _bounds(motion: EpisodeMotion, robots: Sequence[int]) -> tuple[Any, Any]:
    """Decision bounds: inputs inside (22), poses free, for ``robots`` in order."""
    steps = motion.steps
    low = [np.tile(motion.low[j], steps) for j in robots]
    high = [np.tile(motion.high[j], steps) for j in robots]
    free = np.full(3 * steps * len(robots), np.inf)
    return np.concatenate([*low, -free]), np.concatenate([*high, free])


def graph_order(
    motion: EpisodeMotion,
    starts: Mapping[str, FloatArray],
    on_solve: Callable[[SolveRecord], None] | None = None,
) -> tuple[FloatArray, list[SolveRecord]]:
    """Stage 1: each follower in index order, its leaders' optimal motion fixed.

    Args:
        motion: The episode.
        starts: Name to ``(T, m, 2)`` starting inputs.
        on_solve: Called with every solve's record as it ends.

    Returns:
        ``(T, m, 2)`` the best inputs found, and every solve's record.
    """
    steps, dt = motion.steps, motion.dt
    solver = _tracking_solver(steps, dt, motion.weights)
    poses = np.zeros((steps + 1, motion.start.shape[0], 3))
    poses[:, 0] = motion.leader
    actions = np.zeros((steps, len(motion.agents), 2))
    records = []
    for a in np.argsort(motion.robots):
        j = motion.robots[a]
        desired = desired_poses(motion, poses, j)
        parameters = np.concatenate([motion.start[j], desired.reshape(-1)])
        lbx, ubx = _bounds(motion, [j])
        best = None
        for name, guess in starts.items():
            inputs = guess[:, a]
            poses_j = rollout(motion.start[j], inputs, dt)[1:]
            x0 = np.concatenate([inputs.reshape(-1), poses_j.reshape(-1)])
            began = time.perf_counter()
            result = solver(x0=x0, p=parameters, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
            record = _solve_record(
                solver,
                result,
                time.perf_counter() - began,
                stage="graph order",
                robot=motion.agents[a],
                start=name,
            )
            records.append(record)
            if on_solve is not None:
                on_solve(record)
            solution = np.asarray(result["x"]).reshape(-1)[: 2 * steps]
            solution = solution.reshape(steps, 2).clip(motion.low[j], motion.high[j])
            if best is None or record.objective < best[0]:
                best = (record.objective, solution)
            # IPOPT may end in a worse minimum than where it began (pushed
            # off the input bounds into another basin): the start stays a
            # candidate
            began_at = _tracking_cost(motion, poses_j, desired)
            if began_at < best[0]:
                best = (began_at, np.asarray(inputs, dtype=np.float64))
        assert best is not None
        actions[:, a] = best[1]
        poses[:, j] = rollout(motion.start[j], best[1], dt)
    return actions, records


def _smoothed_ssoc(
    lead_i: Any, lead_k: Any, r_i: Any, r_k: Any, guess: Any, eps: Any
) -> Any:
    """The SSOC point of ``geometry.ssoc_desired_position``, smoothed by ``eps``.

    The chord's foot ``(d^2 + l_ij^2 - l_kj^2) / (2 d)`` and the side ``s``
    are clipped by smooth minima and maxima and ``l_ij^2 - foot^2`` is kept
    above 0 by a smooth maximum; the rest is the env's rule (the soft half
    chord, the side of the prediction ``guess`` blended across the line, the
    blend into ``guess`` of near-coincident leaders), which is continuous
    already. As ``eps -> 0`` it is the env's point. The radii may be
    numbers or CasADi symbols (``l_ij > 0``, as every SSOC separation).
    """
    ca = require_casadi()

    def clip(value: Any, bound: Any) -> Any:
        value = 0.5 * (value + bound - ca.sqrt((value - bound) ** 2 + eps**2))
        return 0.5 * (value - bound + ca.sqrt((value + bound) ** 2 + eps**2))

    def soft_chord(square: Any) -> Any:
        if TANGENT_BAND <= 0.0:
            return ca.sqrt(square)
        quadratic = square * (1.5 - 0.5 * square / corner**2) / corner
        return ca.if_else(square >= corner**2, ca.sqrt(square), quadratic)

    ux, uy = lead_k[0] - lead_i[0], lead_k[1] - lead_i[1]
    dist = ca.sqrt(ux * ux + uy * uy)
    ux, uy = ux / dist, uy / dist
    along = clip(0.5 * ((r_i - r_k) * (r_i + r_k) / dist + dist), r_i)
    square = r_i * r_i - along * along
    square = 0.5 * (square + ca.sqrt(square * square + eps**4))
    corner = TANGENT_BAND * r_i
    chord = soft_chord(square)
    offside = ux * (guess[1] - lead_i[1]) - uy * (guess[0] - lead_i[0])
    width = SIDE_BAND * r_i
    side = clip(offside / width, 1.0) if SIDE_BAND > 0.0 else 1.0
    across = offside + side * (chord - soft_chord(offside * offside))
    x = lead_i[0] + along * ux - across * uy
    y = lead_i[1] + along * uy + across * ux
    band = COINCIDENT_BAND * r_i
    if COINCIDENT_BAND > 0.0:
        weight = dist / band
        x = ca.if_else(dist < band, guess[0] + weight * (x - guess[0]), x)
        y = ca.if_else(dist < band, guess[1] + weight * (y - guess[1]), y)
    return ca.vertcat(x, y)


_ROW_COLUMNS = (REF_SEPARATION, REF_BEARING, REF_DEVIATION, REF_SEPARATION2)
"""The reference-row columns a follower's desired pose is placed from."""


@functools.lru_cache(maxsize=8)
def _stage_cost(weights: tuple[float, float, float], dt: float, ssoc: bool) -> Any:
    """``C(pose, lead, second, row (4), eps) -> L(e) dt``: one follower's step cost.

    The desired pose of SBOC (4) from ``lead`` with the row's ``l_ij, psi_ij,
    beta_ij``, and with ``ssoc`` its position moved to the smoothed SSOC
    point of ``lead`` and ``second`` (``l_ij, l_kj``); cost (13) of the error (5).
    """
    ca = require_casadi()
    pose, lead, second = (ca.SX.sym(name, 3) for name in ("pose", "lead", "second"))
    row, eps = ca.SX.sym("row", 4), ca.SX.sym("eps")
    separation, bearing, deviation, separation2 = (row[i] for i in range(4))
    direction = lead[2] + bearing
    x_d = lead[0] + separation * ca.cos(direction)
    y_d = lead[1] + separation * ca.sin(direction)
    if ssoc:
        point = _smoothed_ssoc(lead, second, separation, separation2, (x_d, y_d), eps)
        x_d, y_d = point[0], point[1]
    desired = ca.vertcat(x_d, y_d, lead[2] - deviation)
    cost = cost_function(weights)(pose, desired) * dt
    return ca.Function("follower_cost", [pose, lead, second, row, eps], [cost])


JointStructure = tuple[
    int, float, tuple[float, float, float], tuple[tuple[int, int, int, bool], ...]
]
"""What the joint problem's equations depend on: steps, ``dt``, the weights
and per follower ``(robot, first leader, second leader, ssoc)``; the episode's
numbers (start poses, the leader's motion, the reference rows) are parameters."""


def _joint_structure(motion: EpisodeMotion) -> JointStructure:
    followers = set(motion.robots)
    order = sorted(motion.robots)
    for j in order:
        leaders = [int(motion.first[j])] + (
            [int(motion.second[j])] if motion.ssoc[j] else []
        )
        if any(i != 0 and i not in followers for i in leaders):
            raise ValueError(f"robot {j + 1}'s leader is neither R1 nor an agent")
    return (
        motion.steps,
        motion.dt,
        motion.weights,
        tuple(
            (j, int(motion.first[j]), int(motion.second[j]), bool(motion.ssoc[j]))
            for j in order
        ),
    )


def _joint_parameters(motion: EpisodeMotion, eps: float) -> FloatArray:
    """The joint problem's parameters, in ``_joint_solver``'s order.

    ``eps``, the leader's poses, then per follower its start pose and its
    rows (``_ROW_COLUMNS``).
    """
    parts = [np.array([eps]), motion.leader[1:].T.reshape(-1, order="F")]
    for j in sorted(motion.robots):
        rows = motion.rows[1:, list(_ROW_COLUMNS), j]
        parts += [motion.start[j], rows.T.reshape(-1, order="F")]
    return np.concatenate(parts)


@functools.lru_cache(maxsize=8)
def _joint_solver(structure: JointStructure, symbols: str = "MX") -> Any:
    """The NLP of all followers at once, SSOC smoothed by the parameter ``eps``.

    Decision: every follower's inputs ``(2, T)``, then every follower's poses
    ``(3, T)`` (multiple shooting, ``X_t = F(X_{t-1}, U_t)``), followers in
    robot order. Built once per ``structure`` (``_joint_structure``) and kept:
    episodes of one graph, length and weights share it. The expressions are
    the step and the stage cost mapped along the episode. With ``symbols``
    ``"MX"`` the derivatives IPOPT needs (the sparse Jacobian of the
    shooting constraints, the sparse Hessian of the Lagrangian) stay mapped
    functions of one step: built in about 1 s on ``paper`` where ``"SX"``
    (the expressions inlined) takes 17 s, but each iteration costs 1.6 times
    as much. ``"SX"`` pays off when one solver serves many episodes
    (``optimum_table``).
    """
    ca = require_casadi()
    steps, dt, weights, followers = structure
    order = [f[0] for f in followers]
    if symbols not in ("MX", "SX"):
        raise ValueError(f"symbols must be 'MX' or 'SX', got {symbols!r}")
    sym = ca.MX.sym if symbols == "MX" else ca.SX.sym
    inputs = {j: sym(f"U{j}", 2, steps) for j in order}
    poses = {j: sym(f"X{j}", 3, steps) for j in order}
    eps = sym("eps")
    leader = sym("leader", 3, steps)
    starts = {j: sym(f"start{j}", 3) for j in order}
    rows = {j: sym(f"rows{j}", len(_ROW_COLUMNS), steps) for j in order}
    step = step_function(dt).map(steps)
    eps_row = ca.repmat(eps, 1, steps)

    def pose_of(i: int) -> Any:
        return leader if i == 0 else poses[i]

    constraints, cost = [], 0
    for j, first, second, ssoc in followers:
        previous = ca.horzcat(starts[j], poses[j][:, :-1])
        constraints.append(ca.vec(step(previous, inputs[j]) - poses[j]))
        stage = _stage_cost(weights, dt, ssoc).map(steps)
        lead = pose_of(first)
        other = pose_of(second) if ssoc else lead
        cost += ca.sum2(stage(poses[j], lead, other, rows[j], eps_row))
    parameters = [eps, ca.vec(leader)]
    for j in order:
        parameters += [starts[j], ca.vec(rows[j])]
    nlp = {
        "x": ca.vertcat(
            *[ca.vec(inputs[j]) for j in order], *[ca.vec(poses[j]) for j in order]
        ),
        "p": ca.vertcat(*parameters),
        "f": cost,
        "g": ca.vertcat(*constraints),
    }
    return ca.nlpsol(
        "joint", "ipopt", nlp, {**_IPOPT, "ipopt.max_iter": JOINT_MAX_ITER}
    )


def joint_refinement(
    motion: EpisodeMotion,
    actions: FloatArray,
    smoothing: Sequence[float] = DEFAULT_SMOOTHING,
    on_solve: Callable[[SolveRecord], None] | None = None,
    symbols: str = "MX",
) -> tuple[list[tuple[float, FloatArray]], list[SolveRecord]]:
    """Stage 2: all followers together, from ``actions``, the SSOC smoothed.

    ``on_solve`` is called with every solve's record as it ends; ``symbols``
    is the joint NLP's kind (``_joint_solver``).

    Returns:
        ``(eps, (T, m, 2) inputs)`` after every homotopy stage, and the records.
    """
    steps, dt = motion.steps, motion.dt
    solver = _joint_solver(_joint_structure(motion), symbols)
    order = sorted(motion.robots)
    agent_of = {j: a for a, j in enumerate(motion.robots)}
    lbx, ubx = _bounds(motion, order)
    x0 = np.concatenate(
        [actions[:, agent_of[j]].reshape(-1) for j in order]
        + [
            rollout(motion.start[j], actions[:, agent_of[j]], dt)[1:].reshape(-1)
            for j in order
        ]
    )
    out, records = [], []
    for eps in smoothing:
        began = time.perf_counter()
        result = solver(
            x0=x0, p=_joint_parameters(motion, eps), lbx=lbx, ubx=ubx, lbg=0, ubg=0
        )
        record = _solve_record(
            solver,
            result,
            time.perf_counter() - began,
            stage=f"joint, eps={eps:g}",
            robot="all",
            start="previous stage",
        )
        records.append(record)
        if on_solve is not None:
            on_solve(record)
        x0 = np.asarray(result["x"]).reshape(-1)
        found = np.empty_like(actions)
        for index, j in enumerate(order):
            block = x0[2 * steps * index : 2 * steps * (index + 1)].reshape(steps, 2)
            found[:, agent_of[j]] = np.clip(block, motion.low[j], motion.high[j])
        out.append((eps, found))
        if not solver.stats()["success"]:
            break  # a less smoothed stage from an unconverged point: no better
    return out, records


def _coupled(motion: EpisodeMotion) -> bool:
    """Whether some follower is led by another follower (the joint stage matters)."""
    followers = set(motion.robots)
    return any(
        int(motion.first[j]) in followers
        or (motion.ssoc[j] and int(motion.second[j]) in followers)
        for j in motion.robots
    )


def check_problem_size(motion: EpisodeMotion) -> str | None:
    """Refuse an episode too large to optimize; a warning for a large one.

    Returns:
        A warning line above ``LARGE_PROBLEM`` followers times steps, else None.

    Raises:
        ValueError: above ``MAX_PROBLEM`` followers times steps.
    """
    followers, steps = len(motion.agents), motion.steps
    size = followers * steps
    what = f"{followers} followers over {steps} steps ({size:,} follower-steps)"
    if size > MAX_PROBLEM:
        raise ValueError(
            f"J* of {what} is too large to optimize: at most {MAX_PROBLEM:,} "
            "follower-steps; shorten the episode (--option max_cycles=N) or use "
            "fewer robots"
        )
    if size > LARGE_PROBLEM:
        return (
            f"warning: J* of {what} takes minutes (7 followers over 600 steps: "
            "about 3 minutes on 2 cores), the joint problem most; --option "
            "max_cycles=N shortens it"
        )
    return None


@dataclass
class _Progress:
    """Progress lines of ``episode_optimum``: every solve, and the time left.

    The time left is a guess from the solves so far: the graph-order
    solves' mean for the rest of them, and for each joint solve (all
    followers at once) the followers times that mean until one has run.
    """

    report: Report
    graph_solves: int
    joint_solves: int
    followers: int
    graph_seconds: list[float] = field(default_factory=list)
    joint_seconds: list[float] = field(default_factory=list)

    def solved(self, record: SolveRecord) -> None:
        """Report one solve and the estimate of the solves left."""
        joint = record.robot == "all"
        (self.joint_seconds if joint else self.graph_seconds).append(record.seconds)
        done = len(self.graph_seconds) + len(self.joint_seconds)
        total = self.graph_solves + self.joint_solves
        who = "all followers" if joint else f"{record.robot} from {record.start}"
        self.report(
            f"solve {done}/{total} ({record.stage}, {who}): {record.seconds:.1f} s, "
            f"{record.status}; {self._left()}"
        )

    def _left(self) -> str:
        graph = float(np.mean(self.graph_seconds))
        joint = (
            float(np.mean(self.joint_seconds))
            if self.joint_seconds
            else graph * self.followers
        )
        left = (self.graph_solves - len(self.graph_seconds)) * graph + (
            self.joint_solves - len(self.joint_seconds)
        ) * joint
        return "done" if left == 0 else f"about {left:.0f} s of solves left"


@dataclass(frozen=True)
class Optimum:
    """The episode optimum and how it was found.

    Attributes:
        J: Agent to its replayed cost at the optimum.
        total: Their sum.
        actions: ``(T, m, 2)`` the optimal inputs, agents in
            ``possible_agents`` order.
        steps: ``T``.
        dt: The control period in s.
        seconds: Wall time of the whole computation.
        chosen: Which candidate gave the optimum.
        records: Every IPOPT solve, with the candidate's replayed ``J``.
    """

    J: dict[str, float]
    total: float
    actions: FloatArray
    steps: int
    dt: float
    seconds: float
    chosen: str
    records: list[SolveRecord]


def episode_optimum(
    scenario: str,
    seed: int,
    options: Mapping[str, Any] | None = None,
    *,
    starts: Sequence[str] = DEFAULT_STARTS,
    smoothing: Sequence[float] = DEFAULT_SMOOTHING,
    progress: Report | None = None,
    symbols: str = "MX",
) -> Optimum:
    """``J*`` of an episode: the followers' optimal inputs for the whole episode.

    Args:
        scenario: A scenario name.
        seed: The reset seed.
        options: Env and scenario options (an ideal env, see ``record_motion``).
        starts: Starting inputs of the graph-order stage: policy specs, or
            ``hold``.
        smoothing: The joint refinement's ``eps`` schedule (empty: skip it).
        progress: Gets a line for every stage and solve, with a guess of the
            time left, and a warning for a large episode (``LARGE_PROBLEM``).
        symbols: The joint NLP's kind, ``"MX"`` (quick to build) or ``"SX"``
            (quicker to solve once built, kept for episodes of one graph).

    Raises:
        ValueError: for a non-ideal env, bad arguments or an episode above
            ``MAX_PROBLEM`` followers times steps.
        ImportError: without CasADi (the ``mpc`` extra).
    """
    require_casadi()
    if not starts:
        raise ValueError("starts must name at least one start (a policy or 'hold')")
    if any(not (np.isfinite(e) and e > 0) for e in smoothing):
        raise ValueError(f"smoothing must be numbers eps > 0, got {tuple(smoothing)}")
    report = progress or (lambda line: None)
    began = time.perf_counter()
    motion = record_motion(scenario, seed, options)
    warning = check_problem_size(motion)
    if warning:
        report(warning)
    joint = len(smoothing) if smoothing and _coupled(motion) else 0
    names = list(dict.fromkeys(starts))
    tracker = _Progress(
        report, len(motion.agents) * len(names), joint, len(motion.agents)
    )
    report(
        f"J* of {scenario} seed {seed}: {len(motion.agents)} followers, "
        f"{motion.steps} steps; {tracker.graph_solves} graph-order solves"
        + (f", then {joint} joint ones" if joint else "")
        + f"; starting inputs from {', '.join(names)}"
    )
    guesses = {name: policy_actions(motion, name) for name in names}
    actions, records = graph_order(motion, guesses, tracker.solved)
    replay = episode_cost(scenario, seed, actions, motion.options)
    candidates = [("graph order", actions, replay)]
    # the starting inputs themselves (a policy's episode): J* is never above them
    for name, guess in guesses.items():
        candidates.append(
            (
                f"start {name}",
                guess,
                episode_cost(scenario, seed, guess, motion.options),
            )
        )
    for record in records:
        record.replayed = {}
    if joint:
        report(f"building the joint problem of {len(motion.agents)} followers")
        refined, joint_records = joint_refinement(
            motion, actions, smoothing, tracker.solved, symbols
        )
        for (eps, found), record in zip(refined, joint_records, strict=True):
            record.replayed = episode_cost(scenario, seed, found, motion.options)
            candidates.append((f"joint, eps={eps:g}", found, record.replayed))
        records.extend(joint_records)
    chosen, best, cost = min(candidates, key=lambda c: sum(c[2].values()))
    return Optimum(
        J=cost,
        total=float(sum(cost.values())),
        actions=best,
        steps=motion.steps,
        dt=motion.dt,
        seconds=time.perf_counter() - began,
        chosen=chosen,
        records=records,
    )


def write_optimum(optimum: Optimum, out: str | Path) -> list[Path]:
    """Write ``out/optimum.json``, ``out/actions.npy`` and ``out/solver.json``.

    ``optimum.json`` is ``{"J": {agent: value}, "total", "steps", "dt",
    "seconds"}``; ``actions.npy`` the ``(T, m, 2)`` inputs; ``solver.json``
    the candidate chosen and every IPOPT solve (status, iterations,
    objective, final primal and dual infeasibility, seconds, replayed ``J``).
    """
    import io

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "J": optimum.J,
        "total": optimum.total,
        "steps": optimum.steps,
        "dt": optimum.dt,
        "seconds": optimum.seconds,
    }
    buffer = io.BytesIO()
    np.save(buffer, optimum.actions)
    solver = {
        "chosen": optimum.chosen,
        "tolerance": TOLERANCE,
        "solves": [dataclasses.asdict(r) for r in optimum.records],
    }
    return [
        atomic_write_text(out / "optimum.json", json.dumps(summary, indent=2) + "\n"),
        atomic_write_bytes(out / "actions.npy", buffer.getvalue()),
        atomic_write_text(out / "solver.json", json.dumps(solver, indent=2) + "\n"),
    ]


def load_optimum(directory: str | Path) -> dict[str, Any]:
    """``optimum.json`` of a directory written by ``write_optimum``."""
    path = Path(directory) / "optimum.json"
    data: dict[str, Any] = json.loads(path.read_text())
    return data


TABLE_STARTS = ("rhlf-rh",)
"""Starting inputs of the graph-order solves in ``optimum_table``: the policy
nearest ``J*`` (on ``paper`` every policy start reaches one minimum, to
1e-9; ``hold`` only a worse one)."""

TABLE_SMOOTHING = (1e-2, 1e-3)
"""The joint stages of ``optimum_table``: ``eps = 1e-2`` then ``1e-3``. On
``paper`` the last replays to within 2e-6 of the full homotopy's ``J*``
(0.8275585 against 0.8275572); straight to ``1e-3`` from the graph order
found a 3% worse point on a held-out ``random`` seed."""


def _table_entry(
    task: tuple[str, int, dict[str, Any], tuple[str, ...], tuple[float, ...]],
) -> dict[str, Any]:
    """``J*`` of one seed as a table entry (run in a worker process)."""
    scenario, seed, options, starts, smoothing = task
    optimum = episode_optimum(
        scenario, seed, options, starts=starts, smoothing=smoothing, symbols="SX"
    )
    return {
        "seed": seed,
        "J": optimum.J,
        "total": optimum.total,
        "steps": optimum.steps,
        "seconds": optimum.seconds,
        "chosen": optimum.chosen,
        "statuses": sorted({r.status for r in optimum.records}),
    }


def load_optimum_table(path: str | Path) -> dict[str, Any]:
    """Read an ``optimum_table`` file.

    It is ``{"scenario", "options", "starts", "smoothing", "seeds": {seed:
    {"J", "total", "steps", "seconds", "chosen", "statuses"}}}``.
    """
    data: dict[str, Any] = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or not isinstance(data.get("seeds"), dict):
        raise ValueError(f"{path}: not a J* table (no 'seeds' mapping)")
    return data


def optimum_table(
    scenario: str,
    seeds: Sequence[int],
    path: str | Path,
    options: Mapping[str, Any] | None = None,
    *,
    jobs: int = 1,
    starts: Sequence[str] = TABLE_STARTS,
    smoothing: Sequence[float] = TABLE_SMOOTHING,
    progress: Report | None = None,
) -> dict[str, Any]:
    """``J*`` of many seeds, in ``jobs`` processes, kept in the JSON file ``path``.

    The file is rewritten (atomically) after every seed, so a run stopped
    part way resumes: the seeds already in it are not solved again. A file
    of another scenario, options, starts or smoothing is refused (never
    overwritten), as is one that is not such a table. ``progress`` gets a
    line per seed with the time it took and an estimate of the time left
    (the mean so far times the seeds left, over ``jobs``).

    Returns:
        The table (what ``load_optimum_table`` reads back).
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed

    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    report = progress or (lambda line: None)
    path = Path(path)
    head = {
        "scenario": scenario,
        "options": dict(options or {}),
        "starts": list(starts),
        "smoothing": list(smoothing),
    }
    table: dict[str, Any] = {**head, "seeds": {}}
    if path.exists():
        old = load_optimum_table(path)
        differ = sorted(k for k, v in head.items() if old.get(k) != v)
        if differ:
            raise ValueError(
                f"{path} holds J* of another set-up ({', '.join(differ)} differ: "
                f"{ {k: old.get(k) for k in differ} }); name another file"
            )
        table["seeds"] = dict(old["seeds"])
    todo = [int(s) for s in dict.fromkeys(seeds) if str(int(s)) not in table["seeds"]]
    report(
        f"J* of {scenario} on {len(todo)} seeds ({len(seeds) - len(todo)} already in "
        f"{path}), {jobs} process(es)"
    )
    tasks = [
        (scenario, seed, dict(options or {}), tuple(starts), tuple(smoothing))
        for seed in todo
    ]
    began, done = time.perf_counter(), 0

    def keep(entry: dict[str, Any]) -> None:
        nonlocal done
        done += 1
        table["seeds"][str(entry["seed"])] = entry
        atomic_write_text(path, json.dumps(table, indent=1) + "\n")
        elapsed = time.perf_counter() - began
        left = elapsed / done * (len(todo) - done)
        report(
            f"seed {entry['seed']} ({done}/{len(todo)}): J* {entry['total']:.6f}, "
            f"{entry['seconds']:.1f} s; {elapsed:.0f} s so far, about {left:.0f} s left"
        )

    if jobs == 1 or len(tasks) <= 1:
        for task in tasks:
            keep(_table_entry(task))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(_table_entry, task) for task in tasks]
            for future in as_completed(futures):
                keep(future.result())
    return table
