"""The paper's Assumption A3: an embedded obstacle-avoidance layer on every robot.

The paper assumes (A3) that each robot has a low-level layer that keeps it
clear of the others and of obstacles, and leaves it out of the analysis.
This module is such a layer, a pure function of the poses, the commands
and the obstacles, applied after the controller (or the agent) and before
the actuators:

* a *hazard* of robot ``j`` is another robot (contact at a centre distance
  of ``2 r``) or an obstacle (contact at a distance ``r`` from its nearest
  boundary point; inside it, the hazard is deeper inside), with the gap
  ``g`` = distance minus contact distance and the unit direction ``u``
  from the robot to it;
* *braking*: within ``g < distance`` of a hazard, the robot's closing speed
  ``c = v (cos theta, sin theta) . u`` may be at most
  ``share * max(g, 0) / dt`` (``share`` = 1/4 for a robot, which brakes
  too, and 1/2 for an obstacle), so that every step closes at most half of
  the gap: ``v`` is scaled down (never reversed) until every hazard
  satisfies it. Moving away is never restricted;
* *steering*: while it closes on a hazard within ``distance``, the robot
  also turns away from the nearest one at ``turn_rate (1 - g / distance)``
  (away from the side the hazard is on, relative to the direction of motion;
  to the right when it is dead ahead), so that it does not stay stuck in
  front of it.

The caller clips the result to the robot's input limits. The layer sees
the true poses (its range sensing is taken as exact).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..model.unicycle import FloatArray
from .obstacles import obstacle_distances

ROBOT_SHARE = 0.25
"""Fraction of the gap to another robot that one robot may close per step."""

OBSTACLE_SHARE = 0.5
"""Fraction of the gap to an obstacle that a robot may close per step."""


class Avoidance(NamedTuple):
    """The layer's output: the commands and which robots it overrode."""

    command: FloatArray  # (..., n, 2)
    active: NDArray[np.bool_]  # (..., n) the command was changed


def avoidance_override(
    poses: ArrayLike,
    commands: ArrayLike,
    dt: float,
    radius: float,
    distance: float,
    turn_rate: ArrayLike,
    obstacles: ArrayLike | None = None,
    valid: ArrayLike | None = None,
) -> Avoidance:
    """Override commands that would bring robots too close to a hazard (A3).

    Args:
        poses: ``(..., n, 3)`` true poses.
        commands: ``(..., n, 2)`` commands ``(v, omega)``.
        dt: Control period in s.
        radius: Robot radius ``r`` in m (0: points).
        distance: The layer acts on hazards within this gap, in m (> 0).
        turn_rate: ``(..., n)`` or scalar: the largest turn it adds, rad/s.
        obstacles: ``(..., K, M, 2)`` packed polygons, or None.
        valid: ``(..., K)`` mask of the real polygons.

    Returns:
        The new ``(..., n, 2)`` commands and the ``(..., n)`` override flags.
    """
    poses = np.asarray(poses, dtype=np.float64)
    command = np.array(commands, dtype=np.float64)
    xy = poses[..., :2]
    heading = np.stack((np.cos(poses[..., 2]), np.sin(poses[..., 2])), axis=-1)
    n = xy.shape[-2]
    # Other robots: direction from robot j (axis -2) to robot i (axis -1).
    towards = xy[..., None, :, :] - xy[..., :, None, :]  # (..., n, n, 2)
    centre = np.hypot(towards[..., 0], towards[..., 1])
    gaps = [centre - 2.0 * radius]
    dirs = [towards / np.maximum(centre, 1e-12)[..., None]]
    shares = [np.full(n, ROBOT_SHARE)]
    eye = np.eye(n, dtype=bool)
    gaps[0] = np.where(eye, np.inf, gaps[0])
    if obstacles is not None and np.shape(obstacles)[-3] > 0:
        found = obstacle_distances(xy, obstacles, valid)  # (..., n, K)
        vector = found.closest - xy[..., :, None, :]
        norm = np.maximum(np.hypot(vector[..., 0], vector[..., 1]), 1e-12)
        # Outside, the hazard is towards the boundary; inside, away from it.
        sign = np.where(found.distance < 0.0, -1.0, 1.0)
        gaps.append(found.distance - radius)
        dirs.append(vector * (sign / norm)[..., None])
        shares.append(np.full(found.distance.shape[-1], OBSTACLE_SHARE))
    lead = np.broadcast_shapes(*(g.shape[:-1] for g in gaps))
    gap = np.concatenate([np.broadcast_to(g, lead + g.shape[-1:]) for g in gaps], -1)
    unit = np.concatenate(
        [np.broadcast_to(d, lead + d.shape[-2:]) for d in dirs], axis=-2
    )
    heading = np.broadcast_to(heading, lead + (2,))
    command = np.array(np.broadcast_to(command, lead + (2,)))
    share = np.concatenate(shares)
    v = command[..., 0]
    along = np.sum(unit * heading[..., None, :], axis=-1)  # (..., n, H)
    closing = v[..., None] * along
    near = gap < distance
    allowed = share * np.maximum(gap, 0.0) / dt
    excess = near & (closing > allowed)
    scale = np.where(excess, allowed / np.where(excess, closing, 1.0), 1.0)
    factor = scale.min(axis=-1)
    command[..., 0] = v * factor
    # Steer away from the nearest hazard being approached.
    approaching = near & (closing > 0.0)
    nearest_gap = np.where(approaching, gap, np.inf)
    k = np.argmin(nearest_gap, axis=-1)[..., None]
    steer = np.any(approaching, axis=-1)
    hazard = np.take_along_axis(unit, k[..., None], axis=-2)[..., 0, :]
    motion = heading * np.where(v < 0.0, -1.0, 1.0)[..., None]
    left = motion[..., 0] * hazard[..., 1] - motion[..., 1] * hazard[..., 0]
    closeness = 1.0 - np.clip(
        np.take_along_axis(nearest_gap, k, axis=-1)[..., 0] / distance, 0.0, 1.0
    )
    turn = np.where(left >= 0.0, -1.0, 1.0) * np.asarray(turn_rate) * closeness
    turn = np.where(steer, turn, 0.0)
    command[..., 1] += turn
    active = (factor < 1.0) | (turn != 0.0)
    return Avoidance(command, active)
