"""The named stages of the simulator's step, one method each.

``FormationSimulator`` (``formation_env.sim.simulator``) runs them in order when
a realism stage is on (``step_pipeline`` runs them always): command ->
limits -> avoidance -> actuator noise -> advance -> reference rows ->
tracking -> measurement -> publish. Each reads and writes the simulator's
state block (rows ``formation_env.sim.layout.STATE_*``) and does nothing when its
option is
off; the compiled kernel ``kernels.step`` is the same pipeline with every
realism stage off, fused.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..model.control import RHLFGains, rhlf_action
from ..model.unicycle import FloatArray
from . import kernels
from .avoidance import avoidance_override
from .layout import (
    CLOCK_LAST,
    CLOCK_STEP,
    CLOCK_TABLE,
    GRAPH_FIRST,
    GRAPH_SECOND,
    GRAPH_SSOC,
    NOISE_ACTUATOR,
    NOISE_POSE,
    OBS_ERROR,
    OBS_SIZE,
    PARAM_WEIGHTS,
    REF_POSE,
    REF_VELOCITY,
    STATE_ACTION,
    STATE_COST,
    STATE_DESIRED,
    STATE_FORMATION,
    STATE_OBSERVATION,
    STATE_POSE,
    STATE_ROWS,
)
from .obstacles import FAR, contacts, nearest_obstacle, nearest_robot
from .realism import DelayLine, NoiseStream, SimRealism, measured_poses
from .reference_store import ReferenceStore

CLIP_TOLERANCE = 1e-6
"""Actions beyond the limits (22) by at most this much are not flagged as clipped."""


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


class PipelineStages:
    """The stages of ``FormationSimulator.step`` (a mixin of its state)."""

    dt: float
    leader: str
    leader_gains: RHLFGains
    with_formation: bool
    store: ReferenceStore
    safety: Safety | None
    avoiding: NDArray[np.bool_] | None
    _real: SimRealism | None
    _state: FloatArray  # (K, B, n) the state block
    _graph: NDArray[np.intp]  # (3, B, n)
    _clock: NDArray[np.intp]  # (3, B)
    _params: FloatArray
    _low: FloatArray  # (2, B, n) each robot's limits (22)
    _high: FloatArray
    _pose_std: FloatArray  # (3, B, 1)
    _act_std: FloatArray  # (2, B, 1)
    _delay: NDArray[np.intp]  # (B,)
    _noise: NoiseStream | None
    _delay_line: DelayLine | None
    _error: FloatArray  # (3, B, n) the true errors (with realism)
    _tracking: Tracking | None

    def _step_stages(
        self, wanted: FloatArray
    ) -> tuple[Tracking, FloatArray, NDArray[np.bool_]]:
        previous = self._state
        state = np.empty(previous.shape)
        act = self._command(wanted)
        clipped = self._limits(act, wanted)
        self._avoidance(act)
        self._actuator_noise(act)
        headings = self._advance(act, state)
        self._reference_rows(state)
        self._state = state
        everyone = None
        self._track(everyone, headings)
        self._measure(everyone)
        return self._publish(), state[STATE_ACTION].transpose(1, 2, 0), clipped

    # -------------------------------------------------------------- stages

    def _command(self, wanted: FloatArray) -> FloatArray:
        """Stage 1: the commands ``(2, B, n)``, with the leader's own."""
        act = wanted.copy()
        if self.leader == "rhlf":
            observation = self._state[STATE_OBSERVATION][:, :, 0].T
            act[:, :, 0] = rhlf_action(observation, self.leader_gains).T
        return act

    def _limits(self, act: FloatArray, wanted: FloatArray) -> NDArray[np.bool_]:
        """Stage 2: ``act`` clipped to each robot's limits (22); the clip flags."""
        np.minimum(act, self._high, out=act)
        np.maximum(act, self._low, out=act)
        # Round-off is not clipping: float32(0.6) of the action Box, or the
        # normalized +1 mapped to 0.6 + 1 ulp, are on the limit.
        excess = np.abs(act - wanted) > CLIP_TOLERANCE
        clipped = excess[0] | excess[1]
        if self.leader != "agent":
            clipped[:, 0] = False
        return clipped

    def _avoidance(self, act: FloatArray) -> None:
        """Stage 3: the A3 layer overrides ``act`` near hazards (in place)."""
        real = self._real
        if real is None or real.avoidance_distance is None:
            return
        store, tables = self.store, self._clock[CLOCK_TABLE]
        has = store.has_obstacles
        layer = avoidance_override(
            self._state[STATE_POSE].transpose(1, 2, 0),
            act.transpose(1, 2, 0),
            self.dt,
            real.safety_radius or 0.0,
            real.avoidance_distance,
            self._high[1],
            store.obstacles[tables] if has else None,
            store.obstacle_mask[tables] if has else None,
        )
        act[...] = layer.command.transpose(2, 0, 1)
        np.minimum(act, self._high, out=act)
        np.maximum(act, self._low, out=act)
        self.avoiding = layer.active
        if self.leader == "ideal":
            self.avoiding[:, 0] = False

    def _actuator_noise(self, act: FloatArray) -> None:
        """Stage 4: Gaussian noise on ``act``, clipped again (in place)."""
        if self._noise is None or not self._real or not self._real.noise:
            return
        act += self._act_std * self._noise.rows(self._clock[CLOCK_STEP])[NOISE_ACTUATOR]
        np.minimum(act, self._high, out=act)
        np.maximum(act, self._low, out=act)

    def _advance(self, act: FloatArray, state: FloatArray) -> FloatArray:
        """Stage 5: the exact step (1) of ``act`` into ``state``'s poses.

        Returns the new headings' ``(2, B, n)`` cosines and sines, for the
        tracking stage (the fused step's numbers).
        """
        if self.leader == "ideal":
            act[:, :, 0] = self._state[STATE_ROWS][REF_VELOCITY, :, 0]
        state[STATE_ACTION] = act
        headings = np.empty((2,) + act.shape[1:])
        kernels.advance_with_headings(
            self._state[STATE_POSE], act, self.dt, state[STATE_POSE], headings
        )
        return headings

    def _reference_rows(self, state: FloatArray) -> None:
        """Stage 6: every clock advances; the rows of the new step into ``state``."""
        clock = self._clock
        clock[CLOCK_STEP] += 1
        np.minimum(clock[CLOCK_STEP], clock[CLOCK_LAST], out=clock[CLOCK_STEP])
        rows = self.store.rows(clock[CLOCK_TABLE], clock[CLOCK_STEP])
        state[STATE_ROWS] = rows
        if self.leader == "ideal":
            state[STATE_POSE][:, :, 0] = rows[REF_POSE, :, 0]

    def _track(
        self, slots: NDArray[np.intp] | None, headings: FloatArray | None = None
    ) -> None:
        """Stage 7: desired poses, true observations, costs (of ``slots``).

        ``headings``: every robot's ``cos, sin`` of its heading from the
        advance stage (``slots`` None), else they are taken here.
        """
        state = self._state
        if slots is None:  # straight into the state's rows
            graph, pose, rows = self._graph, state[STATE_POSE], state[STATE_ROWS]
            desired, observation = state[STATE_DESIRED], state[STATE_OBSERVATION]
            cost = state[STATE_COST]
            actual = state[STATE_FORMATION] if self.with_formation else None
        else:
            graph = self._graph[:, slots]
            pose, rows = state[STATE_POSE][:, slots], state[STATE_ROWS][:, slots]
            shape = pose.shape[1:]
            desired, observation = np.empty((3,) + shape), np.empty((OBS_SIZE,) + shape)
            cost = np.empty(shape)
            actual = np.empty((4,) + shape) if self.with_formation else None
        self._track_into(pose, rows, graph, (desired, observation, cost), headings)
        if actual is not None:
            kernels.formation(pose, graph[GRAPH_FIRST], graph[GRAPH_SECOND], actual)
        if slots is not None:
            state[STATE_DESIRED, slots] = desired
            state[STATE_OBSERVATION, slots] = observation
            state[STATE_COST, slots] = cost
            if actual is not None:
                state[STATE_FORMATION, slots] = actual
        if self._real is not None:
            self._error = state[STATE_OBSERVATION][OBS_ERROR].copy()

    def _measure(self, restarted: NDArray[np.intp] | None) -> None:
        """Stage 8: what the robots observe: measured (noise), then delayed.

        The state's observations hold the true ones on entry and the
        observed ones on exit. Recomputing a formation that was not restarted
        gives the same numbers (the same noise rows and ring slots).
        """
        real = self._real
        if real is None:
            return
        state = self._state
        observed = state[STATE_OBSERVATION]
        if real.noise and self._noise is not None:
            noise = self._noise.rows(self._clock[CLOCK_STEP])
            measured = measured_poses(
                state[STATE_POSE], self._pose_std, noise[NOISE_POSE]
            )
            observed = self._observe_from(measured)
        if self._delay_line is not None:
            if restarted is not None:
                self._delay_line.restart(
                    restarted, observed[:, restarted], self._state.shape[1]
                )
            observed = self._delay_line.push(
                self._clock[CLOCK_STEP], observed, self._delay
            )
        state[STATE_OBSERVATION] = observed
        if real.safety_radius is not None:
            self.safety = self._safety(real.safety_radius)

    def _publish(self) -> Tracking:
        """Stage 9: the ``Tracking`` view of the state."""
        self._tracking = None
        return self.tracking

    @property
    def tracking(self) -> Tracking:
        """The tracking state of the current step (``(B, n, ...)`` views)."""
        if self._tracking is not None:
            return self._tracking
        state = self._state
        observation = state[STATE_OBSERVATION].transpose(1, 2, 0)
        error = (
            observation[..., OBS_ERROR]
            if self._real is None
            else self._error.transpose(1, 2, 0)
        )
        self._tracking = Tracking(
            state[STATE_DESIRED].transpose(1, 2, 0),
            error,
            observation,
            state[STATE_COST],
        )
        return self._tracking

    def _observe_from(self, measured: FloatArray) -> FloatArray:
        """The observations ``(5, B, n)`` seen from measured poses ``(3, B, n)``."""
        shape = measured.shape[1:]
        observation = np.empty((OBS_SIZE,) + shape)
        self._track_into(
            measured,
            self._state[STATE_ROWS],
            self._graph,
            (np.empty((3,) + shape), observation, np.empty(shape)),
        )
        return observation

    def _track_into(
        self,
        pose: FloatArray,
        rows: FloatArray,
        graph: NDArray[np.intp],
        out: tuple[FloatArray, FloatArray, FloatArray],
        headings: FloatArray | None = None,
    ) -> None:
        """``kernels.track`` of ``pose`` on ``rows``: desired, observation, cost.

        With the advance stage's ``headings``: ``kernels.track_with_headings``.
        """
        args = (
            pose,
            rows,
            graph[GRAPH_FIRST],
            graph[GRAPH_SECOND],
            graph[GRAPH_SSOC].astype(bool),
            self._params[PARAM_WEIGHTS],
            *out,
        )
        if headings is None:
            kernels.track(*args)
        else:
            kernels.track_with_headings(*args, headings, self.leader == "ideal")

    def _safety(self, radius: float) -> Safety:
        """Distances and contacts of the true poses."""
        poses = self._state[STATE_POSE].transpose(1, 2, 0)
        robot = nearest_robot(poses)
        store, tables = self.store, self._clock[CLOCK_TABLE]
        if store.has_obstacles:
            obstacle = nearest_obstacle(
                poses[..., :2], store.obstacles[tables], store.obstacle_mask[tables]
            )
        else:
            obstacle = np.full(robot.shape, FAR)
        return Safety(robot, obstacle, contacts(robot, obstacle, radius))
