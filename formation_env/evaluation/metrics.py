"""Scores of an episode log, per follower and in total, and their means.

Metrics, per follower (``robot_j``) and, in brackets, how the total row
combines them:

* ``J``: ``sum_k L(e(t_k)) dt`` with ``L`` of (13) after each step, i.e.
  minus the episode return (sum);
* ``rms_position_error``, ``max_position_error``: of ``sqrt(x_e^2 + y_e^2)``
  over ``t >= settle_time``, in m (RMS pooled over followers; max);
* ``rms_heading_error``, ``max_heading_error``: of ``theta_e`` over
  ``t >= settle_time``, in rad (pooled; max);
* ``settling_time``: the first ``t`` after which the position error stays
  ``<= tolerance``, in s, NaN if it does not (max, NaN if any is);
* ``effort``: ``sum_k (v^2 + omega^2) dt`` of the applied inputs (sum);
* ``feedback_effort``: ``sum_k ((v - v_r)^2 + (omega - omega_r)^2) dt``, the
  part of the input beyond the reference (sum);
* ``saturated_fraction``: the fraction of steps whose applied input lies on
  a limit of (22) (mean);
* ``min_distance``: the closest approach to any other robot, in m (min over
  all pairs of robots).

With a ``safety_radius`` (an env option) or obstacles (the ``paper``
garden, or a scenario's ``obstacles``), the rows also have
(``SAFETY_METRICS``):

* ``contacts``: the number of sampled states ``t_0 .. t_K`` in which the
  robot touches another robot (centres closer than twice the radius) or an
  obstacle (closer than the radius), with the env's ``safety_radius``
  (the total: states in which any robot does);
* ``min_obstacle_distance``: the closest approach to an obstacle, in m,
  negative inside one (min).

``summarize`` takes the mean of every metric over seeds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..model.unicycle import FloatArray, InputLimits
from ..sim.obstacles import contacts, nearest_obstacle, nearest_robot, pack_polygons
from .log import EpisodeLog

METRICS = (
    "J",
    "rms_position_error",
    "max_position_error",
    "rms_heading_error",
    "max_heading_error",
    "settling_time",
    "effort",
    "feedback_effort",
    "saturated_fraction",
    "min_distance",
)
"""The metrics of ``episode_metrics``, in table order."""

SAFETY_METRICS = ("contacts", "min_obstacle_distance")
"""The metrics added with a safety radius or obstacles (see the module)."""

DEFAULT_SETTLE_TIME = 20.0
"""Errors are scored from this time on (s)."""

DEFAULT_TOLERANCE = 0.1
"""Position error (m) under which a follower counts as settled."""


def settling_time(time: FloatArray, error: FloatArray, tolerance: float) -> float:
    """First time after which ``error`` stays ``<= tolerance``; NaN if never."""
    above = np.flatnonzero(error > tolerance)
    if above.size == 0:
        return float(time[0])
    if above[-1] == error.shape[0] - 1:
        return math.nan
    return float(time[above[-1] + 1])


def on_limit(action: FloatArray, limits: InputLimits) -> np.ndarray:
    """``(...)`` whether an input of ``(..., 2)`` lies on a limit of (22)."""
    low = np.isclose(action, limits.low, rtol=0.0, atol=1e-9)
    high = np.isclose(action, limits.high, rtol=0.0, atol=1e-9)
    return np.any(low | high, axis=-1)


def episode_metrics(
    log: EpisodeLog,
    settle_time: float = DEFAULT_SETTLE_TIME,
    tolerance: float = DEFAULT_TOLERANCE,
) -> list[dict[str, Any]]:
    """The metrics of ``METRICS`` per agent and in total (``robot="total"``).

    Args:
        log: An episode log.
        settle_time: Errors are scored over ``t >= settle_time`` (s).
        tolerance: Position error (m) for the settling time.

    Returns:
        One row per agent, then the total row; each with ``policy``,
        ``scenario``, ``seed``, ``robot`` and the metrics.
    """
    dt = log.dt
    rows = log.robots
    error = log.error[:, rows]  # (K + 1, A, 3)
    position = np.hypot(error[..., 0], error[..., 1])  # (K + 1, A)
    heading = np.abs(error[..., 2])
    late = log.time >= settle_time - 1e-9
    if not np.any(late):
        late = np.zeros_like(late)
        late[-1] = True
    applied = log.action_applied  # (K, A, 2)
    reference = log.reference_velocity[:-1, rows]  # (K, A, 2) at each step's start
    saturated = on_limit(applied, log.limits) | log.clipped
    gaps = log.poses[:, :, None, :2] - log.poses[:, None, :, :2]
    distance = np.hypot(gaps[..., 0], gaps[..., 1])  # (K + 1, n, n)
    n = log.n_robots
    distance[:, np.arange(n), np.arange(n)] = np.inf
    closest = distance.min(axis=0)  # (n, n)

    def rms(values: FloatArray) -> float:
        return float(np.sqrt(np.mean(np.square(values))))

    per_agent = {
        "J": np.sum(log.cost[1:, rows], axis=0) * dt,
        "rms_position_error": [rms(position[late, a]) for a in range(len(rows))],
        "max_position_error": position[late].max(axis=0),
        "rms_heading_error": [rms(heading[late, a]) for a in range(len(rows))],
        "max_heading_error": heading[late].max(axis=0),
        "settling_time": [
            settling_time(log.time, position[:, a], tolerance) for a in range(len(rows))
        ],
        "effort": np.sum(np.square(applied), axis=(0, 2)) * dt,
        "feedback_effort": np.sum(np.square(applied - reference), axis=(0, 2)) * dt,
        "saturated_fraction": np.mean(saturated, axis=0),
        "min_distance": closest[rows].min(axis=-1),
    }
    safety: dict[str, FloatArray] = {}
    safety_total: dict[str, float] = {}
    if log.obstacles:
        vertices, valid = pack_polygons(log.obstacles)
        obstacle = nearest_obstacle(log.poses[..., :2], vertices, valid)  # (K+1, n)
    else:
        obstacle = np.full(log.poses.shape[:2], np.inf)
    if log.safety_radius is not None:
        touching = contacts(nearest_robot(log.poses), obstacle, log.safety_radius)
        safety["contacts"] = np.sum(touching[:, rows], axis=0).astype(float)
        safety_total["contacts"] = float(np.sum(np.any(touching, axis=1)))
    if log.obstacles:
        safety["min_obstacle_distance"] = obstacle[:, rows].min(axis=0)
        safety_total["min_obstacle_distance"] = float(obstacle.min())
    per_agent.update(safety)
    head = {"policy": log.policy, "scenario": log.scenario, "seed": log.seed}
    out = [
        {**head, "robot": agent, **{k: float(v[a]) for k, v in per_agent.items()}}
        for a, agent in enumerate(log.agents)
    ]
    settle = per_agent["settling_time"]
    out.append(
        {
            **head,
            "robot": "total",
            "J": float(np.sum(per_agent["J"])),
            "rms_position_error": rms(position[late]),
            "max_position_error": float(np.max(per_agent["max_position_error"])),
            "rms_heading_error": rms(heading[late]),
            "max_heading_error": float(np.max(per_agent["max_heading_error"])),
            "settling_time": float(np.max(settle)),  # NaN if any is NaN
            "effort": float(np.sum(per_agent["effort"])),
            "feedback_effort": float(np.sum(per_agent["feedback_effort"])),
            "saturated_fraction": float(np.mean(saturated)),
            "min_distance": float(closest.min()),
            **safety_total,
        }
    )
    return out


def summarize(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Mean of every metric over seeds per ``(policy, scenario, robot)``.

    NaN values (a follower that never settled) are left out of the mean; the
    count of seeds that settled is ``settled``.
    """
    groups: dict[tuple[Any, Any, Any], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["policy"], row["scenario"], row["robot"]), []).append(
            row
        )
    out = []
    for (pname, scenario, robot), members in groups.items():
        entry: dict[str, Any] = {
            "policy": pname,
            "scenario": scenario,
            "robot": robot,
            "episodes": len(members),
        }
        present = [k for k in SAFETY_METRICS if any(k in m for m in members)]
        for metric in (*METRICS, *present):
            values = np.array(
                [m.get(metric, math.nan) for m in members], dtype=np.float64
            )
            finite = values[np.isfinite(values)]
            entry[metric] = float(np.mean(finite)) if finite.size else math.nan
        entry["settled"] = int(
            np.sum(np.isfinite([m["settling_time"] for m in members]))
        )
        out.append(entry)
    return out
