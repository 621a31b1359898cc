"""Batched simulation of leader-follower formations on arrays ``(B, n, ...)``.

``B`` formations of ``n`` robots step at once: the exact unicycle step (1),
the desired poses from the leaders' actual poses (SBOC (4), SSOC), the
Kanayama errors (5) and the stage cost (13), each as a few numpy calls over
all robots. ``FormationEnv`` is this simulator at ``B = 1``;
``BatchedFormationEnv`` (``formation_env.batch``) runs it at any ``B``.

Each formation follows one of ``S`` reference tables (``table_index``), so
formations that share a scenario share its table; a table can be replaced
(``set_table``) when a formation starts a new episode of a randomized
scenario. The tables are packed into one array ``(S, T, n, F)`` so that one
gather per step fetches every formation's reference row.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .control import PAPER_GAINS, RHLFGains, rhlf_action
from .geometry import formation_parameters, sboc_desired_pose, ssoc_desired_position
from .reference import InteractionGraph, ReferenceTable
from .scenarios import Scenario, get_scenario
from .tracking import PAPER_WEIGHTS, CostWeights, kanayama_error, stage_cost
from .unicycle import PAPER_LIMITS, FloatArray, InputLimits, unicycle_step

CLIP_TOLERANCE = 1e-6
"""Actions beyond the limits (22) by at most this much are not flagged as clipped."""

LEADER_MODES = ("rhlf", "ideal", "agent")
"""How ``R_1`` moves: the RH-LF law on its reference, exactly on it, or by an agent."""

TABLE_FIELDS = (
    "x",
    "y",
    "theta",
    "v_r",
    "omega_r",
    "separation",
    "bearing",
    "deviation",
    "separation2",
    "side",
)
"""The per-robot columns of the packed reference store, in order."""

_POSE, _VEL = slice(0, 3), slice(3, 5)
_V_R, _OMEGA_R, _SEP, _BEAR, _DEV, _SEP2, _SIDE = range(3, 10)
_COLUMN = {
    "v_r": _V_R,
    "omega_r": _OMEGA_R,
    "separation": _SEP,
    "bearing": _BEAR,
    "deviation": _DEV,
    "separation2": _SEP2,
    "side": _SIDE,
}


class Tracking(NamedTuple):
    """The tracking state of every robot at the current step."""

    desired: FloatArray  # (B, n, 3) desired poses
    error: FloatArray  # (B, n, 3) Kanayama errors (5)
    observation: FloatArray  # (B, n, 5) x_e, y_e, theta_e, v_r, omega_r
    cost: FloatArray  # (B, n) stage cost L (13)


def pack_table(table: ReferenceTable) -> FloatArray:
    """One reference table as ``(T, n, F)`` columns ``TABLE_FIELDS``."""
    return np.concatenate(
        (
            table.pose,
            np.stack(
                (
                    table.v_r,
                    table.omega_r,
                    table.separation,
                    table.bearing,
                    table.deviation,
                    table.separation2,
                    table.side,
                ),
                axis=-1,
            ),
        ),
        axis=-1,
    )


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

    The arrays of the current state (``poses``, ``tracking``) are replaced or
    overwritten by the next ``step``: copy them to keep them.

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
        self.poses = np.zeros((0, graphs[0].n_robots, 3))
        self.step_index = np.zeros(0, dtype=np.intp)
        self.table_index = np.zeros(0, dtype=np.intp)
        self._low, self._high = limits.low, limits.high
        self.n_robots = int(graphs[0].n_robots)
        length = max(t.time.shape[0] for t in tables)
        self._packed = np.empty((0, length, self.n_robots, len(TABLE_FIELDS)))
        self._time = np.zeros((0, length))
        self.table_steps = np.zeros(0, dtype=np.intp)
        self.first = np.zeros((0, self.n_robots), dtype=np.intp)
        self.second = np.zeros((0, self.n_robots), dtype=np.intp)
        self.is_ssoc = np.zeros((0, self.n_robots), dtype=bool)
        for table, graph in zip(tables, graphs, strict=True):
            self.add_table(table, graph)
        self._set_slots()
        self.tracking = self._track_all()

    # ------------------------------------------------------------- tables

    @property
    def n_tables(self) -> int:
        """Number of reference tables ``S``."""
        return int(self._packed.shape[0])

    def add_table(self, table: ReferenceTable, graph: InteractionGraph) -> int:
        """Append a reference table; returns its index."""
        index = self.n_tables
        n = self.n_robots
        self._packed = np.concatenate(
            (self._packed, np.zeros((1,) + self._packed.shape[1:]))
        )
        self._time = np.concatenate((self._time, np.zeros((1, self._time.shape[1]))))
        self.table_steps = np.append(self.table_steps, 0)
        self.first = np.concatenate((self.first, np.zeros((1, n), dtype=np.intp)))
        self.second = np.concatenate((self.second, np.zeros((1, n), dtype=np.intp)))
        self.is_ssoc = np.concatenate((self.is_ssoc, np.zeros((1, n), dtype=bool)))
        self.set_table(index, table, graph)
        return index

    def set_table(
        self, index: int, table: ReferenceTable, graph: InteractionGraph
    ) -> None:
        """Replace table ``index`` (formations on it see the new one at once)."""
        if graph.n_robots != self.n_robots or table.pose.shape[1] != self.n_robots:
            raise ValueError(
                f"every table needs {self.n_robots} robots, got {graph.n_robots}"
            )
        rows = table.time.shape[0]
        length = self._packed.shape[1]
        if rows > length:  # grow the store: pad every table with its last row
            extra = np.repeat(self._packed[:, -1:], rows - length, axis=1)
            self._packed = np.concatenate((self._packed, extra), axis=1)
            times = np.repeat(self._time[:, -1:], rows - length, axis=1)
            self._time = np.concatenate((self._time, times), axis=1)
        packed = pack_table(table)
        self._packed[index, :rows] = packed
        self._packed[index, rows:] = packed[-1]
        self._time[index, :rows] = table.time
        self._time[index, rows:] = table.time[-1]
        self.table_steps[index] = rows - 1
        self.first[index] = graph.first
        self.second[index] = graph.second
        self.is_ssoc[index] = graph.is_ssoc
        if self.poses.shape[0]:
            self._set_slots()

    @property
    def table(self) -> ReferenceTable:
        """The stacked tables ``(S, T_max, ...)`` (views of the packed store)."""
        p = self._packed
        return ReferenceTable(
            self._time,
            p[..., _POSE],
            *(p[..., k] for k in range(3, len(TABLE_FIELDS))),
        )

    # -------------------------------------------------------------- state

    @property
    def batch_size(self) -> int:
        """Number of formations ``B``."""
        return int(self.poses.shape[0])

    @property
    def time(self) -> FloatArray:
        """``(B,)`` current time of each formation in s."""
        return self._time[self.table_index, self.step_index]

    @property
    def num_steps(self) -> NDArray[np.intp]:
        """``(B,)`` episode length of each formation in steps."""
        return self.table_steps[self.table_index]

    def row(self, name: str) -> FloatArray:
        """Field ``name`` of the reference table at each formation's step."""
        rows = self.current_rows
        if name == "pose":
            return rows[..., _POSE]
        if name == "time":
            return self.time
        return rows[..., _COLUMN[name]]

    def reset(self, poses: ArrayLike, table_index: ArrayLike | None = None) -> Tracking:
        """Start ``B = len(poses)`` formations at step 0 from ``poses (B, n, 3)``."""
        poses = self._check_poses(poses)
        batch = poses.shape[0]
        self.poses = poses
        self.table_index = self._check_index(table_index, batch)
        self.step_index = np.zeros(batch, dtype=np.intp)
        self._set_slots()
        if self.leader == "ideal":
            self.poses[:, 0] = self._packed[self.table_index, 0, 0, _POSE]
        self.tracking = self._track_all()
        return self.tracking

    def reset_slots(
        self,
        slots: ArrayLike,
        poses: ArrayLike,
        table_index: ArrayLike | None = None,
    ) -> Tracking:
        """Restart formations ``slots`` at step 0 from ``poses (k, n, 3)``.

        The other formations keep their state; the tracking state of the
        restarted ones is recomputed.
        """
        slots = np.asarray(slots, dtype=np.intp)
        poses = self._check_poses(poses)
        if slots.ndim != 1 or poses.shape[0] != slots.size:
            raise ValueError("need one (n, 3) start pose per slot")
        if table_index is not None:
            self.table_index[slots] = self._check_index(table_index, slots.size)
        self.poses[slots] = poses
        self.step_index[slots] = 0
        self._set_slots()
        if self.leader == "ideal":
            self.poses[slots, 0] = self._packed[self.table_index[slots], 0, 0, _POSE]
        sub = self._track(slots)
        for full, part in zip(self.tracking, sub, strict=True):
            full[slots] = part
        self.current_rows = self._rows()
        return self.tracking

    def leader_action(self) -> FloatArray:
        """``(B, 2)`` the RH-LF law's action for ``R_1`` on its own observation."""
        return rhlf_action(self.tracking.observation[:, 0], self.leader_gains)

    def step(
        self, actions: FloatArray
    ) -> tuple[Tracking, FloatArray, NDArray[np.bool_]]:
        """Apply ``(B, n, 2)`` actions for one ``dt``, clipped to (22).

        Row 0 (the group leader) is ignored unless ``leader="agent"``.

        Returns:
            The new tracking state, the applied actions ``(B, n, 2)`` and
            ``(B, n)`` flags of the actions that were clipped.
        """
        applied = np.minimum(actions, self._high)
        np.maximum(applied, self._low, out=applied)
        # Round-off is not clipping: float32(0.6) of the action Box, or the
        # normalized +1 mapped to 0.6 + 1 ulp, are on the limit.
        excess = np.abs(np.subtract(applied, actions))
        clipped = np.logical_or(
            excess[..., 0] > CLIP_TOLERANCE, excess[..., 1] > CLIP_TOLERANCE
        )
        if self.leader == "rhlf":
            rhlf_action(
                self.tracking.observation[:, 0], self.leader_gains, out=applied[:, 0]
            )
            clipped[:, 0] = False
        elif self.leader == "ideal":
            applied[:, 0] = self.current_rows[:, 0, _VEL]
            clipped[:, 0] = False
        unicycle_step(self.poses, applied, self.dt, out=self.poses)
        self.step_index += 1
        np.minimum(self.step_index, self._slot_steps, out=self.step_index)
        if self.leader == "ideal":
            self.poses[:, 0] = self._rows()[:, 0, _POSE]
        self.tracking = self._track_all()
        return self.tracking, applied, clipped

    def leaders(self) -> tuple[FloatArray, FloatArray]:
        """``(B, n, 3)`` actual poses of every robot's first and second leader."""
        lead = self.poses.reshape(-1, 3)[self._lead_flat]
        return lead[0], lead[1]

    def formation(self) -> tuple[FloatArray, FloatArray]:
        """Actual and desired ``(B, n, 4)`` ``(l_ij, psi_ij, beta_ij, l_kj)``."""
        poses = self.poses
        lead = poses.reshape(-1, 3)[self._lead_flat]  # (2, B, n, 3)
        params = np.empty(lead.shape)
        formation_parameters(lead, poses, out=params)
        actual = np.empty(poses.shape[:-1] + (4,))
        actual[..., :3] = params[0]
        actual[..., 3] = params[1, ..., 0]
        return actual, self.current_rows[..., _SEP:_SIDE]

    # ------------------------------------------------------------ helpers

    def _check_poses(self, poses: ArrayLike) -> FloatArray:
        poses = np.array(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (self.n_robots, 3):
            raise ValueError(
                f"poses must have shape (B, {self.n_robots}, 3), got {poses.shape}"
            )
        return poses

    def _check_index(self, table_index: ArrayLike | None, batch: int) -> NDArray:
        index = (
            np.zeros(batch, dtype=np.intp)
            if table_index is None
            else np.asarray(table_index)
        )
        if index.shape != (batch,) or np.any((index < 0) | (index >= self.n_tables)):
            raise ValueError(
                f"table_index must be {batch} indices in [0, {self.n_tables})"
            )
        return index.astype(np.intp)

    def _set_slots(self) -> None:
        """Per-formation constants: flat indices of every robot's two leaders."""
        batch = self.poses.shape[0]
        base = (np.arange(batch, dtype=np.intp) * self.n_robots)[:, None]
        self._lead_flat = np.stack(
            (
                self.first[self.table_index] + base,
                self.second[self.table_index] + base,
            )
        )
        self._ssoc = self.is_ssoc[self.table_index][..., None]  # (B, n, 1)
        self._any_ssoc = bool(self._ssoc.any())
        self._slot_steps = self.table_steps[self.table_index]

    def _rows(self) -> FloatArray:
        return self._packed[self.table_index, self.step_index]

    def _track_all(self) -> Tracking:
        self.current_rows = self._rows()
        if self.poses.shape[0] == 0:
            n = self.n_robots
            return Tracking(
                np.zeros((0, n, 3)),
                np.zeros((0, n, 3)),
                np.zeros((0, n, 5)),
                np.zeros((0, n)),
            )
        return self._track(None)

    def _track(self, slots: NDArray[np.intp] | None) -> Tracking:
        """The tracking state of all formations, or of ``slots`` only."""
        if slots is None:
            poses, rows = self.poses, self.current_rows
            lead_flat, ssoc = self._lead_flat, self._ssoc
        else:
            poses = self.poses[slots]
            rows = self._packed[self.table_index[slots], self.step_index[slots]]
            local = (np.arange(slots.size, dtype=np.intp) - slots) * self.n_robots
            lead_flat = self._lead_flat[:, slots] + local[:, None]
            ssoc = self._ssoc[slots]
        lead = poses.reshape(-1, 3)[lead_flat]  # (2, B, n, 3) first, second leader
        separation = rows[..., _SEP]
        desired = sboc_desired_pose(
            lead[0], separation, rows[..., _BEAR], rows[..., _DEV]
        )
        if self._any_ssoc:
            ssoc_xy = ssoc_desired_position(
                lead[0],
                lead[1],
                separation,
                rows[..., _SEP2],
                rows[..., _SIDE],
                desired,
            )
            np.copyto(desired[..., :2], ssoc_xy, where=ssoc)
        desired[:, 0] = rows[:, 0, _POSE]
        observation = np.empty(poses.shape[:-1] + (5,))
        error = kanayama_error(poses, desired, out=observation[..., :3])
        observation[..., 3:] = rows[..., _VEL]
        return Tracking(desired, error, observation, stage_cost(error, self.weights))


# --------------------------------------------------------------- episodes


class EpisodeSource:
    """Where each episode's scenario, reference table and start poses come from.

    One scenario with its options, on one time grid. ``draw(rng)`` is the
    order of draws of ``FormationEnv.reset``: a randomized scenario is built
    from ``rng``, then the start poses are drawn from it. A fixed scenario is
    built (and its reference checked against (22)) once.

    Args:
        scenario: A name from ``formation_env.SCENARIOS``.
        options: The scenario's options.
        dt: Control period in s.
        limits: Input limits (22).
    """

    def __init__(
        self,
        scenario: str,
        options: Mapping[str, Any],
        dt: float,
        limits: InputLimits,
    ) -> None:
        self.spec = get_scenario(scenario)
        unknown = sorted(set(options) - set(self.spec.options))
        if unknown:
            raise ValueError(
                f"unknown option(s) {unknown} for scenario {scenario!r}; the "
                f"scenario's options are {sorted(self.spec.options)}"
            )
        self.name = scenario
        self.options = dict(options)
        self.dt = float(dt)
        self.limits = limits
        # Build once: checks the options and, for fixed scenarios, the limits (22).
        self.first = self.spec.build(np.random.default_rng(0), self.options)
        self.fixed: tuple[Scenario, ReferenceTable] | None = None
        if not self.spec.randomized:
            self.fixed = (self.first, self.first.reference(self.dt, self.limits))

    @property
    def randomized(self) -> bool:
        """Whether every episode draws a new scenario."""
        return self.fixed is None

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return self.first.n_robots

    def scenario(self, rng: np.random.Generator) -> tuple[Scenario, ReferenceTable]:
        """The episode's scenario and reference table (drawn if randomized)."""
        if self.fixed is not None:
            return self.fixed
        scenario = self.spec.build(rng, self.options)
        return scenario, scenario.reference(self.dt, self.limits)

    def draw(
        self, rng: np.random.Generator
    ) -> tuple[Scenario, ReferenceTable, FloatArray]:
        """Scenario, table and ``(n, 3)`` start poses of a new episode."""
        scenario, table = self.scenario(rng)
        return scenario, table, scenario.start_poses(table, rng)
