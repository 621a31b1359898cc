"""Batched simulation of leader-follower formations on arrays ``(B, n, ...)``.

``B`` formations of ``n`` robots step at once: the exact unicycle step (1),
the desired poses from the leaders' actual poses (SBOC (4), SSOC), the
Kanayama errors (5) and the stage cost (13), each a loop over all robots
in a compiled kernel (``formation_env.kernels``). ``FormationEnv`` is this
simulator at ``B = 1``; ``BatchedFormationEnv`` (``formation_env.batch``)
runs it at any ``B``.

Each formation follows one of ``S`` reference tables (``table_index``), so
formations that share a scenario share its table; a table can be replaced
(``set_table``) when a formation starts a new episode of a randomized
scenario. The tables are packed into one array ``(S, T, F, n)`` (the
columns ``TABLE_FIELDS``), so that a formation's reference row of a step is
one contiguous block, and the state is stored component-first
(``(3, B, n)`` poses) so that every component is one contiguous block.

Performance notes: the ideal step is one call of the compiled kernel
``kernels.step`` (clip, the leader, the exact step, the reference rows, the
tracking state) into one new block of arrays, so a step costs a few
microseconds of Python whatever ``B`` is; the leader's RH-LF actions are
replayed on fixed starts. Each kernel evaluates the formulas of the array
functions (``unicycle``, ``geometry``, ``tracking``, ``control``), which
``tests/test_kernels.py`` holds them to.

Realism (``formation_env.realism``: noise, delay, per-robot limits,
contacts, the A3 avoidance layer of ``formation_env.avoidance``, the
obstacles of ``formation_env.obstacles``) runs on a separate step
(``_step_real``), chosen by one branch: with it off (``realism=None``), the
step is the ideal one above, unchanged. With it on, the true state moves
and is scored as before; the observations (and the leader's RH-LF law) see
the measured, delayed poses; the leader's actions are not replayed (they
depend on the noise).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .avoidance import avoidance_override
from .control import PAPER_GAINS, RHLFGains, law_parameters, rhlf_action
from .obstacles import FAR, contacts, nearest_obstacle, nearest_robot, pack_polygons
from .realism import (
    DelayLine,
    EpisodeRealism,
    NoiseStream,
    SimRealism,
    measured_poses,
)
from .reference import InteractionGraph, ReferenceTable
from .scenarios import Scenario, get_scenario
from .tracking import PAPER_WEIGHTS, CostWeights
from .unicycle import PAPER_LIMITS, FloatArray, InputLimits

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


def check_env_options(
    leader: Any,
    dt: Any,
    max_cycles: Any,
    weights: Any,
    leader_gains: Any,
    normalize_actions: Any,
) -> CostWeights:
    """Check the options shared by the env and the batched env; the weights.

    Raises:
        ValueError: naming the option, the value and what is allowed.
    """
    if not isinstance(leader, str) or leader not in LEADER_MODES:
        raise ValueError(f"leader must be one of {LEADER_MODES}, got {leader!r}")
    if not (
        isinstance(dt, (int, float, np.integer, np.floating))
        and not isinstance(dt, bool)
        and np.isfinite(dt)
        and 0 < dt <= 1.0
    ):
        raise ValueError(f"dt must be a number of seconds in (0, 1], got {dt!r}")
    if max_cycles is not None and not (
        isinstance(max_cycles, (int, np.integer))
        and not isinstance(max_cycles, bool)
        and max_cycles > 0
    ):
        raise ValueError(
            f"max_cycles must be a positive integer or None, got {max_cycles!r}"
        )
    if not isinstance(normalize_actions, (bool, np.bool_)):
        raise ValueError(
            f"normalize_actions must be True or False, got {normalize_actions!r}"
        )
    if leader_gains is not None and not isinstance(leader_gains, RHLFGains):
        raise ValueError(
            "leader_gains must be a formation_env.RHLFGains or None, got "
            f"{leader_gains!r}"
        )
    if isinstance(weights, CostWeights):
        return weights
    try:
        values = tuple(float(q) for q in weights)
    except (TypeError, ValueError):
        values = ()
    if len(values) != 3 or not all(np.isfinite(values)) or min(values) < 0:
        raise ValueError(
            f"weights must be three numbers (q1, q2, q3) >= 0 of the stage cost "
            f"(13), got {weights!r}"
        )
    return CostWeights(*values)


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
    """The tracking state of every robot at the current step.

    With measurement noise or delay, ``observation`` is what the robots
    observe (measured, delayed) and ``error`` the true error; otherwise
    ``error`` is ``observation[..., :3]``.
    """

    desired: FloatArray  # (B, n, 3) desired poses (true)
    error: FloatArray  # (B, n, 3) Kanayama errors (5) (true)
    observation: FloatArray  # (B, n, 5) x_e, y_e, theta_e, v_r, omega_r
    cost: FloatArray  # (B, n) stage cost L (13) on the true error


class Safety(NamedTuple):
    """Distances and contacts of every robot (with ``safety_radius``)."""

    robot_distance: FloatArray  # (B, n) to the nearest other robot's centre, m
    obstacle_distance: FloatArray  # (B, n) signed, to the nearest obstacle (FAR: none)
    contact: NDArray[np.bool_]  # (B, n) touching a robot or an obstacle


class FormationSimulator:
    """``B`` formations of ``n`` robots, stepped together.

    The state is stored component-first (``(3, B, n)`` poses), so that every
    component is a contiguous ``(B, n)`` block, and the tables step-first
    (``(S, T, F, n)``), so that a formation's row of a step is one block;
    ``poses``, ``tracking`` and ``current_rows`` are
    ``(B, n, ...)`` views of them. A step makes new arrays: the previous
    step's stay valid.

    With ``leader="rhlf"`` the group leader does not depend on the
    followers, so its actions are a per-episode constant of its table and
    start pose: the first episode from a (table, start) records them, later
    ones from the same (table, start) replay them instead of evaluating the
    RH-LF law again (bit for bit the same actions).

    Args:
        tables: ``S`` reference tables (all with the same ``n``).
        graphs: The interaction graph of each table.
        dt: Control period in s.
        limits: Input limits (22); every action is clipped to them.
        weights: Stage-cost weights (13).
        leader: One of ``LEADER_MODES``.
        leader_gains: The RH-LF law's parameters for ``leader="rhlf"``.
        realism: What to run beyond the ideal model (None: nothing); the
            per-episode values come with ``reset`` / ``reset_slots``.
        obstacles: The obstacles (polygons) of each table (default none).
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
        realism: SimRealism | None = None,
        obstacles: Sequence[Sequence[FloatArray]] | None = None,
    ) -> None:
        if leader not in LEADER_MODES:
            raise ValueError(f"leader must be one of {LEADER_MODES}, got {leader!r}")
        if len(tables) != len(graphs) or not tables:
            raise ValueError("need one interaction graph per reference table")
        self.dt = float(dt)
        self.limits = limits
        self.weights = weights
        self._weights = weights.as_array()
        self._no_actions = np.zeros((2, 0))
        self.leader = leader
        self.leader_gains = leader_gains
        n = self.n_robots = int(graphs[0].n_robots)
        self._pose_soa = np.zeros((3, 0, n))
        self.step_index = np.zeros(0, dtype=np.intp)
        self.table_index = np.zeros(0, dtype=np.intp)
        self._limit_low, self._limit_high = limits.low, limits.high
        self._low = self._limit_low[:, None, None]
        self._high = self._limit_high[:, None, None]
        length = max(t.time.shape[0] for t in tables)
        # (S, T, F, n): a formation's row of a step is one contiguous block.
        self._store = np.zeros((0, length, len(TABLE_FIELDS), n))
        self._time = np.zeros((0, length))
        self.table_steps = np.zeros(0, dtype=np.intp)
        self.first = np.zeros((0, n), dtype=np.intp)
        self.second = np.zeros((0, n), dtype=np.intp)
        self.is_ssoc = np.zeros((0, n), dtype=bool)
        # The leader's recorded actions per table (leader="rhlf").
        self._memo_actions = np.zeros((2, 0, length))
        self._memo_start = np.zeros((0, 3))
        self._memo_len = np.zeros(0, dtype=np.intp)
        self._recorder = np.zeros(0, dtype=np.intp)
        self._recording = False  # (self._recorder >= 0).any(), or True to look
        # Tables replaced after construction change every episode: never recorded.
        self._volatile = np.zeros(0, dtype=bool)
        self._replay = np.zeros(0, dtype=bool)
        self._replay_steps = 0
        self._real = realism
        self._polygons: list[tuple[FloatArray, ...]] = []
        self.safety: Safety | None = None
        self.avoiding: NDArray[np.bool_] | None = None
        if obstacles is not None and len(obstacles) != len(tables):
            raise ValueError("need one sequence of obstacles per reference table")
        for k, (table, graph) in enumerate(zip(tables, graphs, strict=True)):
            self.add_table(table, graph, () if obstacles is None else obstacles[k])
        self._pose_std = np.zeros((3, 0, 1))
        self._act_std = np.zeros((2, 0, 1))
        self._delay = np.zeros(0, dtype=np.intp)
        self._low_b = self._high_b = np.zeros((2, 0, n))
        if realism is not None:
            self._noise = NoiseStream(n)
            self._delay_line = DelayLine(realism.max_delay, n)
            self._set_episodes(np.zeros(0, dtype=np.intp), [], [])
        self._set_slots()
        self._track_all()

    # ------------------------------------------------------------- tables

    @property
    def n_tables(self) -> int:
        """Number of reference tables ``S``."""
        return int(self._store.shape[0])

    def add_table(
        self,
        table: ReferenceTable,
        graph: InteractionGraph,
        obstacles: Sequence[FloatArray] = (),
    ) -> int:
        """Append a reference table (with its obstacles); returns its index."""
        index = self.n_tables
        self._polygons.append(tuple(obstacles))
        self._pack_obstacles()
        n = self.n_robots

        def grow(a: NDArray[Any], axis: int) -> NDArray[Any]:
            shape = list(a.shape)
            shape[axis] = 1
            return np.concatenate((a, np.zeros(shape, dtype=a.dtype)), axis=axis)

        self._store = grow(self._store, 0)
        self._time = grow(self._time, 0)
        self._memo_actions = grow(self._memo_actions, 1)
        self._memo_start = grow(self._memo_start, 0)
        self._memo_len = grow(self._memo_len, 0)
        self._recorder = grow(self._recorder, 0)
        self._volatile = grow(self._volatile, 0)
        self.table_steps = grow(self.table_steps, 0)
        self.first = np.concatenate((self.first, np.zeros((1, n), dtype=np.intp)))
        self.second = np.concatenate((self.second, np.zeros((1, n), dtype=np.intp)))
        self.is_ssoc = np.concatenate((self.is_ssoc, np.zeros((1, n), dtype=bool)))
        self._fill(index, table, graph)
        return index

    def set_table(
        self,
        index: int,
        table: ReferenceTable,
        graph: InteractionGraph,
        obstacles: Sequence[FloatArray] | None = None,
    ) -> None:
        """Replace table ``index`` (formations on it see the new one at once).

        A replaced table is taken to change every episode (a randomized
        scenario): the leader's actions on it are not recorded for replay.
        ``obstacles`` None keeps the table's obstacles.
        """
        self._fill(index, table, graph)
        self._volatile[index] = True
        if obstacles is not None:
            self._polygons[index] = tuple(obstacles)
            self._pack_obstacles()

    def _pack_obstacles(self) -> None:
        """All tables' obstacles as ``(S, K, M, 2)`` vertices and a ``(S, K)`` mask."""
        count = max((len(p) for p in self._polygons), default=0)
        width = max((len(v) for p in self._polygons for v in p), default=3)
        self._obstacles = np.full((len(self._polygons), count, width, 2), FAR)
        self._obstacle_mask = np.zeros((len(self._polygons), count), dtype=bool)
        for index, polygons in enumerate(self._polygons):
            if polygons:
                packed, valid = pack_polygons(polygons, width)
                self._obstacles[index, : len(polygons)] = packed
                self._obstacle_mask[index, : len(polygons)] = valid

    def obstacles(self, table: int) -> tuple[FloatArray, ...]:
        """The obstacles (polygons ``(m, 2)``) of table ``table``."""
        return self._polygons[table]

    def _fill(self, index: int, table: ReferenceTable, graph: InteractionGraph) -> None:
        if graph.n_robots != self.n_robots or table.pose.shape[1] != self.n_robots:
            raise ValueError(
                f"every table needs {self.n_robots} robots, got {graph.n_robots}"
            )
        rows = table.time.shape[0]
        length = self._store.shape[1]
        if rows > length:  # grow the store: pad every table with its last row
            extra = rows - length
            self._store = np.concatenate(
                (self._store, np.repeat(self._store[:, -1:], extra, axis=1)), axis=1
            )
            self._time = np.concatenate(
                (self._time, np.repeat(self._time[:, -1:], extra, axis=1)), axis=1
            )
            self._memo_actions = np.concatenate(
                (self._memo_actions, np.zeros((2, self.n_tables, extra))), axis=2
            )
        store = self._store[index]  # (T, F, n) view
        store[:rows, _POSE] = table.pose.transpose(0, 2, 1)
        for column, name in enumerate(TABLE_FIELDS[3:], start=3):
            store[:rows, column] = getattr(table, name)
        store[rows:] = store[rows - 1 : rows]
        self._time[index, :rows] = table.time
        self._time[index, rows:] = table.time[-1]
        self.table_steps[index] = rows - 1
        self.first[index] = graph.first
        self.second[index] = graph.second
        self.is_ssoc[index] = graph.is_ssoc
        self._memo_len[index] = 0
        self._memo_start[index] = np.nan
        self._recorder[index] = -1
        if self.batch_size:
            self._set_slots()

    @property
    def table(self) -> ReferenceTable:
        """The stacked tables ``(S, T_max, ...)`` (views of the packed store)."""
        p = self._store
        return ReferenceTable(
            self._time,
            p[:, :, _POSE].transpose(0, 1, 3, 2),
            *(p[:, :, k] for k in range(3, len(TABLE_FIELDS))),
        )

    # -------------------------------------------------------------- state

    @property
    def poses(self) -> FloatArray:
        """``(B, n, 3)`` actual poses (a view; a step makes a new array)."""
        return self._pose_soa.transpose(1, 2, 0)

    @property
    def batch_size(self) -> int:
        """Number of formations ``B``."""
        return int(self._pose_soa.shape[1])

    @property
    def time(self) -> FloatArray:
        """``(B,)`` current time of each formation in s."""
        return self._time[self.table_index, self.step_index]

    @property
    def num_steps(self) -> NDArray[np.intp]:
        """``(B,)`` episode length of each formation in steps."""
        return self.table_steps[self.table_index]

    @property
    def observation_soa(self) -> FloatArray:
        """``(5, B, n)`` the observations, component first (``tracking`` is a view)."""
        return self._observation

    @property
    def current_rows(self) -> FloatArray:
        """``(B, n, F)`` the reference rows ``TABLE_FIELDS`` of the current step."""
        return self._rows.transpose(1, 2, 0)

    def row(self, name: str) -> FloatArray:
        """Field ``name`` of the reference table at each formation's step."""
        if name == "pose":
            return self._rows[_POSE].transpose(1, 2, 0)
        if name == "time":
            return self.time
        return self._rows[_COLUMN[name]]

    def reset(
        self,
        poses: ArrayLike,
        table_index: ArrayLike | None = None,
        episodes: Sequence[EpisodeRealism] | None = None,
        rngs: Sequence[np.random.Generator] | None = None,
    ) -> Tracking:
        """Start ``B = len(poses)`` formations at step 0 from ``poses (B, n, 3)``.

        With realism, ``episodes`` gives each formation's values and ``rngs``
        its generator (the noise is drawn from it).
        """
        soa = self._check_poses(poses)
        batch = soa.shape[1]
        self._pose_soa = soa
        self.table_index = self._check_index(table_index, batch)
        self.step_index = np.zeros(batch, dtype=np.intp)
        self._set_slots()
        if self.leader == "ideal":
            soa[:, :, 0] = self._store[self.table_index, 0, _POSE, 0].T
        self._recorder[:] = -1  # every formation starts over
        self._start_memo(np.arange(batch, dtype=np.intp))
        if self._real is None:
            return self._track_all()
        everyone = np.arange(batch, dtype=np.intp)
        self._set_episodes(everyone, episodes, rngs)
        self._rows = self._gather(self.table_index, self.step_index)
        self._desired, self._observation, self._cost = self._track(None)
        return self._observe(everyone)

    def reset_slots(
        self,
        slots: ArrayLike,
        poses: ArrayLike,
        table_index: ArrayLike | None = None,
        episodes: Sequence[EpisodeRealism] | None = None,
        rngs: Sequence[np.random.Generator] | None = None,
    ) -> Tracking:
        """Restart formations ``slots`` at step 0 from ``poses (k, n, 3)``.

        The other formations keep their state; the tracking state of the
        restarted ones is recomputed. ``episodes`` and ``rngs`` as ``reset``.
        """
        slots = np.asarray(slots, dtype=np.intp)
        soa = self._check_poses(poses)
        if slots.ndim != 1 or soa.shape[1] != slots.size:
            raise ValueError("need one (n, 3) start pose per slot")
        if table_index is not None:
            self.table_index[slots] = self._check_index(table_index, slots.size)
        self._pose_soa[:, slots] = soa
        self.step_index[slots] = 0
        self._set_slots()
        if self.leader == "ideal":
            self._pose_soa[:, slots, 0] = self._store[
                self.table_index[slots], 0, _POSE, 0
            ].T
        self._start_memo(slots)
        self._rows = self._gather(self.table_index, self.step_index)
        if self._real is not None:
            self._set_episodes(slots, episodes, rngs)
            self._desired, self._observation, self._cost = self._track(None)
            return self._observe(slots)
        desired, observation, cost = self._track(slots)
        self._desired[:, slots] = desired
        self._observation[:, slots] = observation
        self._cost[slots] = cost
        return self.tracking

    def leader_action(self) -> FloatArray:
        """``(B, 2)`` the RH-LF law's action for ``R_1`` on its own observation."""
        return rhlf_action(self.tracking.observation[:, 0], self.leader_gains)

    def step(
        self, actions: ArrayLike
    ) -> tuple[Tracking, FloatArray, NDArray[np.bool_]]:
        """Apply ``(B, n, 2)`` actions for one ``dt``, clipped to (22).

        Row 0 (the group leader) is ignored unless ``leader="agent"``.

        Returns:
            The new tracking state, the applied actions ``(B, n, 2)`` and
            ``(B, n)`` flags of the actions that were clipped.
        """
        if self._real is not None:
            return self._step_real(actions)
        wanted = np.asarray(actions, dtype=np.float64).transpose(2, 0, 1)
        mode, leader_act = self._leader_mode()
        recording = mode == kernels.LEADER_LAW and self._recording
        before = self.step_index.copy() if recording else self.step_index
        fields = self._store.shape[2]
        # One new block for the step's arrays: poses, actions, reference rows,
        # desired poses, observations, costs (components of (B, n) each).
        block = np.empty((3 + 2 + fields + 3 + 5 + 1,) + wanted.shape[1:])
        poses, act, rows = block[:3], block[3:5], block[5 : 5 + fields]
        desired = block[5 + fields : 8 + fields]
        observation, cost = block[8 + fields : 13 + fields], block[13 + fields]
        clipped = np.empty(wanted.shape[1:], dtype=bool)
        # Round-off is not clipping: float32(0.6) of the action Box, or the
        # normalized +1 mapped to 0.6 + 1 ulp, are on the limit.
        kernels.step(
            self._pose_soa,
            wanted,
            self._limit_low,
            self._limit_high,
            CLIP_TOLERANCE,
            self.dt,
            mode,
            leader_act,
            law_parameters(self.leader_gains),
            self._observation,
            self._store,
            self.table_index,
            self.step_index,
            self._slot_steps,
            self._first,
            self._second,
            self._ssoc,
            self._weights,
            poses,
            act,
            clipped,
            rows,
            desired,
            observation,
            cost,
        )
        if recording:
            self._record(act, before)
        self._pose_soa, self._rows = poses, rows
        self._desired, self._observation, self._cost = desired, observation, cost
        return self._publish(), act.transpose(1, 2, 0), clipped

    def _leader_mode(self) -> tuple[int, FloatArray]:
        """How ``kernels.step`` moves the group leader, and its given actions."""
        if self.leader == "agent":
            return kernels.LEADER_AGENT, self._no_actions
        if self.leader == "ideal":
            return kernels.LEADER_IDEAL, self._no_actions
        if self._replay_steps > 0:
            self._replay_steps -= 1
            replay = self._memo_actions[:, self.table_index, self.step_index]
            return kernels.LEADER_GIVEN, replay
        return kernels.LEADER_LAW, self._no_actions

    def _advance(self, act: FloatArray) -> FloatArray:
        """Move every robot by the ``(2, B, n)`` inputs ``act`` for one ``dt``.

        The exact step (1), the next reference row, the ideal leader put back
        on its reference, and the new tracking state. Returns the applied
        actions as a ``(B, n, 2)`` view.
        """
        applied = act.transpose(1, 2, 0)
        poses = np.empty_like(self._pose_soa)
        kernels.advance(self._pose_soa, act, self.dt, poses)
        self._pose_soa = poses
        self.step_index += 1
        np.minimum(self.step_index, self._slot_steps, out=self.step_index)
        self._rows = self._gather(self.table_index, self.step_index)
        if self.leader == "ideal":
            poses[:, :, 0] = self._rows[_POSE, :, 0]
        self._desired, self._observation, self._cost = self._track(None)
        return applied

    def formation(self) -> tuple[FloatArray, FloatArray]:
        """Actual and desired ``(B, n, 4)`` ``(l_ij, psi_ij, beta_ij, l_kj)``."""
        soa = self._pose_soa
        actual = np.empty((4,) + soa.shape[1:])
        kernels.formation(soa, self._first, self._second, actual)
        return actual.transpose(1, 2, 0), self._rows[_SEP:_SIDE].transpose(1, 2, 0)

    # ------------------------------------------------------------ helpers

    def _check_poses(self, poses: ArrayLike) -> FloatArray:
        """Start poses ``(k, n, 3)`` as a new ``(3, k, n)`` array."""
        array = np.asarray(poses, dtype=np.float64)
        if array.ndim != 3 or array.shape[1:] != (self.n_robots, 3):
            raise ValueError(
                f"poses must have shape (B, {self.n_robots}, 3), got {array.shape}"
            )
        return array.transpose(2, 0, 1).copy()

    def _gather(
        self, table_index: NDArray[np.intp], step_index: NDArray[np.intp]
    ) -> FloatArray:
        """``(F, k, n)`` reference rows of steps ``step_index`` of ``table_index``."""
        tables, length, fields, n = self._store.shape
        flat = self._store.reshape(tables * length, fields, n)  # a view
        rows = flat.take(table_index * length + step_index, axis=0)  # (k, F, n)
        return np.ascontiguousarray(rows.transpose(1, 0, 2))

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
        """Per-formation constants: who leads whom, and which robots use SSOC."""
        self._first = self.first[self.table_index]
        self._second = self.second[self.table_index]
        self._ssoc = self.is_ssoc[self.table_index]
        self._slot_steps = self.table_steps[self.table_index]

    def _start_memo(self, slots: NDArray[np.intp]) -> None:
        """Decide, for restarted ``slots``, whether their leader replays or records."""
        if self._replay.shape[0] != self.batch_size:
            self._replay = np.zeros(self.batch_size, dtype=bool)
        if slots.size * self._recorder.size <= 4096:
            stopped = (self._recorder[:, None] == slots[None, :]).any(axis=1)
        else:
            stopped = np.isin(self._recorder, slots)
        self._recorder[stopped] = -1
        if self.leader != "rhlf" or self._real is not None:
            self._replay_steps = 0
            return
        tables = self.table_index[slots]
        starts = self._pose_soa[:, slots, 0].T  # (k, 3)
        same = np.all(starts == self._memo_start[tables], axis=1)
        self._replay[slots] = same & (self._memo_len[tables] > 0)
        for slot, table, known in zip(
            slots.tolist(), tables.tolist(), same.tolist(), strict=True
        ):
            length = self._memo_len[table]
            if (
                self._volatile[table]
                or self._recorder[table] >= 0
                or length >= self.table_steps[table]
            ):
                continue
            if length == 0:  # a new memo from this start
                self._memo_start[table] = self._pose_soa[:, slot, 0]
            elif not known:
                continue
            self._recorder[table] = slot  # records (or completes) the memo
        self._recording = bool((self._recorder >= 0).any())
        self._update_replay()

    def _update_replay(self) -> None:
        """Steps for which every formation can replay its leader's actions."""
        if self.batch_size == 0 or not self._replay.all():
            self._replay_steps = 0
            return
        left = self._memo_len[self.table_index] - self.step_index
        self._replay_steps = max(int(left.min()), 0)

    def _record(self, act: FloatArray, steps_before: NDArray[np.intp]) -> None:
        """The recorders write their leader's actions ``act`` into the memo."""
        tables = np.flatnonzero(self._recorder >= 0)
        slots = self._recorder[tables]
        steps = steps_before[slots]
        self._memo_actions[:, tables, steps] = act[:, slots, 0]
        self._memo_len[tables] = steps + 1
        done = steps + 1 >= self.table_steps[tables]
        self._recorder[tables[done]] = -1
        self._recording = bool((self._recorder >= 0).any())

    def _publish(self) -> Tracking:
        observation = self._observation.transpose(1, 2, 0)
        self.tracking = Tracking(
            self._desired.transpose(1, 2, 0),
            observation[..., :3],
            observation,
            self._cost,
        )
        return self.tracking

    def _track_all(self) -> Tracking:
        self._rows = self._gather(self.table_index, self.step_index)
        self._desired, self._observation, self._cost = self._track(None)
        return self._publish()

    def _track(
        self, slots: NDArray[np.intp] | None, soa: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Desired poses ``(3, B, n)``, observations ``(5, B, n)``, costs ``(B, n)``.

        Of all formations, or of ``slots`` only; from the true poses, or from
        ``soa`` (all formations' measured poses).
        """
        if slots is None:
            rows, ssoc = self._rows, self._ssoc
            first, second = self._first, self._second
            soa = self._pose_soa if soa is None else soa
        else:
            soa = self._pose_soa[:, slots]
            rows = self._gather(self.table_index[slots], self.step_index[slots])
            first, second = self._first[slots], self._second[slots]
            ssoc = self._ssoc[slots]
        shape = soa.shape
        desired = np.empty(shape)
        observation = np.empty((5,) + shape[1:])
        cost = np.empty(shape[1:])
        kernels.track(
            soa, rows, first, second, ssoc, self._weights, desired, observation, cost
        )
        return desired, observation, cost

    # ------------------------------------------------------------ realism

    def _set_episodes(
        self,
        slots: NDArray[np.intp],
        episodes: Sequence[EpisodeRealism] | None,
        rngs: Sequence[np.random.Generator] | None,
    ) -> None:
        """Per-formation realism values of the restarted ``slots``."""
        real = self._real
        assert real is not None
        batch, n = self.batch_size, self.n_robots
        if self._pose_std.shape[1] != batch:
            self._pose_std = np.zeros((3, batch, 1))
            self._act_std = np.zeros((2, batch, 1))
            self._delay = np.zeros(batch, dtype=np.intp)
            self._low_b = np.broadcast_to(self._low, (2, batch, n)).copy()
            self._high_b = np.broadcast_to(self._high, (2, batch, n)).copy()
        if slots.size == 0:
            return
        if episodes is None or len(episodes) != slots.size:
            raise ValueError(f"with realism, need {slots.size} episode values")
        for slot, episode in zip(slots.tolist(), episodes, strict=True):
            self._pose_std[:, slot, 0] = episode.pose_std
            self._act_std[:, slot, 0] = episode.actuator_std
            if episode.delay > real.max_delay:
                raise ValueError(
                    f"delay {episode.delay} beyond the simulator's {real.max_delay}"
                )
            self._delay[slot] = episode.delay
            self._low_b[:, slot] = episode.low.T
            self._high_b[:, slot] = episode.high.T
        if real.noise:
            if rngs is None or len(rngs) != slots.size:
                raise ValueError(f"with noise, need {slots.size} generators")
            self._noise.restart(slots.tolist(), rngs, batch)

    def _observe(self, restarted: NDArray[np.intp] | None) -> Tracking:
        """Measure (noise), delay, and check contacts; then publish.

        ``self._observation`` holds the true observations on entry and what
        the robots observe on exit. Recomputing a formation that was not
        restarted gives the same numbers (the same noise rows and ring slots).
        """
        real = self._real
        assert real is not None
        true = self._observation
        observed = true
        if real.noise:
            noise = self._noise.rows(self.step_index)
            measured = measured_poses(self._pose_soa, self._pose_std, noise[:3])
            observed = self._track(None, measured)[1]
        if real.max_delay:
            if restarted is not None:
                self._delay_line.restart(
                    restarted, observed[:, restarted], self.batch_size
                )
            observed = self._delay_line.push(self.step_index, observed, self._delay)
        self._observation = observed
        if real.safety_radius is not None:
            self.safety = self._safety(real.safety_radius)
        tracking = self._publish()
        self.tracking = tracking._replace(error=true[:3].transpose(1, 2, 0))
        return self.tracking

    def _safety(self, radius: float) -> Safety:
        """Distances and contacts of the true poses."""
        poses = self.poses
        robot = nearest_robot(poses)
        if self._obstacles.shape[1]:
            obstacle = nearest_obstacle(
                poses[..., :2],
                self._obstacles[self.table_index],
                self._obstacle_mask[self.table_index],
            )
        else:
            obstacle = np.full(robot.shape, FAR)
        return Safety(robot, obstacle, contacts(robot, obstacle, radius))

    def _step_real(
        self, actions: ArrayLike
    ) -> tuple[Tracking, FloatArray, NDArray[np.bool_]]:
        """``step`` with realism: limits per robot, avoidance, noise, delay."""
        real = self._real
        assert real is not None
        wanted = np.asarray(actions, dtype=np.float64).transpose(2, 0, 1)
        act = wanted.copy()
        if self.leader == "rhlf":
            leader = rhlf_action(self._observation[:, :, 0].T, self.leader_gains)
            act[:, :, 0] = leader.T
        np.minimum(act, self._high_b, out=act)
        np.maximum(act, self._low_b, out=act)
        excess = np.abs(act - wanted) > CLIP_TOLERANCE
        clipped = excess[0] | excess[1]
        if self.leader != "agent":
            clipped[:, 0] = False
        if real.avoidance_distance is not None:
            has = self._obstacles.shape[1] > 0
            layer = avoidance_override(
                self.poses,
                act.transpose(1, 2, 0),
                self.dt,
                real.safety_radius or 0.0,
                real.avoidance_distance,
                self._high_b[1],
                self._obstacles[self.table_index] if has else None,
                self._obstacle_mask[self.table_index] if has else None,
            )
            act = layer.command.transpose(2, 0, 1).copy()
            np.minimum(act, self._high_b, out=act)
            np.maximum(act, self._low_b, out=act)
            self.avoiding = layer.active
        if real.noise:
            act += self._act_std * self._noise.rows(self.step_index)[3:]
            np.minimum(act, self._high_b, out=act)
            np.maximum(act, self._low_b, out=act)
        if self.leader == "ideal":
            act[:, :, 0] = self._rows[_VEL, :, 0]
            if self.avoiding is not None:
                self.avoiding[:, 0] = False
        applied = self._advance(act)
        return self._observe(None), applied, clipped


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
        ranges = self.first.realism_ranges
        # The longest measurement delay an episode can draw (steps).
        self.max_delay = 0 if ranges is None else ranges.max_delay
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
        poses = scenario.start_poses(table, rng)
        if scenario.realism_ranges is not None:  # domain randomization
            scenario = scenario.realism_ranges.draw(rng, scenario)
        return scenario, table, poses
