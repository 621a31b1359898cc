"""Reference trajectories of every robot and the desired formation parameters.

Each robot's reference point is ``p_1(t) + R(theta_1(t)) o(t)`` for its offset
``o(t)``; its reference heading is the direction of that point's motion, so
the reference satisfies the nonholonomic constraint (2) and is feasible for a
unicycle. The velocities are in closed form, from the leader's ``v, dv,
omega, domega`` and the offset's first two derivatives (the paper's kinematic
graph ``v_LF``); the formation parameters ``(l, psi, beta)`` of every
leader-follower pair (the interaction graph ``G_LF``) follow from them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple, TypeVar

import numpy as np
from numpy.typing import NDArray

from ..model.geometry import formation_parameters, reference_sine
from ..model.unicycle import FloatArray, InputLimits, wrap_angle
from .path import LeaderMotion, LeaderPath, LeaderRates
from .shapes import FormationSchedule, Offsets

_ScalarT = TypeVar("_ScalarT", bound=np.generic)


class RobotReference(NamedTuple):
    """Reference of every robot: ``pose (T, n, 3)``, ``v_r, omega_r (T, n)``."""

    pose: FloatArray
    v_r: FloatArray
    omega_r: FloatArray


class RobotVelocities(NamedTuple):
    """Reference velocities of every robot, each ``(T, n)``.

    ``course`` is the direction of motion of each reference point in the
    leader's reference body frame, ``atan2(u_y, u_x)``: the reference
    heading is ``theta_r = theta_1 + course``.
    """

    course: FloatArray
    v_r: FloatArray
    omega_r: FloatArray


def _robots_first(array: FloatArray) -> FloatArray:
    """``(T, n, k)`` as ``(n, k, T)`` (a view): time along the rows.

    The computations here run robot by robot, time along contiguous rows
    when the arrays come so (``FormationSchedule.offsets``), so the leader's
    ``(T,)`` arrays broadcast along the rows; the results are handed back
    time first, as views.
    """
    return array.transpose(1, 2, 0)


def robot_velocities(
    leader: LeaderRates | LeaderMotion, offsets: Offsets
) -> RobotVelocities:
    """Reference speeds, turn rates and courses of all robots, in closed form.

    The velocity part of ``robot_references``: it needs the leader's ``v,
    dv, omega, domega`` but not its pose.

    Args:
        leader: The leader's reference at ``T`` times (``LeaderPath.rates``).
        offsets: Offsets ``(T, n, 2)`` and their derivatives at the same times.
    """
    o, do, d2o = (_robots_first(array) for array in offsets)  # (n, 2, T)
    v, dv = leader.speed, leader.accel
    w, dw = leader.turn_rate, leader.turn_accel
    w_o, dw_o, w_do = w * o, dw * o, w * do  # both components at once
    ux = v - w_o[:, 1] + do[:, 0]
    uy = w_o[:, 0] + do[:, 1]
    dux = dv - dw_o[:, 1] - w_do[:, 1] + d2o[:, 0]
    duy = dw_o[:, 0] + w_do[:, 0] + d2o[:, 1]
    speed_sq = ux**2 + uy**2
    v_r = np.sqrt(speed_sq)
    # The turn of the reference point's course, 0 where it stands still.
    turn = np.zeros_like(speed_sq)
    np.divide(ux * duy - uy * dux, speed_sq, out=turn, where=speed_sq > 0)
    return RobotVelocities(np.arctan2(uy, ux).T, v_r.T, (w + turn).T)


def _reference_poses(
    leader_pose: FloatArray, offsets: FloatArray, course: FloatArray
) -> FloatArray:
    """Poses ``(n, T, 3)``: ``p_1 + R(theta_1) o`` heading ``theta_1 + course``.

    Robots first (see ``_robots_first``); ``offsets`` is ``(T, n, 2)``,
    ``course`` ``(T, n)``.
    """
    x1, y1, theta1 = leader_pose[:, 0], leader_pose[:, 1], leader_pose[:, 2]
    cos1, sin1 = np.cos(theta1), np.sin(theta1)
    o = _robots_first(offsets)  # (n, 2, T)
    cos_o, sin_o = cos1 * o, sin1 * o
    pose = np.empty(o.shape[:1] + o.shape[2:] + (3,))
    pose[..., 0] = x1 + cos_o[:, 0] - sin_o[:, 1]
    pose[..., 1] = y1 + sin_o[:, 0] + cos_o[:, 1]
    pose[..., 2] = wrap_angle(theta1 + course.T)
    return pose


def robot_references(leader: LeaderMotion, offsets: Offsets) -> RobotReference:
    """Reference poses and velocities of all robots, in closed form.

    In the leader's reference body frame the reference point of robot ``j``
    moves with velocity ``u = (v - omega o_y + o_x', omega o_x + o_y')`` and
    ``u' = (dv - domega o_y - omega o_y' + o_x'', domega o_x + omega o_x' + o_y'')``.
    Then ``v_r = |u|``, ``theta_r = theta_1 + atan2(u_y, u_x)`` and
    ``omega_r = omega + (u_x u_y' - u_y u_x') / |u|^2``.

    Args:
        leader: The leader's reference at ``T`` times (``LeaderPath.evaluate``).
        offsets: Offsets ``(T, n, 2)`` and their derivatives at the same times.

    Returns:
        The references; row 0 is the leader's own (zero offset).
    """
    velocities = robot_velocities(leader, offsets)
    pose = _reference_poses(leader.pose, offsets.value, velocities.course)
    return RobotReference(pose.transpose(1, 0, 2), velocities.v_r, velocities.omega_r)


@dataclass(frozen=True)
class InteractionGraph:
    """Who follows whom: ``leaders[j]`` are robot ``j``'s leaders (0-based).

    Robot 0 (``R_1``) has no leader. A follower with one leader uses SBOC; with
    two, ``(i, k)``, SSOC. Leaders come earlier in the numbering, and ``R_2``
    (index 1) can only use SBOC (paper, section 2.2).
    """

    leaders: tuple[tuple[int, ...], ...]

    def __post_init__(self) -> None:
        if not self.leaders or self.leaders[0] != ():
            raise ValueError("robot R1 is the group leader and has no leaders: ()")
        for j, lead in enumerate(self.leaders[1:], start=1):
            if len(lead) not in (1, 2):
                raise ValueError(
                    f"R{j + 1} needs one leader (SBOC) or two (SSOC), got "
                    f"{[i + 1 for i in lead]}"
                )
            if any(not 0 <= i < j for i in lead) or len(set(lead)) != len(lead):
                raise ValueError(
                    f"R{j + 1}'s leaders must be distinct robots numbered before it "
                    f"(R1..R{j}), got {[i + 1 for i in lead]}"
                )
            if j == 1 and len(lead) != 1:
                raise ValueError("R2 can only use SBOC (paper, section 2.2)")

    @classmethod
    def chain(cls, n: int) -> InteractionGraph:
        """The paper's pattern: R2 SBOC on R1, ``R_j`` SSOC on ``R_{j-2}, R_{j-1}``."""
        if n < 2:
            raise ValueError(f"a formation needs at least 2 robots, got {n}")
        return cls(((), (0,)) + tuple((j - 2, j - 1) for j in range(2, n)))

    @classmethod
    def star(cls, n: int) -> InteractionGraph:
        """The built-in scenarios' default: no chain deeper than the paper's three.

        R2 SBOC on R1 and R3 SSOC on R1, R2 (the paper's three robots, so
        ``star(3) == chain(3)``), every later robot SBOC on R1. In a
        ``chain`` each follower's desired pose moves with its leaders' errors
        (an SSOC point beyond both leaders, as in ``sequential``, by twice the
        nearer one's), so errors grow down the chain; here every follower is
        at most two links from R1.
        """
        if n < 2:
            raise ValueError(f"a formation needs at least 2 robots, got {n}")
        return cls(((), (0,)) + tuple((0, 1) if j == 2 else (0,) for j in range(2, n)))

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return len(self.leaders)

    @functools.cached_property
    def first(self) -> NDArray[np.intp]:
        """``(n,)`` index of each robot's first leader (itself for ``R_1``)."""
        return _read_only(
            np.array([lead[0] if lead else 0 for lead in self.leaders], dtype=np.intp)
        )

    @functools.cached_property
    def second(self) -> NDArray[np.intp]:
        """``(n,)`` index of the second leader; the first again for SBOC."""
        return _read_only(
            np.array([lead[-1] if lead else 0 for lead in self.leaders], dtype=np.intp)
        )

    @functools.cached_property
    def is_ssoc(self) -> NDArray[np.bool_]:
        """``(n,)`` True for the SSOC followers."""
        return _read_only(np.array([len(lead) == 2 for lead in self.leaders]))

    @functools.cached_property
    def _ssoc(self) -> NDArray[np.intp]:
        """The SSOC followers' indices."""
        return _read_only(np.nonzero(self.is_ssoc)[0])

    @functools.cached_property
    def _pairs(self) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Leaders and followers of the pairs, one pass of geometry for all.

        ``(first[j], j)`` for each robot, then ``(second[j], j)`` for each
        SSOC follower.
        """
        leaders = np.concatenate((self.first, self.second[self._ssoc]))
        followers = np.concatenate((np.arange(self.n_robots), self._ssoc))
        return _read_only(leaders), _read_only(followers)


def _read_only(array: NDArray[_ScalarT]) -> NDArray[_ScalarT]:
    """``array``, made read-only (it is kept and handed out again)."""
    array.setflags(write=False)
    return array


class ReferenceTable(NamedTuple):
    """Everything about the references the simulator needs, on a time grid.

    Arrays have a leading time axis of length ``T``; ``n`` is the number of
    robots. Row 0 of the per-robot parameters (the group leader) is zero.
    """

    time: FloatArray  # (T,)
    pose: FloatArray  # (T, n, 3) reference poses
    v_r: FloatArray  # (T, n)
    omega_r: FloatArray  # (T, n)
    separation: FloatArray  # (T, n) l_ij to the first leader
    bearing: FloatArray  # (T, n) psi_ij
    deviation: FloatArray  # (T, n) beta_ij
    separation2: FloatArray  # (T, n) l_kj to the second leader (= l_ij for SBOC)
    side: FloatArray  # (T, n) SSOC side: reference_sine of R_i -> R_k, R_i -> R_j


def reference_table(
    leader: LeaderMotion, offsets: Offsets, graph: InteractionGraph, time: FloatArray
) -> ReferenceTable:
    """The references and the desired formation parameters of every pair.

    For the pair ``(i, j)``: ``d = R(theta_i)^T (p_j - p_i)``, ``l_ij = |d|``,
    ``psi_ij = atan2(d_y, d_x)``, ``beta_ij = theta_i - theta_j``, all on the
    references (the paper's section 2; the conventions of ``docs/env.md``).
    """
    velocities = robot_velocities(leader, offsets)
    return _formation_table(leader.pose, offsets, velocities, graph, time)


def path_reference_table(
    path: LeaderPath,
    schedule: FormationSchedule,
    graph: InteractionGraph,
    time: FloatArray,
    limits: InputLimits | None = None,
    scenario: str = "scenario",
) -> ReferenceTable:
    """``reference_table`` of a path and schedule on ``time``, checked on the way.

    With ``limits``, the robots' reference velocities are checked against
    them (``check_reference_limits``) before the leader's position is
    integrated, so a refused path costs little; then every step's
    displacement.

    Raises:
        LimitViolation: as ``check_reference_limits``.
    """
    rates = path.rates(time)
    offsets = schedule.offsets(time)
    velocities = robot_velocities(rates, offsets)
    if limits is not None:
        _check_limits(time, velocities.v_r, velocities.omega_r, limits, scenario)
    table = _formation_table(path.pose(time), offsets, velocities, graph, time)
    if limits is not None:
        _check_steps(table.time, table.pose, limits, scenario)
    return table


def _formation_table(
    leader_pose: FloatArray,
    offsets: Offsets,
    velocities: RobotVelocities,
    graph: InteractionGraph,
    time: FloatArray,
) -> ReferenceTable:
    """The table of ``reference_table`` from the robots' reference velocities."""
    pose = _reference_poses(leader_pose, offsets.value, velocities.course)  # (n, T, 3)
    # Every pair (i, j) and, for the SSOC followers, (k, j) in one pass; the
    # second leader and the side only exist for the SSOC followers (for the
    # others l_kj is l_ij and the side 0).
    n, ssoc = graph.n_robots, graph._ssoc
    leaders, followers = graph._pairs
    lead, follow = pose[leaders], pose[followers]  # (n + m, T, 3)
    lengths, bearings, deviations = formation_parameters(lead, follow)
    separation, bearing, deviation = lengths[:n], bearings[:n], deviations[:n]
    separation2 = separation.copy()
    separation2[ssoc] = lengths[n:]
    side = np.zeros(separation.shape)
    if ssoc.size:
        side[ssoc] = reference_sine(lead[ssoc], lead[n:], follow[n:])
    return ReferenceTable(
        time=time,
        pose=pose.transpose(1, 0, 2),
        v_r=velocities.v_r,
        omega_r=velocities.omega_r,
        separation=separation.T,
        bearing=bearing.T,
        deviation=deviation.T,
        separation2=separation2.T,
        side=side.T,
    )


class LimitViolation(ValueError):
    """A scenario whose references do not respect the input limits (22)."""


MIN_REFERENCE_SPEED = 1e-3
"""Reference speeds below this (m/s) leave the reference heading undefined."""


def check_reference_limits(
    table: ReferenceTable, limits: InputLimits, scenario: str = "scenario"
) -> None:
    """Refuse references that a unicycle within ``limits`` cannot follow.

    The velocities are checked on the grid, and so is every step's
    displacement: a reference point that moves more than ``v_max dt`` in one
    step (a formation switch shorter than a step, say) breaks (22) between
    the grid's times, where its velocities are not seen.

    Raises:
        LimitViolation: naming the robot, the time and by how much the
            reference leaves the limits (the paper, section 3.2: otherwise the
            terminal region (19) does not exist).
    """
    _check_limits(table.time, table.v_r, table.omega_r, limits, scenario)
    _check_steps(table.time, table.pose, limits, scenario)


def _check_limits(
    time: FloatArray,
    v_r: FloatArray,
    omega_r: FloatArray,
    limits: InputLimits,
    scenario: str,
) -> None:
    """``check_reference_limits`` on the ``(T, n)`` reference velocities."""
    v_low, v_high = _extremes(v_r)
    omega_low, omega_high = _extremes(omega_r)
    checks = (
        ("v_r", v_r, v_high, limits.v_max, 1.0, "above v_max"),
        (
            "v_r",
            v_r,
            v_low,
            MIN_REFERENCE_SPEED,
            -1.0,
            "too slow: its heading is undefined",
        ),
        ("omega_r", omega_r, omega_high, limits.omega_max, 1.0, "above omega_max"),
        ("omega_r", omega_r, omega_low, limits.omega_min, -1.0, "below omega_min"),
    )
    for name, values, extreme, bound, sense, what in checks:
        # The extreme on the bound's side is out if any value is.
        if not sense * (extreme - bound) > 0:
            continue
        excess = sense * (values - bound)
        k, j = np.unravel_index(np.argmax(excess), excess.shape)
        raise LimitViolation(
            f"{scenario}: robot R{j + 1}'s reference {name} = {values[k, j]:.4f} "
            f"at t = {time[k]:.2f} s is {what} (bound {bound:.4f}) by "
            f"{excess[k, j]:.4f}; the input limits (22) are v in "
            f"[{limits.v_min}, {limits.v_max}] m/s, omega in "
            f"[{limits.omega_min}, {limits.omega_max}] rad/s, and a reference "
            f"needs v_r >= {MIN_REFERENCE_SPEED} m/s"
        )


STEP_ROUND_OFF = 1e-9
"""The relative slack on ``v_max dt`` of ``_check_steps`` (round-off only)."""


def _check_steps(
    time: FloatArray, pose: FloatArray, limits: InputLimits, scenario: str
) -> None:
    """Refuse a reference that moves further in one step than ``v_max`` allows.

    The reference velocities are seen on the grid only; between two times
    a reference point can still jump (a switch of shape within one step),
    which no unicycle within (22) follows: it covers at most ``v_max dt``.

    Raises:
        LimitViolation: naming the robot, the step and the distance.
    """
    if len(time) < 2:
        return
    gap = np.diff(pose[..., :2], axis=0)  # (T - 1, n, 2)
    reach = limits.v_max * np.diff(time)[:, None] * (1.0 + STEP_ROUND_OFF)
    excess = gap[..., 0] ** 2 + gap[..., 1] ** 2 - reach**2  # squares: no root
    if not excess.max(initial=-np.inf) > 0:
        return
    k, j = np.unravel_index(np.argmax(excess), excess.shape)
    dt = time[k + 1] - time[k]
    moved = float(np.hypot(*gap[k, j]))
    raise LimitViolation(
        f"{scenario}: robot R{j + 1}'s reference moves {moved:.4f} m from t = "
        f"{time[k]:.2f} s to {time[k + 1]:.2f} s, {moved / (limits.v_max * dt):.1f} "
        f"times v_max dt = {limits.v_max * dt:.4f} m: no unicycle within the "
        "input limits (22) follows it (is a formation switch or a turn shorter "
        f"than a few steps of {dt:g} s?)"
    )


def _extremes(values: FloatArray) -> tuple[float, float]:
    """The smallest and the largest of ``values``, NaN ignored (+-inf if none)."""
    low = np.fmin.reduce(values, axis=None, initial=np.inf)
    high = np.fmax.reduce(values, axis=None, initial=-np.inf)
    return float(low), float(high)
