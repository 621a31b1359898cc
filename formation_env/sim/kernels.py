"""The simulator's per-step loops, compiled with numba: one call per stage.

``FormationSimulator`` steps ``B`` formations of ``n`` robots with these
kernels over component-first arrays (``(3, B, n)`` poses, ``(2, B, n)``
actions, ``(F, B, n)`` reference rows in the columns of
``layout.ROW_FIELDS``; every row and column named in ``formation_env.sim.layout``):

- ``step``: a whole ideal step: the input limits (22), the group leader,
  the exact step, the next reference rows and the tracking state;
- ``advance``: the exact zero-order-hold step of the unicycle (1);
- ``track``: the desired poses from the leaders' actual poses (SBOC (4),
  SSOC), the Kanayama errors (5) and the stage cost (13);
- ``formation``: the actual formation parameters ``(l_ij, psi_ij, beta_ij,
  l_kj)`` of every robot;
- ``agent_command``, ``agent_outputs``: ``BatchedFormationEnv``'s actions
  in and observations, rewards and clip flags out, per agent.

Each is a loop over the ``B n`` robots, so a step costs a few calls
whatever ``B`` is, where the array functions of ``formation_env.model.unicycle``,
``formation_env.model.geometry`` and ``formation_env.model.tracking`` cost ~0.5 us per
numpy call at small ``B``. Those array functions are the reference: the
kernels evaluate the same formulas, and the tests hold them to each other
to 1e-12 (and both to independent computations). They may differ in the
last bits: the kernels sum the stage cost left to right (``stage_cost``
uses a matrix product) and always wrap angles with ``mod`` (``wrap_angle``
switches to ``floor`` from 256 angles on), so a kernel's result does not
depend on ``B``. Compiled code is cached on disk (``cache=True``), so a new
process loads it in milliseconds.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..compiled import compiled
from ..model.control import law_row
from ..model.geometry import sboc_offset_row, ssoc_point_row
from ..model.unicycle import FloatArray, step_heading_row, wrap_row
from .layout import (
    CLOCK_LAST,
    CLOCK_STEP,
    CLOCK_TABLE,
    GRAPH_FIRST,
    GRAPH_SECOND,
    GRAPH_SSOC,
    INFO_ROWS,
    OBS_OMEGA_R,
    OBS_SIZE,
    OBS_THETA_E,
    OBS_V_R,
    OBS_X_E,
    OBS_Y_E,
    PARAM_DT,
    PARAM_HIGH,
    PARAM_LAW,
    PARAM_LOW,
    PARAM_TOLERANCE,
    PARAM_WEIGHTS,
    REF_BEARING,
    REF_DEVIATION,
    REF_OFFSET_X,
    REF_OFFSET_Y,
    REF_OMEGA_R,
    REF_SEPARATION,
    REF_SEPARATION2,
    REF_THETA,
    REF_V_R,
    REF_X,
    REF_Y,
    ROW_SIZE,
    STATE_ACTION,
    STATE_COST,
    STATE_DESIRED,
    STATE_FORMATION,
    STATE_OBSERVATION,
    STATE_POSE,
    STATE_ROWS,
)

BoolArray = NDArray[np.bool_]
IndexArray = NDArray[np.intp]


_wrap = wrap_row
"""``angle`` wrapped to ``[-pi, pi)``, as ``unicycle.wrap_angle`` (compiled)."""


CHUNK = 64
"""Formations per block of ``step``. Each stage runs over a block before the
next (a formation's stages in order, as before): the block's rows stay in
the cache, and a stage is called once a block, not once a formation (a
compiled call that takes arrays counts a reference of each, atomically: a
fifth of the step's time when the stages were called per formation)."""


@compiled
def _clip_range(
    start: int,
    stop: int,
    wanted: FloatArray,
    low: FloatArray,
    high: FloatArray,
    tolerance: float,
    act: FloatArray,
    clipped: BoolArray,
) -> None:
    """Clip formations ``start:stop``'s ``(2, B, n)`` actions to ``[low, high]`` (22).

    Into ``act``; ``clipped[b, j]`` is True where either input moved by more
    than ``tolerance`` (round-off at the limits is not clipping).
    """
    for b in range(start, stop):
        for j in range(wanted.shape[2]):
            flag = False
            for c in range(2):
                value = wanted[c, b, j]
                bounded = max(min(value, high[c]), low[c])
                act[c, b, j] = bounded
                if abs(bounded - value) > tolerance:
                    flag = True
            clipped[b, j] = flag


@compiled
def _advance_range(
    start: int,
    stop: int,
    pose: FloatArray,
    act: FloatArray,
    dt: float,
    out: FloatArray,
    heading: FloatArray,
) -> None:
    """``advance`` for formations ``start:stop``: the one exact step (1).

    ``unicycle.step_heading_row`` on each robot's ``cos, sin`` of its
    heading; the new heading's ``cos, sin`` go to ``heading[:, b - start,
    j]`` (``(2, >= stop - start, n)``), for the tracking errors (5).
    """
    for b in range(start, stop):
        for j in range(pose.shape[2]):
            theta = pose[2, b, j]
            x, y, theta, cos_t, sin_t = step_heading_row(
                pose[0, b, j],
                pose[1, b, j],
                theta,
                math.cos(theta),
                math.sin(theta),
                act[0, b, j],
                act[1, b, j],
                dt,
            )
            out[0, b, j] = x
            out[1, b, j] = y
            out[2, b, j] = theta
            heading[0, b - start, j] = cos_t
            heading[1, b - start, j] = sin_t


@compiled
def advance(pose: FloatArray, act: FloatArray, dt: float, out: FloatArray) -> None:
    """Exact step of eq. (1) under constant ``(2, B, n)`` inputs for ``dt``.

    With ``h = omega dt / 2``: the chord ``v dt sin(h) / h`` along ``theta +
    h``, then ``theta + 2 h`` wrapped (``unicycle.unicycle_step``). ``out``
    ``(3, B, n)`` may not be ``pose``.
    """
    headings = np.empty((2, pose.shape[1], pose.shape[2]))
    advance_with_headings(pose, act, dt, out, headings)


@compiled
def advance_with_headings(
    pose: FloatArray, act: FloatArray, dt: float, out: FloatArray, headings: FloatArray
) -> None:
    """``advance``, and the new headings' ``cos, sin`` into ``(2, B, n)`` ``headings``.

    The numbers of the fused ``step`` (``unicycle.step_heading_row``), for
    ``track_with_headings``.
    """
    _advance_range(0, pose.shape[1], pose, act, dt, out, headings)


@compiled
def track(
    pose: FloatArray,
    rows: FloatArray,
    first: IndexArray,
    second: IndexArray,
    ssoc: BoolArray,
    weights: FloatArray,
    desired: FloatArray,
    observation: FloatArray,
    cost: FloatArray,
) -> None:
    """Desired poses, observations and stage costs of every robot.

    Robot 0 (the group leader) is to be on its reference pose. A follower
    ``j`` with leader ``i = first[b, j]`` has the SBOC desired pose (4)
    ``p_i + l (cos(theta_i + psi), sin(theta_i + psi))``, ``theta_i -
    beta``; with SSOC (``ssoc[b, j]``, second leader ``k = second[b, j]``)
    its position is ``geometry.ssoc_point_row`` (the circles' intersection,
    continuous in the leaders) with the SBOC position as the prediction.
    Then the Kanayama error (5) ``R(theta)^T (p_d - p)``, ``wrap(theta_d -
    theta)``, the observation ``(x_e, y_e, theta_e, v_r, omega_r)`` and
    ``L = q1 x_e^2 + q2 y_e^2 + q3 theta_e^2`` (13).

    Args:
        pose: ``(3, B, n)`` actual poses.
        rows: ``(F, B, n)`` reference rows (``layout.ROW_FIELDS``).
        first: ``(B, n)`` index of each robot's first leader.
        second: ``(B, n)`` index of each robot's second leader.
        ssoc: ``(B, n)`` whether the robot uses SSOC.
        weights: ``(3,)`` ``q1, q2, q3``.
        desired: ``(3, B, n)`` out.
        observation: ``(5, B, n)`` out.
        cost: ``(B, n)`` out.
    """
    _track_range(
        0,
        pose.shape[1],
        pose,
        rows,
        first,
        second,
        ssoc,
        weights,
        desired,
        observation,
        cost,
        False,
        desired,  # no formation: not written
        False,
        desired,  # no headings: cosines and sines taken here
        False,
        desired,  # no offsets: from the rows' separations and bearings
    )


@compiled
def track_with_headings(
    pose: FloatArray,
    rows: FloatArray,
    first: IndexArray,
    second: IndexArray,
    ssoc: BoolArray,
    weights: FloatArray,
    desired: FloatArray,
    observation: FloatArray,
    cost: FloatArray,
    headings: FloatArray,
    ideal_leader: bool,
) -> None:
    """``track`` with the ``(2, B, n)`` headings of ``advance_with_headings``.

    The fused ``step``'s numbers, to the last bit: with ``ideal_leader`` the
    group leader was put on its reference pose after the step, and its
    ``cos, sin`` are taken again (as ``step`` does).
    """
    if ideal_leader:
        for b in range(pose.shape[1]):
            headings[0, b, 0] = math.cos(pose[2, b, 0])
            headings[1, b, 0] = math.sin(pose[2, b, 0])
    _track_range(
        0,
        pose.shape[1],
        pose,
        rows,
        first,
        second,
        ssoc,
        weights,
        desired,
        observation,
        cost,
        False,
        desired,  # no formation: not written
        True,
        headings,
        False,
        desired,  # no offsets: from the rows' separations and bearings
    )


@compiled
def _track_range(
    start: int,
    stop: int,
    pose: FloatArray,
    rows: FloatArray,
    first: IndexArray,
    second: IndexArray,
    ssoc: BoolArray,
    weights: FloatArray,
    desired: FloatArray,
    observation: FloatArray,
    cost: FloatArray,
    with_formation: bool,
    actual: FloatArray,
    with_headings: bool,
    headings: FloatArray,
    with_offsets: bool,
    offsets: FloatArray,
) -> None:
    """``track`` for formations ``start:stop`` (and ``formation``).

    Each robot's heading's cosine and sine are taken once, for its own
    errors (5) and its followers' desired poses; with ``with_headings`` they
    are ``headings[:, b - start, j]`` (``_advance_range``'s turned ones), and
    ``formation`` (with ``with_formation``, into ``actual``) takes libm's
    again, so that it is ``formation``'s number on demand to the bit. The SBOC desired
    position (4) is the offset ``l (cos psi, sin psi)`` turned by the
    leader's heading: ``offsets[:, b - start, j]`` with ``with_offsets``
    (the store's, ``layout.REF_OFFSET_X``), else ``geometry.sboc_offset_row``
    of the rows (the same numbers).
    """
    q1, q2, q3 = weights[0], weights[1], weights[2]
    heading = np.empty((2, pose.shape[2]))
    for b in range(start, stop):
        for j in range(pose.shape[2]):
            if with_headings:
                heading[0, j] = headings[0, b - start, j]
                heading[1, j] = headings[1, b - start, j]
            else:
                theta = pose[2, b, j]
                heading[0, j] = math.cos(theta)
                heading[1, j] = math.sin(theta)
        for j in range(pose.shape[2]):
            if j == 0:
                xd = rows[REF_X, b, 0]
                yd = rows[REF_Y, b, 0]
                td = rows[REF_THETA, b, 0]
            else:
                i = first[b, j]
                xi = pose[0, b, i]
                yi = pose[1, b, i]
                separation = rows[REF_SEPARATION, b, j]
                if with_offsets:
                    along = offsets[0, b - start, j]
                    across = offsets[1, b - start, j]
                else:
                    along, across = sboc_offset_row(
                        separation, rows[REF_BEARING, b, j]
                    )
                cos_i = heading[0, i]
                sin_i = heading[1, i]
                turned_x = cos_i * along
                turned_x -= sin_i * across
                turned_y = sin_i * along
                turned_y += cos_i * across
                xd = xi + turned_x
                yd = yi + turned_y
                td = _wrap(pose[2, b, i] - rows[REF_DEVIATION, b, j])
                if ssoc[b, j]:
                    k = second[b, j]
                    xd, yd = ssoc_point_row(
                        xi,
                        yi,
                        pose[0, b, k],
                        pose[1, b, k],
                        separation,
                        rows[REF_SEPARATION2, b, j],
                        xd,
                        yd,
                    )
            desired[0, b, j] = xd
            desired[1, b, j] = yd
            desired[2, b, j] = td
            theta = pose[2, b, j]
            dx = xd - pose[0, b, j]
            dy = yd - pose[1, b, j]
            cos_t = heading[0, j]
            sin_t = heading[1, j]
            x_e = cos_t * dx
            x_e += sin_t * dy
            y_e = cos_t * dy
            y_e -= sin_t * dx
            theta_e = _wrap(td - theta)
            observation[OBS_X_E, b, j] = x_e
            observation[OBS_Y_E, b, j] = y_e
            observation[OBS_THETA_E, b, j] = theta_e
            observation[OBS_V_R, b, j] = rows[REF_V_R, b, j]
            observation[OBS_OMEGA_R, b, j] = rows[REF_OMEGA_R, b, j]
            cost[b, j] = q1 * (x_e * x_e) + q2 * (y_e * y_e) + q3 * (theta_e * theta_e)
        if with_formation:
            for j in range(pose.shape[2]):
                i = first[b, j]
                k = second[b, j]
                ti = pose[2, b, i]
                if with_headings:  # libm's of the heading, as ``formation``
                    cos_i = math.cos(ti)
                    sin_i = math.sin(ti)
                else:
                    cos_i = heading[0, i]
                    sin_i = heading[1, i]
                separation, bearing, deviation, separation_kj = _formation_row(
                    pose[0, b, j],
                    pose[1, b, j],
                    pose[2, b, j],
                    pose[0, b, i],
                    pose[1, b, i],
                    ti,
                    cos_i,
                    sin_i,
                    pose[0, b, k],
                    pose[1, b, k],
                )
                actual[0, b, j] = separation
                actual[1, b, j] = bearing
                actual[2, b, j] = deviation
                actual[3, b, j] = separation_kj


LEADER_AGENT, LEADER_LAW, LEADER_IDEAL = 0, 2, 3
"""How ``step`` moves robot 0: as commanded, by the RH-LF law on its
observation, or exactly on its reference."""


@compiled
def _formation_row(
    xj: float,
    yj: float,
    tj: float,
    xi: float,
    yi: float,
    ti: float,
    cos_i: float,
    sin_i: float,
    xk: float,
    yk: float,
) -> tuple[float, float, float, float]:
    """``(l_ij, psi_ij, beta_ij, l_kj)`` of robot ``j`` (``cos_i, sin_i`` of ``ti``)."""
    dx = xj - xi
    dy = yj - yi
    fwd = cos_i * dx
    fwd += sin_i * dy
    left = cos_i * dy
    left -= sin_i * dx
    return (
        math.hypot(fwd, left),
        math.atan2(left, fwd),
        _wrap(-(tj - ti)),
        math.hypot(xj - xk, yj - yk),
    )


@compiled
def _formation_range(
    start: int,
    stop: int,
    pose: FloatArray,
    first: IndexArray,
    second: IndexArray,
    out: FloatArray,
) -> None:
    """``formation`` for formations ``start:stop``."""
    for b in range(start, stop):
        for j in range(pose.shape[2]):
            i = first[b, j]
            k = second[b, j]
            ti = pose[2, b, i]
            separation, bearing, deviation, separation_kj = _formation_row(
                pose[0, b, j],
                pose[1, b, j],
                pose[2, b, j],
                pose[0, b, i],
                pose[1, b, i],
                ti,
                math.cos(ti),
                math.sin(ti),
                pose[0, b, k],
                pose[1, b, k],
            )
            out[0, b, j] = separation
            out[1, b, j] = bearing
            out[2, b, j] = deviation
            out[3, b, j] = separation_kj


@compiled
def formation(
    pose: FloatArray, first: IndexArray, second: IndexArray, out: FloatArray
) -> None:
    """Actual ``(l_ij, psi_ij, beta_ij, l_kj)`` of every robot, into ``(4, B, n)``.

    With ``d = R(theta_i)^T (p_j - p_i)``: ``l_ij = |d|``, ``psi_ij =
    atan2(d_y, d_x)``, ``beta_ij = wrap(theta_i - theta_j)``
    (``geometry.formation_parameters``), and ``l_kj = |p_j - p_k|``.
    """
    _formation_range(0, pose.shape[1], pose, first, second, out)


@compiled
def _command_leaders(
    start: int,
    stop: int,
    leader_mode: int,
    previous: FloatArray,
    law: FloatArray,
    act: FloatArray,
    clipped: BoolArray,
) -> None:
    """The group leader's command in formations ``start:stop``, unflagged.

    The RH-LF law (14) on its ``previous`` observation (``LEADER_LAW``), or
    its reference velocities (``LEADER_IDEAL``), into ``act``.
    """
    for b in range(start, stop):
        clipped[b, 0] = False
        if leader_mode == LEADER_LAW:
            v, omega, _, _, _, _, _ = law_row(
                previous[OBS_X_E, b, 0],
                previous[OBS_Y_E, b, 0],
                previous[OBS_THETA_E, b, 0],
                previous[OBS_V_R, b, 0],
                previous[OBS_OMEGA_R, b, 0],
                law,
            )
            act[0, b, 0] = v
            act[1, b, 0] = omega
        else:
            act[0, b, 0] = previous[OBS_V_R, b, 0]
            act[1, b, 0] = previous[OBS_OMEGA_R, b, 0]


@compiled
def step(
    state: FloatArray,
    wanted: FloatArray,
    params: FloatArray,
    leader_mode: int,
    with_formation: bool,
    store: FloatArray,
    graph: IndexArray,
    clock: IndexArray,
    out: FloatArray,
    clipped: BoolArray,
) -> None:
    """One step of every formation, every realism stage off (the fused pipeline).

    The stages of ``FormationSimulator``'s pipeline, per formation ``b``:
    *limits*: the ``(2, B, n)`` ``wanted`` actions clipped to (22) into the
    action rows of ``out`` (``clipped`` where either input moved by more than
    the tolerance); *command* of the group leader, unflagged: the RH-LF law
    (14) on its observation in ``state`` (``LEADER_LAW``), or its reference
    velocities (``LEADER_IDEAL``, then it is put on its next reference pose);
    *advance*: the exact step (1); *reference rows*: the clock's step
    advanced (up to its last step) and the ``ROW_FIELDS`` columns of its
    row of ``store (S, T, F, n)`` gathered; *tracking*: desired poses,
    observations and costs (as ``track``), and with ``with_formation`` the
    actual formation parameters (as ``formation``).

    Args:
        state: ``(K, B, n)`` the current state block (read only): ``K`` is
            ``STATE_SIZE``, or ``STATE_SIZE_NO_FORMATION`` without
            ``with_formation``.
        wanted: ``(2, B, n)`` the commanded actions.
        params: ``(PARAM_SIZE,)`` limits, tolerance, ``dt``, weights, law.
        leader_mode: ``LEADER_AGENT``, ``LEADER_LAW`` or ``LEADER_IDEAL``.
        with_formation: Also compute the actual formation parameters.
        store: ``(S, T, F, n)`` the reference tables.
        graph: ``(3, B, n)`` first leader, second leader, SSOC flag.
        clock: ``(3, B)`` table, step (advanced here) and last step.
        out: ``(K, B, n)`` the new state block.
        clipped: ``(B, n)`` out.
    """
    low = params[PARAM_LOW]
    high = params[PARAM_HIGH]
    tolerance = params[PARAM_TOLERANCE]
    dt = params[PARAM_DT]
    weights = params[PARAM_WEIGHTS]
    law = params[PARAM_LAW]
    pose = state[STATE_POSE]
    previous = state[STATE_OBSERVATION]
    new_pose = out[STATE_POSE]
    act = out[STATE_ACTION]
    rows = out[STATE_ROWS]
    desired = out[STATE_DESIRED]
    observation = out[STATE_OBSERVATION]
    cost = out[STATE_COST]
    actual = out[STATE_FORMATION]
    first = graph[GRAPH_FIRST]
    second = graph[GRAPH_SECOND]
    ssoc = graph[GRAPH_SSOC]
    n = store.shape[3]
    batch = pose.shape[1]
    headings = np.empty((2, CHUNK, n))
    offsets = np.empty((2, CHUNK, n))
    for start in range(0, batch, CHUNK):
        stop = min(start + CHUNK, batch)
        _clip_range(start, stop, wanted, low, high, tolerance, act, clipped)
        if leader_mode != LEADER_AGENT:
            _command_leaders(start, stop, leader_mode, previous, law, act, clipped)
        _advance_range(start, stop, pose, act, dt, new_pose, headings)
        for b in range(start, stop):
            k = min(clock[CLOCK_STEP, b] + 1, clock[CLOCK_LAST, b])
            clock[CLOCK_STEP, b] = k
            table = clock[CLOCK_TABLE, b]
            for f in range(ROW_SIZE):
                for j in range(n):
                    rows[f, b, j] = store[table, k, f, j]
            for j in range(n):
                offsets[0, b - start, j] = store[table, k, REF_OFFSET_X, j]
                offsets[1, b - start, j] = store[table, k, REF_OFFSET_Y, j]
            if leader_mode == LEADER_IDEAL:
                new_pose[0, b, 0] = rows[REF_X, b, 0]
                new_pose[1, b, 0] = rows[REF_Y, b, 0]
                theta = rows[REF_THETA, b, 0]
                new_pose[2, b, 0] = theta
                headings[0, b - start, 0] = math.cos(theta)
                headings[1, b - start, 0] = math.sin(theta)
        _track_range(
            start,
            stop,
            new_pose,
            rows,
            first,
            second,
            ssoc,
            weights,
            desired,
            observation,
            cost,
            with_formation,
            actual,
            True,
            headings,
            True,
            offsets,
        )


@compiled
def agent_command(
    actions: FloatArray,
    agent_rows: IndexArray,
    normalize: bool,
    centre: FloatArray,
    scale: FloatArray,
    command: FloatArray,
    normalized_clipped: BoolArray,
) -> int:
    """The ``(2, B, n)`` command from the ``(B, m, 2)`` actions of the agents.

    Agent ``a`` drives robot ``agent_rows[a]``. With ``normalize`` each
    action is first bounded to ``[-1, 1]`` (``normalized_clipped`` says
    where that changed it) and mapped to ``centre[a] + scale[a] * action``.
    Returns the flat index ``b m + a`` of the first action that is not
    finite, having written nothing, or -1.
    """
    batch, agents, _ = actions.shape
    for b in range(batch):
        for a in range(agents):
            if not (np.isfinite(actions[b, a, 0]) and np.isfinite(actions[b, a, 1])):
                return b * agents + a
    for b in range(batch):
        for a in range(agents):
            j = agent_rows[a]
            if normalize:
                changed = False
                for c in range(2):
                    value = actions[b, a, c]
                    bounded = max(min(value, 1.0), -1.0)
                    if bounded != value:
                        changed = True
                    command[c, b, j] = bounded * scale[a, c] + centre[a, c]
                normalized_clipped[b, a] = changed
            else:
                command[0, b, j] = actions[b, a, 0]
                command[1, b, j] = actions[b, a, 1]
                normalized_clipped[b, a] = False
    return -1


@compiled
def agent_outputs(
    state: FloatArray,
    clipped: BoolArray,
    normalized_clipped: BoolArray,
    agent_rows: IndexArray,
    dt: float,
    bound: float,
    step_count: IndexArray,
    episode_steps: IndexArray,
    agent_observation: NDArray[np.float32],
    reward: FloatArray,
    agent_clipped: BoolArray,
    done: BoolArray,
    info: FloatArray,
) -> int:
    """Per agent: float32 observation, reward ``-L dt``, clipped; the episode clock.

    Every formation's ``step_count`` advances by one, and ``done`` says where
    it reached ``episode_steps``. With a non-empty ``info`` ``(B, m,
    INFO_SIZE)``, the state rows ``layout.INFO_ROWS`` of each agent's robot
    are copied into it (the fields ``layout.INFO_FIELDS``).

    Args:
        state: ``(STATE_SIZE, B, n)`` the state block after the step.
        clipped: ``(B, n)`` the robots' actions were clipped (22).
        normalized_clipped: ``(B, m)`` bounding to ``[-1, 1]`` changed them.
        agent_rows: ``(m,)`` the robot of each agent.
        dt: The control period in s.
        bound: ``x_e, y_e`` are observed clipped to ``[-bound, bound]`` (inf: not).
        step_count: ``(B,)`` steps taken in the episode (advanced here).
        episode_steps: ``(B,)`` the episode's length in steps.
        agent_observation: ``(B, m, OBS_SIZE)`` out.
        reward: ``(B, m)`` out.
        agent_clipped: ``(B, m)`` out.
        done: ``(B,)`` out.
        info: ``(B, m, INFO_SIZE)`` out, or ``(0, 0, 0)``: no infos.

    Returns:
        The number of formations whose episode reached its end.
    """
    batch = state.shape[1]
    ended = 0
    infos = info.shape[0] > 0
    rows = INFO_ROWS
    observation = state[STATE_OBSERVATION]
    for b in range(batch):
        count = step_count[b] + 1
        step_count[b] = count
        end = count >= episode_steps[b]
        done[b] = end
        if end:
            ended += 1
        for a in range(agent_rows.shape[0]):
            j = agent_rows[a]
            for c in range(OBS_SIZE):
                value = observation[c, b, j]
                if c == OBS_X_E or c == OBS_Y_E:
                    value = max(min(value, bound), -bound)
                agent_observation[b, a, c] = np.float32(value)
            reward[b, a] = state[STATE_COST, b, j] * -dt
            agent_clipped[b, a] = clipped[b, j] or normalized_clipped[b, a]
            if infos:
                for k in range(rows.shape[0]):
                    info[b, a, k] = state[rows[k], b, j]
    return ended


@compiled
def agent_step(
    actions: FloatArray,
    agent_rows: IndexArray,
    normalize: bool,
    centre: FloatArray,
    scale: FloatArray,
    command: FloatArray,
    normalized_clipped: BoolArray,
    state: FloatArray,
    params: FloatArray,
    leader_mode: int,
    with_formation: bool,
    store: FloatArray,
    graph: IndexArray,
    clock: IndexArray,
    out: FloatArray,
    clipped: BoolArray,
    bound: float,
    step_count: IndexArray,
    episode_steps: IndexArray,
    agent_observation: NDArray[np.float32],
    reward: FloatArray,
    agent_clipped: BoolArray,
    done: BoolArray,
    info: FloatArray,
) -> tuple[int, int]:
    """``agent_command``, ``step`` and ``agent_outputs`` in one call.

    Returns ``agent_command``'s flat index of a non-finite action (having
    written nothing, not stepped) or -1, and ``agent_outputs``' count of
    ended episodes.
    """
    bad = agent_command(
        actions, agent_rows, normalize, centre, scale, command, normalized_clipped
    )
    if bad >= 0:
        return bad, 0
    step(
        state,
        command,
        params,
        leader_mode,
        with_formation,
        store,
        graph,
        clock,
        out,
        clipped,
    )
    ended = agent_outputs(
        out,
        clipped,
        normalized_clipped,
        agent_rows,
        params[PARAM_DT],
        bound,
        step_count,
        episode_steps,
        agent_observation,
        reward,
        agent_clipped,
        done,
        info,
    )
    return -1, ended
