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

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .geometry import formation_parameters, reference_side
from .path import LeaderMotion
from .shapes import Offsets
from .unicycle import FloatArray, InputLimits, wrap_angle


class RobotReference(NamedTuple):
    """Reference of every robot: ``pose (T, n, 3)``, ``v_r, omega_r (T, n)``."""

    pose: FloatArray
    v_r: FloatArray
    omega_r: FloatArray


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
    o, do, d2o = offsets.value, offsets.rate, offsets.accel
    v = leader.speed[:, None]
    dv = leader.accel[:, None]
    w = leader.turn_rate[:, None]
    dw = leader.turn_accel[:, None]
    ux = v - w * o[..., 1] + do[..., 0]
    uy = w * o[..., 0] + do[..., 1]
    dux = dv - dw * o[..., 1] - w * do[..., 1] + d2o[..., 0]
    duy = dw * o[..., 0] + w * do[..., 0] + d2o[..., 1]
    speed_sq = ux**2 + uy**2
    v_r = np.sqrt(speed_sq)
    with np.errstate(divide="ignore", invalid="ignore"):
        omega_r = w + np.where(speed_sq > 0, (ux * duy - uy * dux) / speed_sq, 0.0)

    theta1 = leader.pose[:, None, 2]
    cos1, sin1 = np.cos(theta1), np.sin(theta1)
    pose = np.empty(o.shape[:-1] + (3,))
    pose[..., 0] = leader.pose[:, None, 0] + cos1 * o[..., 0] - sin1 * o[..., 1]
    pose[..., 1] = leader.pose[:, None, 1] + sin1 * o[..., 0] + cos1 * o[..., 1]
    pose[..., 2] = wrap_angle(theta1 + np.arctan2(uy, ux))
    return RobotReference(pose, v_r, omega_r)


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

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return len(self.leaders)

    @property
    def first(self) -> NDArray[np.intp]:
        """``(n,)`` index of each robot's first leader (itself for ``R_1``)."""
        return np.array(
            [lead[0] if lead else 0 for lead in self.leaders], dtype=np.intp
        )

    @property
    def second(self) -> NDArray[np.intp]:
        """``(n,)`` index of the second leader; the first again for SBOC."""
        return np.array(
            [lead[-1] if lead else 0 for lead in self.leaders], dtype=np.intp
        )

    @property
    def is_ssoc(self) -> NDArray[np.bool_]:
        """``(n,)`` True for the SSOC followers."""
        return np.array([len(lead) == 2 for lead in self.leaders])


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
    side: FloatArray  # (T, n) SSOC side of R_i -> R_k: +1, -1, or 0 if collinear


def reference_table(
    leader: LeaderMotion, offsets: Offsets, graph: InteractionGraph, time: FloatArray
) -> ReferenceTable:
    """The references and the desired formation parameters of every pair.

    For the pair ``(i, j)``: ``d = R(theta_i)^T (p_j - p_i)``, ``l_ij = |d|``,
    ``psi_ij = atan2(d_y, d_x)``, ``beta_ij = theta_i - theta_j``, all on the
    references (DESIGN.md section 2).
    """
    ref = robot_references(leader, offsets)
    first, second = graph.first, graph.second
    lead_i, lead_k = ref.pose[:, first], ref.pose[:, second]
    separation, bearing, deviation = formation_parameters(lead_i, ref.pose)
    separation2, _, _ = formation_parameters(lead_k, ref.pose)
    side = np.where(graph.is_ssoc, reference_side(lead_i, lead_k, ref.pose), 0.0)
    return ReferenceTable(
        time=time,
        pose=ref.pose,
        v_r=ref.v_r,
        omega_r=ref.omega_r,
        separation=separation,
        bearing=bearing,
        deviation=deviation,
        separation2=separation2,
        side=side,
    )


class LimitViolation(ValueError):
    """A scenario whose references do not respect the input limits (22)."""


MIN_REFERENCE_SPEED = 1e-3
"""Reference speeds below this (m/s) leave the reference heading undefined."""


def check_reference_limits(
    table: ReferenceTable, limits: InputLimits, scenario: str = "scenario"
) -> None:
    """Refuse references that a unicycle within ``limits`` cannot follow.

    Raises:
        LimitViolation: naming the robot, the time and by how much the
            reference leaves the limits (the paper, section 3.2: otherwise the
            terminal region (19) does not exist).
    """
    checks = (
        ("v_r", table.v_r, limits.v_max, 1.0, "above v_max"),
        (
            "v_r",
            table.v_r,
            MIN_REFERENCE_SPEED,
            -1.0,
            "too slow: its heading is undefined",
        ),
        ("omega_r", table.omega_r, limits.omega_max, 1.0, "above omega_max"),
        ("omega_r", table.omega_r, limits.omega_min, -1.0, "below omega_min"),
    )
    for name, values, bound, sense, what in checks:
        excess = sense * (values - bound)
        if np.any(excess > 0):
            k, j = np.unravel_index(np.argmax(excess), excess.shape)
            raise LimitViolation(
                f"{scenario}: robot R{j + 1}'s reference {name} = {values[k, j]:.4f} "
                f"at t = {table.time[k]:.2f} s is {what} (bound {bound:.4f}) by "
                f"{excess[k, j]:.4f}; the input limits (22) are v in "
                f"[{limits.v_min}, {limits.v_max}] m/s, omega in "
                f"[{limits.omega_min}, {limits.omega_max}] rad/s, and a reference "
                f"needs v_r >= {MIN_REFERENCE_SPEED} m/s"
            )
