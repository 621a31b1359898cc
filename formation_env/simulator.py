"""Batched simulation of leader-follower formations on arrays ``(B, n, ...)``.

``B`` formations of ``n`` robots step at once: the exact unicycle step (1),
the desired poses from the leaders' actual poses (SBOC (4), SSOC), the
Kanayama errors (5) and the stage cost (13), each as a few numpy calls over
all robots. ``FormationEnv`` is this simulator at ``B = 1``.

Each formation follows one of ``S`` reference tables (``table_index``), so
formations that share a scenario share its table.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .control import PAPER_GAINS, RHLFGains, rhlf_feedback
from .geometry import formation_parameters, sboc_desired_pose, ssoc_desired_position
from .reference import InteractionGraph, ReferenceTable
from .tracking import PAPER_WEIGHTS, CostWeights, kanayama_error, stage_cost
from .unicycle import PAPER_LIMITS, FloatArray, InputLimits, unicycle_step

LEADER_MODES = ("rhlf", "ideal", "agent")
"""How ``R_1`` moves: the RH-LF law on its reference, exactly on it, or by an agent."""


class Tracking(NamedTuple):
    """The tracking state of every robot at the current step."""

    desired: FloatArray  # (B, n, 3) desired poses
    error: FloatArray  # (B, n, 3) Kanayama errors (5)
    observation: FloatArray  # (B, n, 5) x_e, y_e, theta_e, v_r, omega_r
    cost: FloatArray  # (B, n) stage cost L (13)


def stack_tables(
    tables: Sequence[ReferenceTable],
) -> tuple[ReferenceTable, NDArray[np.intp]]:
    """Stack tables of possibly different lengths to ``(S, T_max, ...)``.

    Shorter tables are padded with their last row. Returns the stacked table
    and each table's number of steps (``T - 1``).
    """
    length = max(t.time.shape[0] for t in tables)

    def pad(a: FloatArray) -> FloatArray:
        extra = length - a.shape[0]
        return np.concatenate((a, np.repeat(a[-1:], extra, axis=0))) if extra else a

    stacked = ReferenceTable(
        *(np.stack([pad(a) for a in field]) for field in zip(*tables, strict=True))
    )
    steps = np.array([t.time.shape[0] - 1 for t in tables], dtype=np.intp)
    return stacked, steps


class FormationSimulator:
    """``B`` formations of ``n`` robots, stepped together.

    Args:
        tables: ``S`` reference tables (all with the same ``n``).
        graphs: The interaction graph of each table.
        dt: Control period in s.
        limits: Input limits (22); every action is clipped to them.
        weights: Stage-cost weights (13).
        leader: One of ``LEADER_MODES``.
        leader_gains: The RH-LF law's parameters for ``leader="rhlf"``.
    """

    def __init__(
        self,
        tables: Sequence[ReferenceTable],
        graphs: Sequence[InteractionGraph],
        *,
        dt: float = 0.1,
        limits: InputLimits = PAPER_LIMITS,
        weights: CostWeights = PAPER_WEIGHTS,
        leader: str = "rhlf",
        leader_gains: RHLFGains = PAPER_GAINS,
    ) -> None:
        if leader not in LEADER_MODES:
            raise ValueError(f"leader must be one of {LEADER_MODES}, got {leader!r}")
        if len(tables) != len(graphs) or not tables:
            raise ValueError("need one interaction graph per reference table")
        self.dt = float(dt)
        self.limits = limits
        self.weights = weights
        self.leader = leader
        self.leader_gains = leader_gains
        self.table, self.table_steps = stack_tables(tables)
        self.first = np.stack([g.first for g in graphs])  # (S, n)
        self.second = np.stack([g.second for g in graphs])  # (S, n)
        self.is_ssoc = np.stack([g.is_ssoc for g in graphs])  # (S, n)
        self.n_robots = int(self.first.shape[1])
        self.poses = np.zeros((0, self.n_robots, 3))
        self.step_index = np.zeros(0, dtype=np.intp)
        self.table_index = np.zeros(0, dtype=np.intp)
        self.tracking = self._track()

    @property
    def batch_size(self) -> int:
        """Number of formations ``B``."""
        return int(self.poses.shape[0])

    @property
    def time(self) -> FloatArray:
        """``(B,)`` current time of each formation in s."""
        return self.table.time[self.table_index, self.step_index]

    @property
    def num_steps(self) -> NDArray[np.intp]:
        """``(B,)`` episode length of each formation in steps."""
        return self.table_steps[self.table_index]

    def row(self, name: str) -> FloatArray:
        """Field ``name`` of the reference table at each formation's step."""
        return getattr(self.table, name)[self.table_index, self.step_index]

    def reset(
        self, poses: FloatArray, table_index: NDArray[np.intp] | None = None
    ) -> Tracking:
        """Start ``B = len(poses)`` formations at step 0 from ``poses (B, n, 3)``."""
        poses = np.array(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (self.n_robots, 3):
            raise ValueError(
                f"poses must have shape (B, {self.n_robots}, 3), got {poses.shape}"
            )
        batch = poses.shape[0]
        index = (
            np.zeros(batch, dtype=np.intp)
            if table_index is None
            else np.asarray(table_index)
        )
        if index.shape != (batch,) or np.any(
            (index < 0) | (index >= self.first.shape[0])
        ):
            raise ValueError(
                f"table_index must be {batch} indices in [0, {self.first.shape[0]})"
            )
        self.poses, self.table_index = poses, index.astype(np.intp)
        self.step_index = np.zeros(batch, dtype=np.intp)
        if self.leader == "ideal":
            self.poses[:, 0] = self.row("pose")[:, 0]
        self.tracking = self._track()
        return self.tracking

    def leader_action(self) -> FloatArray:
        """``(B, 2)`` the RH-LF law's action for ``R_1`` on its own observation."""
        return rhlf_feedback(self.tracking.observation[:, 0], self.leader_gains).action

    def step(
        self, actions: FloatArray
    ) -> tuple[Tracking, FloatArray, NDArray[np.bool_]]:
        """Apply ``(B, n, 2)`` actions for one ``dt``, clipped to (22).

        Row 0 (the group leader) is ignored unless ``leader="agent"``.

        Returns:
            The new tracking state, the applied actions ``(B, n, 2)`` and
            ``(B, n)`` flags of the actions that were clipped.
        """
        applied = np.clip(actions, self.limits.low, self.limits.high)
        clipped = np.any(applied != actions, axis=-1)
        if self.leader == "rhlf":
            applied[:, 0] = self.leader_action()
            clipped[:, 0] = False
        elif self.leader == "ideal":
            applied[:, 0, 0] = self.row("v_r")[:, 0]
            applied[:, 0, 1] = self.row("omega_r")[:, 0]
            clipped[:, 0] = False
        self.poses = unicycle_step(self.poses, applied, self.dt)
        self.step_index = np.minimum(self.step_index + 1, self.num_steps)
        if self.leader == "ideal":
            self.poses[:, 0] = self.row("pose")[:, 0]
        self.tracking = self._track()
        return self.tracking, applied, clipped

    def leaders(self) -> tuple[FloatArray, FloatArray]:
        """``(B, n, 3)`` actual poses of every robot's first and second leader."""
        first = self.first[self.table_index][..., None]
        second = self.second[self.table_index][..., None]
        return (
            np.take_along_axis(self.poses, first, axis=1),
            np.take_along_axis(self.poses, second, axis=1),
        )

    def _track(self) -> Tracking:
        poses = self.poses
        if poses.shape[0] == 0:
            empty = np.zeros((0, self.n_robots))
            return Tracking(poses, poses, np.zeros((0, self.n_robots, 5)), empty)
        ref_pose = self.row("pose")
        separation = self.row("separation")
        lead_i, lead_k = self.leaders()
        desired = sboc_desired_pose(
            lead_i, separation, self.row("bearing"), self.row("deviation")
        )
        ssoc = ssoc_desired_position(
            lead_i,
            lead_k,
            separation,
            self.row("separation2"),
            self.row("side"),
            desired,
        )
        is_ssoc = self.is_ssoc[self.table_index][..., None]
        desired[..., :2] = np.where(is_ssoc, ssoc, desired[..., :2])
        desired[:, 0] = ref_pose[:, 0]
        error = kanayama_error(poses, desired)
        observation = np.concatenate(
            (error, self.row("v_r")[..., None], self.row("omega_r")[..., None]), axis=-1
        )
        return Tracking(desired, error, observation, stage_cost(error, self.weights))

    def formation(self) -> tuple[FloatArray, FloatArray]:
        """Actual and desired ``(B, n, 4)`` ``(l_ij, psi_ij, beta_ij, l_kj)``."""
        lead_i, lead_k = self.leaders()
        actual = np.stack(
            formation_parameters(lead_i, self.poses)
            + (formation_parameters(lead_k, self.poses)[0],),
            -1,
        )
        desired = np.stack(
            [
                self.row(name)
                for name in ("separation", "bearing", "deviation", "separation2")
            ],
            -1,
        )
        return actual, desired
