"""Leader path, formation offsets, robot references, scenarios and the graph."""

from __future__ import annotations

import bisect
import inspect
import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import formation_env
from formation_env.model.geometry import sboc_desired_pose, ssoc_desired_position
from formation_env.scenarios import builtin as scenarios
from formation_env.scenarios.path import LeaderPath, PiecewiseLinear, ramped_turn_rate
from formation_env.scenarios.reference import (
    InteractionGraph,
    LimitViolation,
    robot_references,
)
from formation_env.scenarios.shapes import (
    FormationSchedule,
    ShapeSwitch,
    make_shape,
    raised_cosine,
)


def wrap(a):
    return np.remainder(np.asarray(a) + np.pi, 2.0 * np.pi) - np.pi


# ------------------------------------------------------ PiecewiseLinear


def manual_value(knots, values, t):
    """Linear interpolation written out, constant outside the knots."""
    if t <= knots[0]:
        return values[0]
    if t >= knots[-1]:
        return values[-1]
    k = bisect.bisect_right(knots, t) - 1
    u = (t - knots[k]) / (knots[k + 1] - knots[k])
    return values[k] + u * (values[k + 1] - values[k])


@st.composite
def profiles(draw):
    n = draw(st.integers(1, 6))
    knots = sorted(draw(st.lists(st.floats(0.0, 50.0), min_size=n, max_size=n)))
    knots = [k + 0.5 * i for i, k in enumerate(knots)]  # strictly increasing
    values = draw(st.lists(st.floats(-2.0, 2.0), min_size=n, max_size=n))
    return tuple(knots), tuple(values)


@given(profiles(), st.floats(-10.0, 70.0))
def test_piecewise_linear_value_and_slope(profile, t):
    knots, values = profile
    f = PiecewiseLinear(knots, values)
    assert float(f(t)) == pytest.approx(manual_value(knots, values, t), abs=1e-12)
    h = 1e-6
    if all(abs(t - k) > 2 * h for k in knots):
        numeric = (
            manual_value(knots, values, t + h) - manual_value(knots, values, t - h)
        ) / (2 * h)
        assert float(f.slope(t)) == pytest.approx(numeric, abs=1e-5)


@given(profiles(), st.floats(-10.0, 70.0))
def test_piecewise_linear_integral(profile, t):
    knots, values = profile
    f = PiecewiseLinear(knots, values)
    # Trapezoid rule on a fine grid that contains the knots: exact on each
    # linear piece, so this is an independent exact integral.
    lo, hi = min(0.0, t), max(0.0, t)
    grid = np.unique(
        np.concatenate((np.linspace(lo, hi, 2001), [k for k in knots if lo < k < hi]))
    )
    vals = np.array([manual_value(knots, values, s) for s in grid])
    numeric = float(np.sum(0.5 * (vals[1:] + vals[:-1]) * np.diff(grid)))
    if t < 0:
        numeric = -numeric
    assert float(f.integral(t)) == pytest.approx(numeric, rel=1e-9, abs=1e-9)


def test_piecewise_linear_hand_values():
    f = PiecewiseLinear((1.0, 3.0, 4.0), (0.0, 2.0, -1.0))
    np.testing.assert_allclose(
        f([0.0, 1.0, 2.0, 3.0, 3.5, 4.0, 9.0]), [0, 0, 1, 2, 0.5, -1, -1]
    )
    np.testing.assert_allclose(f.slope([0.0, 2.0, 3.5, 5.0]), [0.0, 1.0, -3.0, 0.0])
    # int_0^1 0 + int_1^3 (t - 1) + int_3^4 (2 - 3 (t - 3)) + int_4^6 (-1)
    assert float(f.integral(6.0)) == pytest.approx(0.0 + 2.0 + 0.5 - 2.0)
    assert float(f.integral(2.0)) == pytest.approx(0.5)
    c = PiecewiseLinear.constant(0.3)
    assert float(c(12.0)) == 0.3
    assert float(c.slope(12.0)) == 0.0
    assert float(c.integral(10.0)) == pytest.approx(3.0)
    assert float(c.integral(-2.0)) == pytest.approx(-0.6)


@pytest.mark.parametrize(
    ("knots", "values"),
    [((0.0, 1.0), (1.0,)), ((1.0, 1.0), (0.0, 1.0)), ((2.0, 1.0), (0, 1)), ((), ())],
)
def test_piecewise_linear_validation(knots, values):
    with pytest.raises(ValueError, match="knots"):
        PiecewiseLinear(knots, values)
    with pytest.raises(ValueError, match="finite"):
        PiecewiseLinear((0.0, float("nan")), (0.0, 1.0))


def test_ramped_turn_rate_keeps_the_heading_change():
    f = ramped_turn_rate([(0.0, 0.0), (10.0, 0.2), (20.0, -0.1), (30.0, 0.0)], 2.0)
    np.testing.assert_allclose(
        f([5.0, 9.0, 10.0, 11.0, 15.0, 19.0, 20.0, 21.0, 29.0, 31.0, 40.0]),
        [0.0, 0.0, 0.1, 0.2, 0.2, 0.2, 0.05, -0.1, -0.1, 0.0, 0.0],
        atol=1e-15,
    )
    # Every nominal segment keeps its integral: 0.2 * 10 - 0.1 * 10.
    assert float(f.integral(50.0)) == pytest.approx(1.0, abs=1e-14)
    with pytest.raises(ValueError, match="ramp"):
        ramped_turn_rate([(0.0, 0.0), (10.0, 0.2)], 0.0)
    with pytest.raises(ValueError, match="longer than the ramp"):
        ramped_turn_rate([(0.0, 0.0), (1.0, 0.2)], 2.0)
    with pytest.raises(ValueError, match="start at t=0"):
        ramped_turn_rate([(1.0, 0.0), (10.0, 0.2)], 2.0)


# --------------------------------------------------------- leader path


def rk4_leader(path: LeaderPath, t_end: float, n: int) -> tuple[float, float, float]:
    """RK4 on (x, y, theta)' = (v cos theta, v sin theta, omega) from the profiles.

    About ``n`` steps in all, none straddling a profile knot (where the
    right-hand side has a kink), so RK4 keeps its order.
    """
    vk, vv = list(path.speed.knots), list(path.speed.values)
    wk, wv = list(path.turn_rate.knots), list(path.turn_rate.values)

    def f(t, th):
        v = manual_value(vk, vv, t)
        return v * math.cos(th), v * math.sin(th), manual_value(wk, wv, t)

    x, y, th = path.start
    cuts = sorted({0.0, t_end, *(k for k in vk + wk if 0.0 < k < t_end)})
    for t0, t1 in zip(cuts[:-1], cuts[1:], strict=True):
        steps = max(1, math.ceil(n * (t1 - t0) / t_end))
        h = (t1 - t0) / steps
        for m in range(steps):
            t = t0 + m * h
            a = f(t, th)
            b = f(t + 0.5 * h, th + 0.5 * h * a[2])
            c = f(t + 0.5 * h, th + 0.5 * h * b[2])
            d = f(t + h, th + h * c[2])
            x += h / 6.0 * (a[0] + 2 * b[0] + 2 * c[0] + d[0])
            y += h / 6.0 * (a[1] + 2 * b[1] + 2 * c[1] + d[1])
            th += h / 6.0 * (a[2] + 2 * b[2] + 2 * c[2] + d[2])
    return x, y, th


def curvy_path() -> LeaderPath:
    """Varying speed and a turn rate that ramps both ways, knots off any grid."""
    return LeaderPath(
        (0.5, -1.0, 2.0),
        PiecewiseLinear((0.0, 7.3, 19.1, 33.0), (0.2, 0.45, 0.3, 0.5)),
        PiecewiseLinear((0.0, 3.3, 12.7, 21.9, 30.2), (0.0, 0.4, 0.4, -0.3, 0.1)),
    )


PATHS = {
    "paper": scenarios.paper().path,
    "circle2": scenarios.circle(laps=2.0).path,
    "s_curve": scenarios.s_curve().path,
    "random": scenarios.random(np.random.default_rng(11)).path,
    "curvy": curvy_path(),
}


@pytest.mark.parametrize("name", list(PATHS))
@pytest.mark.parametrize("sparse", [True, False])
def test_leader_path_matches_rk4(name, sparse):
    path = PATHS[name]
    ends = [13.37, 40.0, 61.9, 125.0]
    for t_end in ends:
        expected = rk4_leader(path, t_end, 10000)
        times = np.array([t_end]) if sparse else np.linspace(0.0, t_end, 400)
        got = path.evaluate(times)
        np.testing.assert_allclose(got.pose[-1, :2], expected[:2], atol=1e-9)
        assert got.pose[-1, 2] == pytest.approx(expected[2], abs=1e-10)


def test_leader_motion_derivatives_and_ordering():
    path = curvy_path()
    times = np.array([20.0, 0.0, 5.5, 33.3, 5.5, 12.0])
    got = path.evaluate(times)
    order = np.argsort(times)
    again = path.evaluate(np.sort(times))
    np.testing.assert_allclose(got.pose[order], again.pose, atol=1e-12)
    np.testing.assert_allclose(got.pose[1], path.start)
    np.testing.assert_allclose(got.speed, path.speed(times))
    np.testing.assert_allclose(got.turn_rate, path.turn_rate(times))
    # accel and turn_accel are the slopes (times away from the knots).
    h = 1e-6
    t = np.array([2.0, 10.0, 25.0, 31.0])
    motion = path.evaluate(t)
    np.testing.assert_allclose(
        motion.accel, (path.speed(t + h) - path.speed(t - h)) / (2 * h), atol=1e-6
    )
    np.testing.assert_allclose(
        motion.turn_accel,
        (path.turn_rate(t + h) - path.turn_rate(t - h)) / (2 * h),
        atol=1e-6,
    )
    with pytest.raises(ValueError, match="times"):
        path.evaluate(np.array([-1.0, 2.0]))
    with pytest.raises(ValueError, match="times"):
        path.evaluate(np.zeros((2, 2)))


# -------------------------------------------------------- shapes / offsets


def test_raised_cosine():
    s, ds, d2s = raised_cosine(np.array([0.0, 10.0, 13.0, 17.0, 24.0, 30.0]), 10, 24)
    np.testing.assert_allclose(
        s, [0, 0, 0.5 * (1 - math.cos(math.pi * 3 / 14)), 0.5, 1, 1]
    )
    assert ds[3] == pytest.approx(0.5 * math.pi / 14)
    assert d2s[3] == pytest.approx(0.0, abs=1e-15)
    assert ds[0] == ds[-1] == d2s[0] == d2s[-1] == 0.0
    t = np.array([11.0, 14.2, 20.0, 23.5])
    h = 1e-5
    sp, dsp, _ = raised_cosine(t + h, 10, 24)
    sm, dsm, _ = raised_cosine(t - h, 10, 24)
    _, ds, d2s = raised_cosine(t, 10, 24)
    np.testing.assert_allclose(ds, (sp - sm) / (2 * h), atol=1e-9)
    np.testing.assert_allclose(d2s, (dsp - dsm) / (2 * h), atol=1e-8)


def test_shape_families():
    np.testing.assert_array_equal(
        make_shape("collateral", 3), [[0, 0], [0, 1], [0, -1]]
    )
    np.testing.assert_array_equal(
        make_shape("sequential", 3), [[0, 0], [-1, 0], [-2, 0]]
    )
    np.testing.assert_array_equal(
        make_shape("wedge", 5, 2.0), [[0, 0], [-2, 2], [-2, -2], [-4, 4], [-4, -4]]
    )
    np.testing.assert_array_equal(
        make_shape("echelon", 3), [[0, 0], [-1, -1], [-2, -2]]
    )
    np.testing.assert_array_equal(make_shape("collateral", 5)[3:], [[0, 2], [0, -2]])
    with pytest.raises(ValueError, match="collateral"):
        make_shape("circle", 3)


def test_schedule_offsets_and_derivatives():
    sched = scenarios.paper().schedule
    t = np.array([5.0, 17.0, 35.0, 52.0, 65.0])
    off = sched.offsets(t)
    np.testing.assert_allclose(off.value[0], [[0, 0], [0, 1], [0, -1]], atol=1e-15)
    np.testing.assert_allclose(off.value[1], [[0, 0], [-0.5, 0.5], [-1, -0.5]])
    np.testing.assert_allclose(off.value[2], [[0, 0], [-1, 0], [-2, 0]], atol=1e-15)
    np.testing.assert_allclose(off.value[4], [[0, 0], [0, 1], [0, -1]], atol=1e-15)
    h = 1e-5
    ts = np.array([11.1, 17.0, 23.3, 46.0, 52.0, 59.0])
    plus, minus, mid = sched.offsets(ts + h), sched.offsets(ts - h), sched.offsets(ts)
    np.testing.assert_allclose(
        mid.rate, (plus.value - minus.value) / (2 * h), atol=1e-8
    )
    np.testing.assert_allclose(mid.accel, (plus.rate - minus.rate) / (2 * h), atol=1e-7)
    with pytest.raises(ValueError, match="unknown shapes"):
        FormationSchedule({"a": make_shape("wedge", 3)}, "b")
    with pytest.raises(ValueError, match="overlap"):
        FormationSchedule(
            {"a": make_shape("wedge", 3), "b": make_shape("echelon", 3)},
            "a",
            (ShapeSwitch(10, 20, "b"), ShapeSwitch(15, 25, "a")),
        )


# -------------------------------------------------------- robot references


def build(name, **options):
    spec = formation_env.SCENARIOS[name]
    return spec.build(np.random.default_rng(options.pop("seed", 0)), options)


REFERENCE_CASES = {
    "paper": ("paper", {}),
    "straight": ("straight", {}),
    "straight_6_echelon": (
        "straight",
        {"n_robots": 6, "shape": "echelon", "speed": 0.25},
    ),
    "circle": ("circle", {}),
    "circle_6_wedge": (
        "circle",
        {"n_robots": 6, "shape": "wedge", "spacing": 0.8, "radius": 5.0},
    ),
    "circle_2": ("circle", {"n_robots": 2}),
    "s_curve": ("s_curve", {}),
    "s_curve_6": (
        "s_curve",
        {"n_robots": 6, "shape": "collateral", "spacing": 0.7, "radius": 6.0},
    ),
    "random": ("random", {"seed": 1}),
    "random_5": ("random", {"seed": 2, "n_robots": 5}),
    "random_6": ("random", {"seed": 3, "n_robots": 6, "max_switches": 3}),
}


def scenario_for(case):
    name, options = REFERENCE_CASES[case]
    return build(name, **dict(options))


def knot_times(sc):
    knots = list(sc.path.speed.knots) + list(sc.path.turn_rate.knots)
    for s in sc.schedule.switches:
        knots += [s.start, s.end]
    return np.array(knots)


def fd_grid(sc, h):
    t = np.arange(0.0137, sc.duration - 0.01, 0.0731)
    knots = knot_times(sc)
    far = np.all(np.abs(t[:, None] - knots[None, :]) > 10 * h, axis=1)
    return t[far]


def refs_at(sc, t):
    return robot_references(sc.path.evaluate(t), sc.schedule.offsets(t))


@pytest.mark.parametrize("case", list(REFERENCE_CASES))
def test_references_are_feasible_and_velocities_match_finite_differences(case):
    sc = scenario_for(case)
    h = 1e-4
    t = fd_grid(sc, h)
    mid, plus, minus = refs_at(sc, t), refs_at(sc, t + h), refs_at(sc, t - h)
    vel = (plus.pose[..., :2] - minus.pose[..., :2]) / (2 * h)
    heading = mid.pose[..., 2]
    # Nonholonomic constraint (2): x' sin(theta) - y' cos(theta) = 0 ...
    lateral = vel[..., 0] * np.sin(heading) - vel[..., 1] * np.cos(heading)
    np.testing.assert_allclose(lateral, 0.0, atol=1e-6)
    # ... moving forwards along the heading at v_r.
    forward = vel[..., 0] * np.cos(heading) + vel[..., 1] * np.sin(heading)
    np.testing.assert_allclose(forward, mid.v_r, atol=1e-6)
    np.testing.assert_allclose(np.hypot(vel[..., 0], vel[..., 1]), mid.v_r, atol=1e-6)
    assert np.all(mid.v_r > 0)
    # omega_r is the rate of the reference heading.
    turn = wrap(plus.pose[..., 2] - minus.pose[..., 2]) / (2 * h)
    np.testing.assert_allclose(turn, mid.omega_r, atol=1e-5)
    # The leader's row is its own path.
    np.testing.assert_allclose(mid.v_r[:, 0], sc.path.speed(t), atol=1e-12)
    np.testing.assert_allclose(mid.omega_r[:, 0], sc.path.turn_rate(t), atol=1e-12)
    # Heading wrapped to [-pi, pi).
    assert np.all((heading >= -np.pi) & (heading < np.pi))


@pytest.mark.parametrize("case", ["paper", "circle_6_wedge", "random_6"])
def test_reference_positions_are_the_offsets_in_the_leaders_frame(case):
    sc = scenario_for(case)
    t = np.linspace(0.0, sc.duration, 57)
    ref = refs_at(sc, t)
    off = sc.schedule.offsets(t).value
    lead = ref.pose[:, :1]
    d = ref.pose[..., :2] - lead[..., :2]
    c, s = np.cos(lead[..., 2]), np.sin(lead[..., 2])
    body = np.stack((c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]), -1)
    np.testing.assert_allclose(body, off, atol=1e-12)


@pytest.mark.parametrize("case", ["paper", "circle_6_wedge", "s_curve_6", "random_6"])
def test_reference_table_parameters(case):
    """The table's (l, psi, beta, l_kj, side), from the reference poses by hand,
    and the reference is a fixed point of SBOC (4) and SSOC."""
    sc = scenario_for(case)
    table = sc.reference(0.1)
    pose = table.pose
    for j, lead in enumerate(sc.graph.leaders):
        if not lead:
            continue
        i, k = lead[0], lead[-1]
        d = pose[:, j, :2] - pose[:, i, :2]
        th = pose[:, i, 2]
        fwd = np.cos(th) * d[:, 0] + np.sin(th) * d[:, 1]
        left = -np.sin(th) * d[:, 0] + np.cos(th) * d[:, 1]
        np.testing.assert_allclose(
            table.separation[:, j], np.hypot(fwd, left), atol=1e-12
        )
        np.testing.assert_allclose(
            wrap(table.bearing[:, j] - np.arctan2(left, fwd)), 0.0, atol=1e-9
        )
        np.testing.assert_allclose(
            wrap(table.deviation[:, j] - (th - pose[:, j, 2])), 0.0, atol=1e-12
        )
        dk = pose[:, j, :2] - pose[:, k, :2]
        np.testing.assert_allclose(table.separation2[:, j], np.hypot(*dk.T), atol=1e-12)
        desired = sboc_desired_pose(
            pose[:, i],
            table.separation[:, j],
            table.bearing[:, j],
            table.deviation[:, j],
        )
        np.testing.assert_allclose(desired[:, :2], pose[:, j, :2], atol=1e-9)
        np.testing.assert_allclose(wrap(desired[:, 2] - pose[:, j, 2]), 0.0, atol=1e-9)
        if len(lead) == 2:
            ik = pose[:, k, :2] - pose[:, i, :2]
            cross = ik[:, 0] * d[:, 1] - ik[:, 1] * d[:, 0]
            side = table.side[:, j]  # the sine of the angle at R_i
            np.testing.assert_allclose(
                side, cross / (np.hypot(*ik.T) * np.hypot(*d.T)), atol=1e-12
            )
            got = ssoc_desired_position(
                pose[:, i],
                pose[:, k],
                table.separation[:, j],
                table.separation2[:, j],
                desired,
            )
            np.testing.assert_allclose(got, pose[:, j, :2], atol=1e-6)
        else:
            assert np.all(table.side[:, j] == 0)


# -------------------------------------------------------- the paper scenario


def test_paper_scenario_numbers():
    sc = scenarios.paper()
    assert sc.n_robots == 3
    assert sc.duration == pytest.approx(60.0 + 0.5 * math.pi / 0.15)
    assert sc.duration == pytest.approx(70.5, abs=0.05)
    assert sc.num_steps(0.1) == 705
    # The leader turns exactly 90 degrees, on a turn-rate ramp 0 -> 0.15 rad/s
    # over 3 s centred on 30 s, and back over 3 s centred on the arc's end.
    path = sc.path
    assert float(path.heading(sc.duration) - path.heading(0.0)) == pytest.approx(
        0.5 * math.pi, abs=1e-13
    )
    end = 30.0 + 0.5 * math.pi / 0.15
    np.testing.assert_allclose(
        path.turn_rate([0.0, 28.5, 30.0, 31.5, 35.0, end - 1.5, end, end + 1.5, 70.0]),
        [0.0, 0.0, 0.075, 0.15, 0.15, 0.15, 0.075, 0.0, 0.0],
        atol=1e-15,
    )
    np.testing.assert_allclose(path.speed([0.0, 35.0, 70.0]), 0.3)
    # 9 m straight, radius 2 m round the corner, 9 m straight: from (1, 1)
    # heading +x to about (12, 12) heading +y.
    motion = path.evaluate(np.array([0.0, 30.0, sc.duration]))
    np.testing.assert_allclose(motion.pose[0], [1.0, 1.0, 0.0])
    np.testing.assert_allclose(motion.pose[1, :2], [10.0, 1.0], atol=0.01)
    np.testing.assert_allclose(motion.pose[2, :2], [12.0, 12.0], atol=0.05)
    assert motion.pose[2, 2] == pytest.approx(0.5 * math.pi)
    table = sc.reference(0.1)
    np.testing.assert_allclose(table.pose[-1, 0, :2], [12.0, 12.0], atol=0.05)
    # Start poses R1 (1, 1, 0), R2 (0, 3, 1.5 pi), R3 (1, 0, 0.5 pi).
    np.testing.assert_allclose(
        sc.initial_poses, [[1, 1, 0], [0, 3, -0.5 * math.pi], [1, 0, 0.5 * math.pi]]
    )
    # R2 by SBOC on R1, R3 by SSOC on R1 and R2.
    assert sc.graph.leaders == ((), (0,), (0, 1))
    # Collateral, sequential round the corner, collateral again.
    off = sc.schedule.offsets(np.array([0.0, 9.9, 24.0, 43.9, 60.0]))
    for row, shape in zip(off.value, ["c", "c", "s", "s", "c"], strict=True):
        expected = (
            [[0, 0], [0, 1], [0, -1]] if shape == "c" else [[0, 0], [-1, 0], [-2, 0]]
        )
        np.testing.assert_allclose(row, expected, atol=1e-12)


def test_paper_reference_peaks_respect_the_limits_with_a_margin():
    sc = scenarios.paper()
    t = np.arange(0.0, sc.duration, 0.01)
    ref = refs_at(sc, t)
    v_peak = ref.v_r.max(axis=0)
    w_peak = np.abs(ref.omega_r).max(axis=0)
    assert v_peak[0] == pytest.approx(0.3)
    assert w_peak[0] == pytest.approx(0.15)
    assert v_peak[2] == pytest.approx(0.51, abs=0.01)  # R3 peaks at 0.51 m/s ...
    assert w_peak[2] == pytest.approx(0.35, abs=0.01)  # ... and 0.35 rad/s
    assert np.all(v_peak <= 0.55) and np.all(w_peak <= 0.45)
    assert ref.v_r.min() > 0.1
    # The check on the env's grid passes.
    sc.reference(0.1)


# ------------------------------------------------ scenarios breaking (22)


MESSAGE = re.compile(
    r"robot R(\d+)'s reference (v_r|omega_r) = (-?[\d.]+) at t = ([\d.]+) s .*"
    r"\(bound (-?[\d.]+)\) by ([\d.]+)"
)


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("straight", {"speed": 0.7}),
        ("straight", {"speed": 0.0}),
        ("circle", {"radius": 0.3}),
        ("circle", {"radius": 1.0, "shape": "wedge"}),
        ("s_curve", {"radius": 2.0}),
    ],
)
def test_scenarios_breaking_the_limits_are_refused(name, options, monkeypatch):
    # Built as specified (not fitted), its check against (22) refuses it.
    with monkeypatch.context() as patch:
        patch.setattr(scenarios, "fit_to_limits", lambda sc, dt, limits: sc)
        sc = build(name, **options)
    with pytest.raises(LimitViolation) as info:
        sc.reference(0.1)
    assert isinstance(info.value, ValueError)
    message = str(info.value)
    match = MESSAGE.search(message)
    assert match, message
    robot, field, value, time, bound, excess = match.groups()
    j, k = int(robot) - 1, round(float(time) / 0.1)
    table = sc.reference(0.1, check=False)
    actual = getattr(table, field)[k, j]
    assert actual == pytest.approx(float(value), abs=1e-4)
    assert abs(actual - float(bound)) == pytest.approx(float(excess), abs=2e-4)
    assert float(excess) > 0
    # Through the env: refused where the leader's own reference breaks (22);
    # a formation that does is fitted (formation_env.scenarios.fitting) within (22).
    leader = table.v_r[:, 0], table.omega_r[:, 0]
    if leader[0].max() > 0.6 or leader[0].min() < 1e-3 or np.abs(leader[1]).max() > 0.5:
        with pytest.raises(ValueError, match=r"robot R1\b"):
            formation_env.parallel_env(name, **options)
    else:
        fitted = build(name, **options)
        assert fitted.fitted != (1.0, 1.0)
        fitted.reference(0.1)


def test_shorter_blend_breaks_the_paper_limits():
    base = scenarios.paper()
    fast = FormationSchedule(
        base.schedule.shapes,
        "collateral",
        (ShapeSwitch(10.0, 12.0, "sequential"), ShapeSwitch(44.0, 60.0, "collateral")),
    )
    sc = scenarios.Scenario(
        "paper_fast_blend", base.path, fast, base.graph, base.duration
    )
    with pytest.raises(LimitViolation, match=r"paper_fast_blend: robot R[23]"):
        sc.reference(0.1)


def test_random_scenarios_respect_the_limits():
    for seed in range(5):
        sc = scenarios.random(np.random.default_rng(seed), n_robots=4)
        table = sc.reference(0.1)
        assert np.all(table.v_r <= 0.6) and np.all(np.abs(table.omega_r) <= 0.5)


def test_random_gives_up_with_a_clear_error():
    with pytest.raises(ValueError, match="no draw"):
        scenarios.random(np.random.default_rng(0), speed_range=(0.59, 0.6), max_tries=3)


# ------------------------------------------------------ interaction graph


@pytest.mark.parametrize(
    ("leaders", "match"),
    [
        ((), "R1"),
        (((0,),), "R1"),
        (((), ()), "R2 needs one leader"),
        (((), (0, 0)), "R2"),
        (((), (0,), (0, 1, 1)), "R3 needs one leader"),
        (((), (0,), (2,)), "R3's leaders must be distinct robots numbered before it"),
        (((), (0,), (0, 3)), "R3's leaders"),
        (((), (0,), (1, 1)), "R3's leaders"),
        (((), (0,), (0, 1), (-1,)), "R4's leaders"),
    ],
)
def test_interaction_graph_validation(leaders, match):
    with pytest.raises(ValueError, match=re.escape(match)):
        InteractionGraph(leaders)


def test_r2_can_only_use_sboc():
    # R2's only possible leader is R1: any pair is refused.
    for lead in [(0, 1), (1, 0), (0, 2)]:
        with pytest.raises(ValueError, match="R2"):
            InteractionGraph(((), lead, (0,)))


def test_interaction_graph_chain_and_indices():
    g = InteractionGraph.chain(4)
    assert g.leaders == ((), (0,), (0, 1), (1, 2))
    assert g.n_robots == 4
    np.testing.assert_array_equal(g.first, [0, 0, 0, 1])
    np.testing.assert_array_equal(g.second, [0, 0, 1, 2])
    np.testing.assert_array_equal(g.is_ssoc, [False, False, True, True])
    with pytest.raises(ValueError, match="at least 2"):
        InteractionGraph.chain(1)


def test_interaction_graph_star():
    g = InteractionGraph.star(5)
    assert g.leaders == ((), (0,), (0, 1), (0,), (0,))
    assert InteractionGraph.star(3) == InteractionGraph.chain(3)  # the paper's
    assert InteractionGraph.star(2).leaders == ((), (0,))
    with pytest.raises(ValueError, match="at least 2"):
        InteractionGraph.star(1)


def test_graph_option_of_the_scenarios():
    assert scenarios.straight(n_robots=6).graph == InteractionGraph.star(6)
    assert scenarios.straight(n_robots=6, graph="chain").graph == (
        InteractionGraph.chain(6)
    )
    assert scenarios.circle(n_robots=5, graph="star").graph == InteractionGraph.star(5)
    sc = scenarios.straight(n_robots=4, graph=[[1], [1], [2, 3]])
    assert sc.graph.leaders == ((), (0,), (0,), (1, 2))
    with pytest.raises(ValueError, match="R2"):
        scenarios.straight(n_robots=3, graph=[[1, 2], [1]])
    with pytest.raises(ValueError, match="2 entries"):
        scenarios.straight(n_robots=3, graph=[[1]])
    with pytest.raises(ValueError, match="n_robots"):
        scenarios.straight(n_robots=1)


@pytest.mark.parametrize("name", ["straight", "circle", "s_curve"])
def test_the_documented_default_graph_is_the_one_built(name):
    builder = scenarios.SCENARIOS[name].builder
    doc = inspect.getdoc(builder)
    graph_doc = doc.split("graph:", 1)[1].split("initial_poses:", 1)[0]
    default = re.search(r"``\"(\w+)\"`` \(the default", graph_doc)
    assert default is not None, graph_doc
    assert builder(n_robots=6).graph == getattr(InteractionGraph, default[1])(6)
