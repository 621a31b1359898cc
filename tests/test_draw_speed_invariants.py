"""The fast reference pipeline against plain restatements of its formulas.

The table of a scenario is built robot by robot, with the profiles'
coefficients cached, the quadrature pieces found once and the limits
checked before the leader is integrated. These tests hold it to the
straightforward versions (every profile piece searched per time, one
formation-parameter pass per leader): the same numbers, bit for bit where
the operations are the same, and the same refusals.
"""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.model.geometry import formation_parameters
from formation_env.model.unicycle import PAPER_LIMITS, InputLimits, wrap_angle
from formation_env.scenarios import builtin as scenarios
from formation_env.scenarios.path import (
    _GAUSS_NODES,
    _GAUSS_WEIGHTS,
    MAX_PIECE,
    PiecewiseLinear,
)
from formation_env.scenarios.reference import (
    InteractionGraph,
    LimitViolation,
    check_reference_limits,
    path_reference_table,
    reference_table,
)


def plain_antiderivative(f: PiecewiseLinear, s):
    """``F(s)`` with ``F(knots[0]) = 0``, each branch written out."""
    t, v = np.asarray(f.knots, float), np.asarray(f.values, float)
    s = np.asarray(s, float)
    if t.size == 1:
        return (s - t[0]) * v[0]
    cum = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))))
    piece = np.clip(np.searchsorted(t, s, side="right") - 1, 0, t.size - 2)
    t0, f0 = t[piece], v[piece]
    slope = (v[piece + 1] - f0) / (t[piece + 1] - t0)
    ds = s - t0
    inner = cum[piece] + f0 * ds + 0.5 * slope * ds**2
    before = (s - t[0]) * v[0]
    after = cum[-1] + (s - t[-1]) * v[-1]
    return np.where(s < t[0], before, np.where(s > t[-1], after, inner))


def plain_slope(f: PiecewiseLinear, s):
    t, v = np.asarray(f.knots, float), np.asarray(f.values, float)
    s = np.asarray(s, float)
    if t.size == 1:
        return np.zeros_like(s)
    slopes = np.diff(v) / np.diff(t)
    piece = np.searchsorted(t, s, side="right") - 1
    inside = (piece >= 0) & (piece < slopes.size)
    return np.where(inside, slopes[np.clip(piece, 0, slopes.size - 1)], 0.0)


def plain_pose(path, times):
    """The leader's pose: 8-point Gauss-Legendre on every piece, row by row."""

    def heading(x):
        turn = path.turn_rate
        return path.start[2] + (
            plain_antiderivative(turn, x) - plain_antiderivative(turn, 0.0)
        )

    knots = np.concatenate((path.speed.knot_times, path.turn_rate.knot_times))
    top = times.max(initial=0.0)
    grid = np.arange(0.0, top, MAX_PIECE)
    breaks = np.unique(
        np.concatenate(([0.0], times, knots[(knots > 0) & (knots < top)], grid))
    )
    lo, hi = breaks[:-1], breaks[1:]
    half = 0.5 * (hi - lo)
    nodes = (lo + half)[:, None] + half[:, None] * _GAUSS_NODES
    speed, theta = path.speed(nodes), heading(nodes)
    dx = half * ((speed * np.cos(theta)) @ _GAUSS_WEIGHTS)
    dy = half * ((speed * np.sin(theta)) @ _GAUSS_WEIGHTS)
    where = np.searchsorted(breaks, times)
    pose = np.empty((times.size, 3))
    pose[:, 0] = (path.start[0] + np.concatenate(([0.0], np.cumsum(dx))))[where]
    pose[:, 1] = (path.start[1] + np.concatenate(([0.0], np.cumsum(dy))))[where]
    pose[:, 2] = heading(times)
    return pose


def plain_table(sc, time):
    """The reference table, formula by formula, time first."""
    path, off, graph = sc.path, sc.schedule.offsets(time), sc.graph
    o, do, d2o = (np.ascontiguousarray(a) for a in off)
    v = path.speed(time)[:, None]
    dv = plain_slope(path.speed, time)[:, None]
    w = path.turn_rate(time)[:, None]
    dw = plain_slope(path.turn_rate, time)[:, None]
    ux = v - w * o[..., 1] + do[..., 0]
    uy = w * o[..., 0] + do[..., 1]
    dux = dv - dw * o[..., 1] - w * do[..., 1] + d2o[..., 0]
    duy = dw * o[..., 0] + w * do[..., 0] + d2o[..., 1]
    speed_sq = ux**2 + uy**2
    with np.errstate(divide="ignore", invalid="ignore"):
        omega_r = w + np.where(speed_sq > 0, (ux * duy - uy * dux) / speed_sq, 0.0)
    leader = plain_pose(path, time)
    theta1 = leader[:, None, 2]
    pose = np.empty(o.shape[:-1] + (3,))
    pose[..., 0] = leader[:, None, 0] + np.cos(theta1) * o[..., 0]
    pose[..., 0] -= np.sin(theta1) * o[..., 1]
    pose[..., 1] = leader[:, None, 1] + np.sin(theta1) * o[..., 0]
    pose[..., 1] += np.cos(theta1) * o[..., 1]
    pose[..., 2] = wrap_angle(theta1 + np.arctan2(uy, ux))
    lead_i, lead_k = pose[:, graph.first], pose[:, graph.second]
    sep, psi, beta = formation_parameters(lead_i, pose)
    sep2, _, _ = formation_parameters(lead_k, pose)
    to_k = lead_k[..., :2] - lead_i[..., :2]
    to_j = pose[..., :2] - lead_i[..., :2]
    cross = to_k[..., 0] * to_j[..., 1] - to_k[..., 1] * to_j[..., 0]
    scale = np.linalg.norm(to_k, axis=-1) * np.linalg.norm(to_j, axis=-1)
    side = np.where(scale > 0, cross / np.where(scale > 0, scale, 1.0), 0.0)  # sine
    side = np.where(graph.is_ssoc, side, 0.0)
    return {
        "pose": pose,
        "v_r": np.sqrt(speed_sq),
        "omega_r": omega_r,
        "separation": sep,
        "bearing": psi,
        "deviation": beta,
        "separation2": sep2,
        "side": side,
    }


@pytest.mark.parametrize(
    "profile",
    [
        ((0.0,), (0.3,)),
        ((0.0, 3.5, 6.5, 13.0, 16.0), (0.0, 0.0, 0.04, 0.04, -0.02)),
        ((-2.0, 1.0, 4.0), (0.5, -1.0, 2.0)),
        ((1.0, 3.0, 4.0), (0.0, 2.0, -1.0)),
    ],
)
def test_profile_integral_and_slope_match_the_plain_formulas(profile):
    f = PiecewiseLinear(*profile)
    s = np.concatenate(
        (np.linspace(-5.0, 20.0, 501), np.asarray(profile[0]), [-np.inf, np.inf])
    )
    with np.errstate(invalid="ignore"):  # 0 * inf on a flat end: NaN in both
        plain = plain_antiderivative(f, s) - plain_antiderivative(f, 0.0)
        fast = f.integral(s)
    np.testing.assert_array_equal(fast, plain)
    np.testing.assert_array_equal(f.slope(s), plain_slope(f, s))


@pytest.mark.parametrize(
    "options",
    [
        {"n_robots": 3},
        {"n_robots": 2, "max_switches": 4},
        {"n_robots": 6, "duration": 25.0},
        {"n_robots": 4, "duration": 6.0},  # few steps: the short-table paths
    ],
)
def test_random_tables_match_the_plain_formulas(options):
    rng = np.random.default_rng(7)
    for _ in range(12):
        sc = scenarios.random(rng, **options)
        table = sc.reference(0.1)
        plain = plain_table(sc, table.time)
        for name, expected in plain.items():
            got = getattr(table, name)
            assert got.shape == expected.shape, name
            # The same operations on the same numbers: bit for bit, but for
            # the deviation's wrap, which may take another (equally exact)
            # branch on short tables.
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12, err_msg=name)
            if name != "deviation":
                np.testing.assert_array_equal(got, expected, err_msg=name)


def test_the_table_is_the_same_through_every_entry_point():
    sc = scenarios.random(np.random.default_rng(3), n_robots=4)
    time = np.arange(sc.num_steps(0.1) + 1) * 0.1
    cached = sc.reference(0.1)
    direct = path_reference_table(sc.path, sc.schedule, sc.graph, time)
    split = reference_table(
        sc.path.evaluate(time), sc.schedule.offsets(time), sc.graph, time
    )
    for a, b, c in zip(cached, direct, split, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_early_refusal_matches_the_check_of_the_whole_table():
    rng = np.random.default_rng(11)
    tight = InputLimits(v_max=0.33, omega_max=0.2, omega_min=-0.2)
    refused = 0
    for _ in range(30):
        sc = scenarios.random(rng, n_robots=3)
        time = np.arange(sc.num_steps(0.1) + 1) * 0.1
        full = path_reference_table(sc.path, sc.schedule, sc.graph, time)
        try:
            check_reference_limits(full, tight, "random")
        except LimitViolation as error:
            refused += 1
            with pytest.raises(LimitViolation) as early:
                path_reference_table(
                    sc.path, sc.schedule, sc.graph, time, tight, "random"
                )
            assert str(early.value) == str(error)
            # A refused table is not kept: unchecked, it is built and matches.
            with pytest.raises(LimitViolation):
                sc.reference(0.1, tight)
            for a, b in zip(sc.reference(0.1, tight, check=False), full, strict=True):
                np.testing.assert_array_equal(a, b)
        else:
            table = path_reference_table(
                sc.path, sc.schedule, sc.graph, time, tight, "random"
            )
            for a, b in zip(table, full, strict=True):
                np.testing.assert_array_equal(a, b)
    assert 0 < refused < 30


def test_a_kept_table_is_checked_against_new_limits():
    sc = scenarios.random(np.random.default_rng(5), n_robots=3)
    sc.reference(0.1, PAPER_LIMITS)
    with pytest.raises(LimitViolation):
        sc.reference(0.1, InputLimits(v_max=0.01))
    table = sc.reference(0.1, PAPER_LIMITS)
    assert not table.pose.flags.writeable


def test_graph_indices_are_kept_read_only():
    graph = InteractionGraph(((), (0,), (0, 1), (1,)))
    assert graph.first is graph.first
    for array in (graph.first, graph.second, graph.is_ssoc):
        assert not array.flags.writeable
    np.testing.assert_array_equal(graph.is_ssoc, [False, False, True, False])
