"""Fitting a scenario to the input limits (22): a larger path, then a slower one.

A formation of many robots on a tight path can ask its outermost robot for
more than ``v_max`` or ``|omega_max|``, and put an inner robot's reference
point on (or past) the centre of a turn, where its reference speed goes
through zero. ``fit_to_limits`` keeps a scenario that respects (22) as it
is (the same object), and stretches one that does not:

1. **In space**, by ``a >= 1``: every radius, length and duration of the
   leader's path times ``a`` at the same speed, until every robot's offset
   stays ``CLEARANCE`` outside the centre of every turn
   (``radius >= reach + CLEARANCE``, with ``reach`` the largest offset
   towards that turn's centre in any shape).
2. **In time**, by ``c <= 1``: the whole scenario run ``1 / c`` times
   slower (``s(t) -> s(c t)``), which multiplies every robot's reference
   ``v_r`` and ``omega_r`` by exactly ``c``; ``c`` is chosen so that the
   largest of them is ``MARGIN`` of its limit.

The shape switches and the episode stretch with the path (times ``a / c``),
so the formation changes at the same places along it. The start poses and
obstacles are kept.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..config import MAX_EPISODE_STEPS
from ..model.unicycle import InputLimits
from .path import LeaderPath, PiecewiseLinear
from .reference import LimitViolation, check_reference_limits, robot_velocities
from .scenario import Scenario
from .shapes import FormationSchedule, ShapeSwitch

CLEARANCE = 1.0
"""How far (m) every robot's offset stays outside the centre of a turn."""

MARGIN = 0.95
"""The fraction of each input limit (22) that the fitted references reach."""

_TIME_TRIES = 20
"""Slow-downs by a further ``MARGIN`` before giving up (grid effects)."""

_CHUNK = 100_000
"""Times of the fine grid of ``time_factor`` evaluated at once (bounded memory)."""


def _scaled_profile(
    profile: PiecewiseLinear, time: float, value: float
) -> PiecewiseLinear:
    """``profile`` with its knots times ``time`` and its values times ``value``."""
    return PiecewiseLinear(
        tuple(float(t) * time for t in profile.knots),
        tuple(float(f) * value for f in profile.values),
    )


def stretched(scenario: Scenario, space: float, time: float) -> Scenario:
    """``scenario`` with its path ``space`` times larger and ``time`` times faster.

    The leader's speed is multiplied by ``time`` and its turn rate by
    ``time / space``; every knot, switch and the duration by ``space / time``.

    Args:
        scenario: The scenario to stretch.
        space: Factor ``a > 0`` on the path's lengths and radii.
        time: Factor ``c > 0`` on every speed (``1 / c`` on every duration).
    """
    if not (space > 0 and time > 0 and np.isfinite(space) and np.isfinite(time)):
        raise ValueError(f"space and time factors must be > 0, got {space}, {time}")
    if space == 1.0 and time == 1.0:
        return scenario
    span = space / time
    path = LeaderPath(
        scenario.path.start,
        _scaled_profile(scenario.path.speed, span, time),
        _scaled_profile(scenario.path.turn_rate, span, time / space),
    )
    old = scenario.schedule
    schedule = FormationSchedule(
        old.shapes,
        old.initial,
        tuple(ShapeSwitch(s.start * span, s.end * span, s.shape) for s in old.switches),
    )
    space0, time0 = scenario.fitted
    return dataclasses.replace(
        scenario,
        path=path,
        schedule=schedule,
        duration=scenario.duration * span,
        fitted=(space0 * space, time0 * time),
    )


def space_factor(scenario: Scenario, clearance: float = CLEARANCE) -> float:
    """The least ``a >= 1`` that keeps every offset ``clearance`` off a turn centre.

    The curvature ``omega / v`` of the leader's path is piecewise a ratio of
    linear functions, monotone between knots: its extremes are at the knots.
    """
    path = scenario.path
    knots = np.union1d(path.speed.knot_times, path.turn_rate.knot_times)
    speed = path.speed(knots)
    curvature = np.divide(
        path.turn_rate(knots), speed, out=np.zeros_like(knots), where=speed > 0
    )
    lateral = np.concatenate(
        [np.asarray(o)[:, 1] for o in scenario.schedule.shapes.values()]
    )
    reach_left = max(float(lateral.max()), 0.0) + clearance
    reach_right = max(float(-lateral.min()), 0.0) + clearance
    need = np.where(curvature > 0, curvature * reach_left, -curvature * reach_right)
    return max(1.0, float(need.max(initial=0.0)))


def time_factor(
    scenario: Scenario, dt: float, limits: InputLimits, margin: float = MARGIN
) -> float:
    """The ``c <= 1`` that brings the largest reference velocity to ``margin`` of (22).

    The peaks are taken on a grid four times finer than the env's, a chunk
    of ``_CHUNK`` times at a time.
    """
    count = int(np.ceil(4 * scenario.duration / dt)) + 1
    ratio = 0.0
    for first in range(0, count, _CHUNK):
        times = np.arange(first, min(first + _CHUNK, count)) * (dt / 4)
        velocities = robot_velocities(
            scenario.path.rates(times), scenario.schedule.offsets(times)
        )
        ratio = max(
            ratio,
            float(velocities.v_r.max()) / limits.v_max,
            float(velocities.omega_r.max()) / limits.omega_max,
            float(velocities.omega_r.min()) / limits.omega_min,
        )
    return min(1.0, margin / ratio)


def check_fitted_length(
    scenario: Scenario, space: float, time: float, dt: float
) -> None:
    """Refuse a stretch by ``space, time`` beyond ``MAX_EPISODE_STEPS`` on ``dt``.

    Checked before the stretched scenario is built or sampled, so a formation
    far too wide for its path is refused at once, not after gigabytes.

    Raises:
        LimitViolation: the stretched episode's steps and the limit.
    """
    duration = scenario.duration * space / time
    steps = duration / dt
    if np.isfinite(steps) and steps <= MAX_EPISODE_STEPS:
        return
    raise LimitViolation(
        f"{scenario.name}: fitting it to the input limits (22) needs its path "
        f"{space:.3g} times larger and {1 / time:.3g} times slower, "
        f"{duration:.3g} s: {steps:,.0f} control steps of {dt:g} s, above the "
        f"limit of {MAX_EPISODE_STEPS:,}; narrow the formation (spacing, "
        "n_robots) or widen the path's turns"
    )


def fit_to_limits(scenario: Scenario, dt: float, limits: InputLimits) -> Scenario:
    """``scenario`` if its references respect (22) on ``dt``, else it stretched.

    Only a formation that breaks (22) is fitted: where the leader's own
    reference does, the scenario is refused.

    Raises:
        LimitViolation: the leader's reference breaks (22), no stretch
            respects (22) (the last violation), or the stretch needs more
            than ``MAX_EPISODE_STEPS`` steps.
    """
    try:
        scenario.reference(dt, limits)
        return scenario
    except LimitViolation:
        # The leader's own reference beyond (22) is the path's fault, not
        # the formation's: refused, not fitted.
        table = scenario.reference(dt, limits, check=False)
        leader = table._replace(
            pose=table.pose[:, :1], v_r=table.v_r[:, :1], omega_r=table.omega_r[:, :1]
        )
        try:
            check_reference_limits(leader, limits, scenario.name)
        except LimitViolation as violation:
            raise LimitViolation(
                f"fit_to_limits fits a formation to its leader's path, and cannot "
                f"fix the path itself: {violation}; lower the path's speed (at most "
                f"v_max = {limits.v_max:g} m/s) or widen its turns (speed / radius "
                f"at most omega_max = {limits.omega_max:g} rad/s)"
            ) from None
    space = space_factor(scenario)
    check_fitted_length(scenario, space, 1.0, dt)
    larger = stretched(scenario, space, 1.0)
    slower = time_factor(larger, dt, limits)
    error: LimitViolation | None = None
    for _ in range(_TIME_TRIES):
        check_fitted_length(scenario, space, slower, dt)
        fitted = stretched(larger, 1.0, slower)
        try:
            fitted.reference(dt, limits)
            return fitted
        except LimitViolation as violation:
            error = violation
            slower *= MARGIN
    assert error is not None
    raise LimitViolation(
        f"{scenario.name}: no stretch of the path respects the limits (22): {error}"
    )
