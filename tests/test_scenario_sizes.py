"""Every built-in scenario builds for 2..12 robots and every shape, within (22).

A scenario that respected (22) before is kept as built (``fitted == (1,
1)``, its episodes bit for bit: ``tests/test_golden.py``); one that did not
is stretched (``formation_env.scenarios.fitting``). The stretch is checked against
independent facts: a time scaling multiplies every reference velocity by
exactly its factor, and a space scaling keeps the path's shape.
"""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from formation_env.model.unicycle import PAPER_LIMITS
from formation_env.scenarios.builtin import get_scenario
from formation_env.scenarios.fitting import CLEARANCE, stretched
from formation_env.scenarios.reference import (
    MIN_REFERENCE_SPEED,
    check_reference_limits,
)
from formation_env.scenarios.shapes import SHAPES

FITTED = ("straight", "circle", "s_curve")
SIZES = range(2, 13)


def _build(name, **options):
    return get_scenario(name).build(np.random.default_rng(0), options)


@pytest.mark.parametrize("name", FITTED)
@pytest.mark.parametrize("n", SIZES)
def test_every_size_and_shape_builds_within_the_limits(name, n):
    for shape in sorted(SHAPES):
        scenario = _build(name, n_robots=n, shape=shape)
        table = scenario.reference(0.1)
        check_reference_limits(table, PAPER_LIMITS, name)
        assert table.v_r.min() >= MIN_REFERENCE_SPEED
        assert table.v_r.max() <= PAPER_LIMITS.v_max
        assert np.abs(table.omega_r).max() <= PAPER_LIMITS.omega_max


@pytest.mark.parametrize("n", SIZES)
def test_random_builds_for_every_size(n):
    for seed in range(3):
        scenario = get_scenario("random").build(
            np.random.default_rng(seed), {"n_robots": n}
        )
        check_reference_limits(scenario.reference(0.1), PAPER_LIMITS, "random")


def test_a_scenario_within_the_limits_is_not_stretched():
    for name in FITTED:
        assert _build(name).fitted == (1.0, 1.0)
    # Refused before the fit: now stretched, in space (a turn centre inside
    # the formation) or in time (the outer robot too fast).
    assert _build("circle", n_robots=6, shape="collateral").fitted[0] > 1.0
    assert _build("s_curve", n_robots=8, shape="sequential").fitted[1] < 1.0


def test_the_inner_robot_stays_clear_of_the_turn_centre():
    scenario = _build("circle", n_robots=12, shape="collateral")
    reach = max(o[:, 1].max() for o in scenario.schedule.shapes.values())
    radius = scenario.path.speed(10.0) / scenario.path.turn_rate(scenario.duration)
    assert radius >= reach + CLEARANCE - 1e-9


@pytest.mark.parametrize("factor", [0.5, 0.8])
def test_time_scaling_multiplies_every_reference_velocity(factor):
    base = _build("s_curve", n_robots=4, shape="wedge")
    slow = stretched(base, 1.0, factor)
    t = np.linspace(0.0, base.duration, 301)
    a = base.reference(0.1, check=False)
    from formation_env.scenarios.reference import robot_velocities

    fast = robot_velocities(base.path.rates(t), base.schedule.offsets(t))
    late = robot_velocities(
        slow.path.rates(t / factor), slow.schedule.offsets(t / factor)
    )
    np.testing.assert_allclose(late.v_r, factor * fast.v_r, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(
        late.omega_r, factor * fast.omega_r, rtol=1e-9, atol=1e-12
    )
    # Same places: the leader's path is traced again, only slower.
    np.testing.assert_allclose(slow.path.pose(t / factor), base.path.pose(t), atol=1e-9)
    assert slow.duration == pytest.approx(base.duration / factor)
    assert a.time[0] == 0.0


def test_space_scaling_enlarges_the_path():
    base = _build("circle")
    big = stretched(base, 2.0, 1.0)
    t = np.linspace(0.0, base.duration, 201)
    start = np.array(base.path.start[:2])
    np.testing.assert_allclose(
        big.path.pose(2.0 * t)[:, :2] - start,
        2.0 * (base.path.pose(t)[:, :2] - start),
        atol=1e-9,
    )


def _rms_after(env, settle: float) -> float:
    """RMS position error of every follower after ``settle`` s, RH-LF feedback."""
    from formation_env.baselines import RHLFPolicy

    policy = RHLFPolicy()
    observations, _ = env.reset(seed=0)
    errors, k = [], 0
    while env.agents:
        observations, *_ = env.step(policy(observations))
        k += 1
        if observations and k * 0.1 > settle:
            errors.append([np.hypot(o[0], o[1]) for o in observations.values()])
    return float(np.sqrt(np.mean(np.square(errors))))


SETTLE_TIME = 40.0
"""s after which the followers are to have converged (episodes last 52-212 s)."""

CONVERGED = 0.25
"""m: bound on the RMS position error after ``SETTLE_TIME`` (measured at most
0.19, ``straight`` ``sequential`` with 12 robots, whose last robot sees the
leader's heading errors 11 m behind it; 0.04 m for two robots)."""


@pytest.mark.parametrize("name", FITTED)
@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_rhlf_converges_on_every_size(name, shape):
    errors = {}
    for n in SIZES:
        env = formation_env.parallel_env(name, n_robots=n, shape=shape)
        errors[n] = _rms_after(env, SETTLE_TIME)
    assert max(errors.values()) < CONVERGED, errors


def test_a_long_chain_does_not_converge_where_the_star_does():
    """Why ``star`` is the default: in a chain every follower's desired pose
    moves with its leaders' errors (an SSOC point beyond its leaders, as in
    ``sequential``, with twice the nearer one's), so errors grow down it."""
    chain = formation_env.parallel_env(
        "straight", n_robots=8, shape="sequential", graph="chain"
    )
    star = formation_env.parallel_env("straight", n_robots=8, shape="sequential")
    assert _rms_after(chain, SETTLE_TIME) > 3.0 * _rms_after(star, SETTLE_TIME)


def test_rhlf_converges_on_fig1():
    # Measured: 0.150 m after 20 s, 0.047 m after 60 s (R6, the last of its
    # chain, settles last).
    assert _rms_after(formation_env.parallel_env("fig1"), 60.0) < 0.06


RANDOM_SEEDS = 2
"""Held-out seeds (``HELD_OUT_SEED_START + k``) of ``random``'s convergence test."""

RANDOM_CONVERGED = {"rhlf": 1.25, "rhlf-rh": 0.25}
"""m: bounds on the RMS position error of all followers after 30 s of the 40 s
``random`` episode, per RH-LF mode, n = 2..12. Measured on held-out seeds 0-2
(``scripts/random_convergence.py``): at most 1.06 m (``rhlf``, n = 12) and
0.18 m (``rhlf-rh``); feedback RH-LF is already at 0.30 m with 2 robots. The
unbounded draw (``max_depth=None``) reached 3.9 m and 0.64 m."""


def _random_tail_rms(mode: str, n: int, seed: int, **options) -> float:
    from formation_env.evaluation.policies import resolve_policy

    env = formation_env.parallel_env("random", n_robots=n, **options)
    policy = resolve_policy(mode)
    observations, _ = env.reset(seed=seed)
    errors, k = [], 0
    while env.agents:
        observations, *_ = env.step(policy(observations))
        k += 1
        if observations and k * 0.1 > 30.0:
            errors.append([o[0] ** 2 + o[1] ** 2 for o in observations.values()])
    return float(np.sqrt(np.mean(errors)))


@pytest.mark.slow
@pytest.mark.parametrize("mode", sorted(RANDOM_CONVERGED))
def test_rhlf_converges_on_random_at_every_size(mode):
    from formation_env.evaluation.comparison import HELD_OUT_SEED_START

    errors = {
        (n, k): _random_tail_rms(mode, n, HELD_OUT_SEED_START + k)
        for n in SIZES
        for k in range(RANDOM_SEEDS)
    }
    assert max(errors.values()) < RANDOM_CONVERGED[mode], errors


def test_random_graphs_stay_within_their_depth():
    from formation_env.scenarios.builtin import random_leaders

    def depth(leaders):
        d = [0]
        for lead in leaders[1:]:
            d.append(1 + max(d[i] for i in lead))
        return max(d)

    rng = np.random.default_rng(0)
    deepest = {2: 0, None: 0}
    for _ in range(200):
        for bound in deepest:
            deepest[bound] = max(deepest[bound], depth(random_leaders(rng, 12, bound)))
    assert deepest[2] == 2 and deepest[None] > 4
    # up to three robots every earlier robot qualifies: the unbounded draw
    for seed in range(50):
        for n in (2, 3):
            a = random_leaders(np.random.default_rng(seed), n, 2)
            assert a == random_leaders(np.random.default_rng(seed), n, None)


def test_random_refuses_a_bad_depth():
    for bad in (1, 0, 2.5, True, "2"):
        with pytest.raises(ValueError, match="max_depth must be an integer >= 2"):
            formation_env.parallel_env("random", max_depth=bad)
