"""Batched simulation of leader-follower formations: the state and the step.

``B`` formations of ``n`` robots step at once. A step is a pipeline of
named stages, as in MPE2's ``World.step``:

1. **command**: the group leader's own command (the RH-LF law (14) on its
   observation with ``leader="rhlf"``; its reference velocities with
   ``"ideal"``; the agent's action with ``"agent"``);
2. **limits**: every action clipped to its robot's input limits (22);
3. **avoidance**: the A3 layer (``formation_env.sim.avoidance``) overrides
   commands near a robot or an obstacle;
4. **actuator noise**: Gaussian noise on the commands, clipped again;
5. **advance**: the exact zero-order-hold step of the unicycle (1) (an
   ideal leader is put on its next reference pose);
6. **reference rows**: each formation's clock advances and its reference
   row (``formation_env.sim.reference_store``) is gathered;
7. **tracking**: desired poses from the leaders' actual poses (SBOC (4),
   SSOC), the Kanayama errors (5) and the stage cost (13);
8. **measurement**: pose noise and delay on what the robots observe (never
   on the true error, the reward or the cost);
9. **publish**: distances and contacts, and the ``Tracking`` view.

A stage whose option is off does nothing. With every realism stage off
(``realism=None``) the whole pipeline is one call of the compiled kernel
``kernels.step``, its fast implementation; ``step_pipeline`` runs the
stages one by one, and the tests hold the two equal bit for bit.

The state is one block ``(layout.STATE_SIZE, B, n)`` (without the last
four rows, the actual formation, unless ``with_formation``), component first
(``formation_env.sim.layout.STATE_*`` name its rows): poses, applied actions,
reference rows, desired poses, observations, costs and the actual formation
parameters. Each step makes a new block, so the previous step's arrays stay
valid.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..config import LEADER_MODES
from ..model.control import PAPER_GAINS, RHLFGains, law_parameters
from ..model.tracking import PAPER_WEIGHTS, CostWeights
from ..model.unicycle import PAPER_LIMITS, FloatArray, InputLimits
from ..scenarios.reference import InteractionGraph, ReferenceTable
from . import kernels
from .layout import (
    CLOCK_LAST,
    CLOCK_SIZE,
    CLOCK_STEP,
    CLOCK_TABLE,
    COLUMN,
    GRAPH_FIRST,
    GRAPH_SECOND,
    GRAPH_SIZE,
    OBS_ERROR,
    PARAM_DT,
    PARAM_HIGH,
    PARAM_LAW,
    PARAM_LOW,
    PARAM_SIZE,
    PARAM_TOLERANCE,
    PARAM_WEIGHTS,
    REF_FORMATION,
    REF_POSE,
    ROW_SIZE,
    STATE_ACTION,
    STATE_COST,
    STATE_FORMATION,
    STATE_OBSERVATION,
    STATE_POSE,
    STATE_ROWS,
    STATE_SIZE,
    STATE_SIZE_NO_FORMATION,
)
from .realism import DelayLine, EpisodeRealism, NoiseStream, SimRealism
from .reference_store import ReferenceStore
from .stages import CLIP_TOLERANCE, PipelineStages, Safety, Tracking

_LEADER_KERNEL = {
    "agent": kernels.LEADER_AGENT,
    "rhlf": kernels.LEADER_LAW,
    "ideal": kernels.LEADER_IDEAL,
}


class FormationSimulator(PipelineStages):
    """``B`` formations of ``n`` robots, stepped together.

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
        with_formation: Compute the actual formation parameters at every
            step (``formation()``; the env's infos need them).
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
        with_formation: bool = False,
    ) -> None:
        if leader not in LEADER_MODES:
            raise ValueError(f"leader must be one of {LEADER_MODES}, got {leader!r}")
        if len(tables) != len(graphs) or not tables:
            raise ValueError("need one interaction graph per reference table")
        if obstacles is not None and len(obstacles) != len(tables):
            raise ValueError("need one sequence of obstacles per reference table")
        self.dt = float(dt)
        self.limits = limits
        self.weights = weights
        self.leader = leader
        self.leader_gains = leader_gains
        self.with_formation = bool(with_formation)
        n = self.n_robots = int(graphs[0].n_robots)
        self.store = ReferenceStore(n)
        for k, (table, graph) in enumerate(zip(tables, graphs, strict=True)):
            self.store.add(table, graph, () if obstacles is None else obstacles[k])
        params = np.zeros(PARAM_SIZE)
        params[PARAM_LOW] = limits.low
        params[PARAM_HIGH] = limits.high
        params[PARAM_TOLERANCE] = CLIP_TOLERANCE
        params[PARAM_DT] = self.dt
        params[PARAM_WEIGHTS] = weights.as_array()
        params[PARAM_LAW] = law_parameters(leader_gains)
        params.flags.writeable = False
        self._params = params
        self._leader_kernel = _LEADER_KERNEL[leader]
        self._real = realism
        self.safety: Safety | None = None
        self.avoiding: NDArray[np.bool_] | None = None
        self._size = STATE_SIZE if self.with_formation else STATE_SIZE_NO_FORMATION
        self._state = np.zeros((self._size, 0, n))
        self._graph = np.zeros((GRAPH_SIZE, 0, n), dtype=np.intp)
        self._clock = np.zeros((CLOCK_SIZE, 0), dtype=np.intp)
        self._low = np.zeros((2, 0, n))  # each robot's limits (22), per episode
        self._high = np.zeros((2, 0, n))
        self._pose_std = np.zeros((3, 0, 1))
        self._act_std = np.zeros((2, 0, 1))
        self._delay = np.zeros(0, dtype=np.intp)
        self._noise = NoiseStream(n) if realism is not None else None
        self._delay_line = (
            DelayLine(realism.max_delay, n)
            if realism is not None and realism.max_delay
            else None
        )
        self._error = self._state[STATE_OBSERVATION][OBS_ERROR]
        self._tracking: Tracking | None = None

    # ------------------------------------------------------------- tables

    @property
    def n_tables(self) -> int:
        """Number of reference tables ``S``."""
        return self.store.size

    def set_table(
        self,
        index: int,
        table: ReferenceTable,
        graph: InteractionGraph,
        obstacles: Sequence[FloatArray] | None = None,
    ) -> None:
        """Replace table ``index`` (formations on it see the new one at once)."""
        self.store.replace(index, table, graph, obstacles)
        if self.batch_size:
            self._graph = self.store.graph[self.table_index].transpose(1, 0, 2).copy()
            self._clock[CLOCK_LAST] = self.store.last_step[self.table_index]

    def obstacles(self, table: int) -> tuple[FloatArray, ...]:
        """The obstacles (polygons ``(m, 2)``) of table ``table``."""
        return self.store.polygons(table)

    @property
    def table(self) -> ReferenceTable:
        """The stacked tables ``(S, T_max, ...)`` (views of the packed store)."""
        return self.store.stacked()

    # -------------------------------------------------------------- state

    @property
    def batch_size(self) -> int:
        """Number of formations ``B``."""
        return int(self._state.shape[1])

    @property
    def state(self) -> FloatArray:
        """``(K, B, n)`` the state block, rows ``layout.STATE_*`` (read only)."""
        return self._state

    @property
    def graph(self) -> NDArray[np.intp]:
        """``(3, B, n)`` the robots' leaders, rows ``layout.GRAPH_*`` (read only)."""
        view = self._graph.view()
        view.flags.writeable = False
        return view

    @property
    def poses(self) -> FloatArray:
        """``(B, n, 3)`` actual poses (a view; a step makes a new array)."""
        return self._state[STATE_POSE].transpose(1, 2, 0)

    @property
    def table_index(self) -> NDArray[np.intp]:
        """``(B,)`` the table each formation follows."""
        return self._clock[CLOCK_TABLE]

    @property
    def step_index(self) -> NDArray[np.intp]:
        """``(B,)`` each formation's step in its episode."""
        return self._clock[CLOCK_STEP]

    @property
    def time(self) -> FloatArray:
        """``(B,)`` current time of each formation in s."""
        return self.store.time[self.table_index, self.step_index]

    @property
    def num_steps(self) -> NDArray[np.intp]:
        """``(B,)`` episode length of each formation in steps."""
        return self._clock[CLOCK_LAST]

    @property
    def cost(self) -> FloatArray:
        """``(B, n)`` the stage costs (13) of the current step (true error)."""
        return self._state[STATE_COST]

    @property
    def current_rows(self) -> FloatArray:
        """``(B, n, ROW_SIZE)`` the reference rows ``layout.ROW_FIELDS`` of the step."""
        return self._state[STATE_ROWS].transpose(1, 2, 0)

    def row(self, name: str) -> FloatArray:
        """Field ``name`` of the reference table at each formation's step.

        ``"pose"``, ``"time"`` or a column of ``layout.TABLE_FIELDS``.
        """
        rows = self._state[STATE_ROWS]
        if name == "pose":
            return rows[REF_POSE].transpose(1, 2, 0)
        if name == "time":
            return self.time
        column = COLUMN[name]
        if column >= ROW_SIZE:  # in the tables only (side): not in the state
            return self.store.data[self.table_index, self.step_index, column]
        return rows[column]

    @property
    def input_limits(self) -> tuple[FloatArray, FloatArray]:
        """``(B, n, 2)`` each robot's lower and upper input limits this episode."""
        return self._low.transpose(1, 2, 0), self._high.transpose(1, 2, 0)

    def applied(self) -> FloatArray:
        """``(B, n, 2)`` the actions applied in the last step (zeros after reset)."""
        return self._state[STATE_ACTION].transpose(1, 2, 0)

    def formation(self) -> tuple[FloatArray, FloatArray]:
        """Actual and desired ``(B, n, 4)`` ``(l_ij, psi_ij, beta_ij, l_kj)``."""
        if self.with_formation:
            actual = self._state[STATE_FORMATION]
        else:
            actual = np.empty((4,) + self._state.shape[1:])
            kernels.formation(
                self._state[STATE_POSE],
                self._graph[GRAPH_FIRST],
                self._graph[GRAPH_SECOND],
                actual,
            )
        return (
            actual.transpose(1, 2, 0),
            self._state[STATE_ROWS][REF_FORMATION].transpose(1, 2, 0),
        )

    # ------------------------------------------------------------- resets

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
        index = self._check_index(table_index, batch)
        everyone = np.arange(batch, dtype=np.intp)
        if self._real is not None:
            self._check_episodes(everyone, episodes, rngs)
        n = self.n_robots
        # The old state goes first (unless a caller holds it), then the new.
        self._tracking = None
        self._state = self._error = np.zeros((self._size, 0, n))
        self._state = np.zeros((self._size, batch, n))
        self._graph = np.zeros((GRAPH_SIZE, batch, n), dtype=np.intp)
        self._clock = np.zeros((CLOCK_SIZE, batch), dtype=np.intp)
        # Each robot's limits: (22) for all (read-only views), or per episode.
        self._low = np.broadcast_to(self.limits.low[:, None, None], (2, batch, n))
        self._high = np.broadcast_to(self.limits.high[:, None, None], (2, batch, n))
        if self._real is not None:
            self._low, self._high = self._low.copy(), self._high.copy()
            self._pose_std = np.zeros((3, batch, 1))
            self._act_std = np.zeros((2, batch, 1))
            self._delay = np.zeros(batch, dtype=np.intp)
        self._start(everyone, soa, index, episodes, rngs)
        return self.tracking

    def reset_slots(
        self,
        slots: ArrayLike,
        poses: ArrayLike,
        table_index: ArrayLike | None = None,
        episodes: Sequence[EpisodeRealism] | None = None,
        rngs: Sequence[np.random.Generator] | None = None,
    ) -> Tracking:
        """Restart formations ``slots`` at step 0 from ``poses (k, n, 3)``.

        The other formations keep their state. ``episodes`` and ``rngs`` as
        ``reset``.
        """
        slots = np.asarray(slots, dtype=np.intp)
        soa = self._check_poses(poses)
        if slots.ndim != 1 or soa.shape[1] != slots.size:
            raise ValueError("need one (n, 3) start pose per slot")
        index = (
            self.table_index[slots]
            if table_index is None
            else self._check_index(table_index, slots.size)
        )
        if self._real is not None:
            self._check_episodes(slots, episodes, rngs)
        self._state = self._state.copy()  # the previous step's arrays stay valid
        self._start(slots, soa, index, episodes, rngs)
        return self.tracking

    def hold(self, slots: NDArray[np.intp]) -> None:
        """Stop the clocks of formations ``slots`` at their current step.

        A later step still moves their robots, but their clock, reference
        row and noise row stay where they are (no new noise is drawn from
        their generators) until ``reset_slots`` starts them again: the step
        of a formation that is about to restart, whose outcome is discarded.
        """
        self._clock[CLOCK_LAST, slots] = self._clock[CLOCK_STEP, slots]

    def _start(
        self,
        slots: NDArray[np.intp],
        soa: FloatArray,
        table_index: NDArray[np.intp],
        episodes: Sequence[EpisodeRealism] | None,
        rngs: Sequence[np.random.Generator] | None,
    ) -> None:
        """Put ``slots`` at step 0 of ``table_index`` from poses ``soa (3, k, n)``."""
        store = self.store
        # All formations: by a slice, so that nothing is gathered twice.
        where: NDArray[np.intp] | slice = (
            slice(None) if slots.size == self.batch_size else slots
        )
        self._clock[CLOCK_TABLE, where] = table_index
        self._clock[CLOCK_STEP, where] = 0
        self._clock[CLOCK_LAST, where] = store.last_step[table_index]
        self._graph[:, where] = store.graph[table_index].transpose(1, 0, 2)
        state = self._state
        rows = store.rows(table_index, np.zeros(slots.size, dtype=np.intp))
        if self.leader == "ideal":
            soa[:, :, 0] = rows[REF_POSE, :, 0]
        state[STATE_POSE, where] = soa
        state[STATE_ACTION, where] = 0.0
        state[STATE_ROWS, where] = rows
        del rows
        if self._real is None:
            self._track(None if isinstance(where, slice) else slots)
        else:  # every formation's measurement again: the same numbers
            self._set_episodes(slots, episodes, rngs)
            self._track(None)
            self._measure(slots)
        self._publish()

    # -------------------------------------------------------------- steps

    def step(
        self, actions: ArrayLike
    ) -> tuple[Tracking, FloatArray, NDArray[np.bool_]]:
        """Apply ``(B, n, 2)`` actions for one ``dt``, clipped to (22).

        Row 0 (the group leader) is ignored unless ``leader="agent"``.

        Returns:
            The new tracking state, the applied actions ``(B, n, 2)`` and
            ``(B, n)`` flags of the actions that were clipped.
        """
        wanted = np.asarray(actions, dtype=np.float64).transpose(2, 0, 1)
        clipped = self.advance(wanted)
        return self.tracking, self._state[STATE_ACTION].transpose(1, 2, 0), clipped

    def advance(self, wanted: FloatArray) -> NDArray[np.bool_]:
        """``step`` on ``(2, B, n)`` component-first actions; the clip flags.

        The state block (``state``, ``tracking``) holds the result.
        """
        if self._real is not None:
            return self._step_stages(wanted)[2]
        state = np.empty(self._state.shape)
        clipped = np.empty(wanted.shape[1:], dtype=bool)
        current, params, leader, with_formation, store, graph, clock = (
            self.step_arguments()
        )
        kernels.step(
            current,
            wanted,
            params,
            leader,
            with_formation,
            store,
            graph,
            clock,
            state,
            clipped,
        )
        self.take_state(state)
        return clipped

    @property
    def fused(self) -> bool:
        """Whether a step is the one kernel ``kernels.step`` (no realism stage)."""
        return self._real is None

    def step_arguments(
        self,
    ) -> tuple[FloatArray, FloatArray, int, bool, FloatArray, NDArray, NDArray]:
        """``kernels.step``'s arguments but the command and the outputs.

        ``(state, params, leader mode, with_formation, store, graph,
        clock)``, for a caller that fuses the step with its own kernels
        (``BatchedFormationEnv``); it hands the new block to ``take_state``.
        """
        return (
            self._state,
            self._params,
            self._leader_kernel,
            self.with_formation,
            self.store.data,
            self._graph,
            self._clock,
        )

    def take_state(self, state: FloatArray) -> None:
        """Make ``state`` (``kernels.step``'s ``out``) the current state block."""
        self._state = state
        self._tracking = None

    def step_pipeline(
        self, actions: ArrayLike
    ) -> tuple[Tracking, FloatArray, NDArray[np.bool_]]:
        """``step`` through the named stages one by one (whatever the options)."""
        wanted = np.asarray(actions, dtype=np.float64).transpose(2, 0, 1)
        return self._step_stages(wanted)

    # ------------------------------------------------------------ helpers

    def _check_poses(self, poses: ArrayLike) -> FloatArray:
        """Start poses ``(k, n, 3)`` as a new ``(3, k, n)`` array."""
        array = np.asarray(poses, dtype=np.float64)
        if array.ndim != 3 or array.shape[1:] != (self.n_robots, 3):
            raise ValueError(
                f"poses must have shape (B, {self.n_robots}, 3), got {array.shape}"
            )
        return array.transpose(2, 0, 1).copy()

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

    def _check_episodes(
        self,
        slots: NDArray[np.intp],
        episodes: Sequence[EpisodeRealism] | None,
        rngs: Sequence[np.random.Generator] | None,
    ) -> None:
        real = self._real
        assert real is not None
        if episodes is None or len(episodes) != slots.size:
            raise ValueError(f"with realism, need {slots.size} episode values")
        for episode in episodes:
            if episode.delay > real.max_delay:
                raise ValueError(
                    f"delay {episode.delay} beyond the simulator's {real.max_delay}"
                )
        if real.noise and (rngs is None or len(rngs) != slots.size):
            raise ValueError(f"with noise, need {slots.size} generators")

    def _set_episodes(
        self,
        slots: NDArray[np.intp],
        episodes: Sequence[EpisodeRealism] | None,
        rngs: Sequence[np.random.Generator] | None,
    ) -> None:
        """Per-formation realism values of the restarted ``slots`` (checked)."""
        assert episodes is not None and self._real is not None
        for slot, episode in zip(slots.tolist(), episodes, strict=True):
            self._pose_std[:, slot, 0] = episode.pose_std
            self._act_std[:, slot, 0] = episode.actuator_std
            self._delay[slot] = episode.delay
            self._low[:, slot] = episode.low.T
            self._high[:, slot] = episode.high.T
        if self._real.noise and self._noise is not None:
            assert rngs is not None
            self._noise.restart(slots.tolist(), rngs, self.batch_size)
