"""Kanayama error (5), its dynamics (6) and the costs (12), (13)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from formation_env import (
    PAPER_WEIGHTS,
    CostWeights,
    error_dynamics,
    kanayama_error,
    stage_cost,
    terminal_cost,
)
from formation_env.baselines.receding_horizon import error_step


def angle_diff(a, b):
    return np.remainder(np.asarray(a) - b + np.pi, 2.0 * np.pi) - np.pi


coords = st.floats(-50.0, 50.0)
angles = st.floats(-10.0, 10.0)
poses = st.tuples(coords, coords, angles)


@pytest.mark.parametrize(
    ("pose", "desired", "expected"),
    [
        # Robot at the origin heading +x: the error is the desired pose itself.
        ((0.0, 0.0, 0.0), (1.0, 2.0, 0.5), (1.0, 2.0, 0.5)),
        # Heading +y, desired 1 m further north: straight ahead.
        ((1.0, 1.0, 0.5 * math.pi), (1.0, 2.0, 0.5 * math.pi), (1.0, 0.0, 0.0)),
        # Heading +y, desired 1 m west: on the robot's left.
        ((1.0, 1.0, 0.5 * math.pi), (0.0, 1.0, 0.0), (0.0, 1.0, -0.5 * math.pi)),
        # Heading -x: the world offset (1, 1) is behind and to the right.
        ((2.0, 3.0, math.pi), (3.0, 4.0, math.pi), (-1.0, -1.0, 0.0)),
        # Heading 45 degrees, desired sqrt(2) along it.
        ((0.0, 0.0, 0.25 * math.pi), (1.0, 1.0, 0.25 * math.pi), (math.sqrt(2), 0, 0)),
        # Heading error wraps: 3 -> -3 is a turn of 2 pi - 6 to the left.
        ((0.0, 0.0, 3.0), (0.0, 0.0, -3.0), (0.0, 0.0, 2.0 * math.pi - 6.0)),
        ((0.0, 0.0, -3.0), (0.0, 0.0, 3.0), (0.0, 0.0, 6.0 - 2.0 * math.pi)),
    ],
)
def test_kanayama_hand_cases(pose, desired, expected):
    np.testing.assert_allclose(kanayama_error(pose, desired), expected, atol=1e-14)


def test_heading_error_is_wrapped_to_half_open_interval():
    e = kanayama_error([0.0, 0.0, 0.0], [0.0, 0.0, math.pi])
    assert e[2] == pytest.approx(-math.pi)
    e = kanayama_error([0.0, 0.0, -math.pi], [0.0, 0.0, 0.0])
    assert -math.pi <= e[2] < math.pi


@given(poses, poses)
def test_error_norm_and_range(pose, desired):
    e = kanayama_error(pose, desired)
    dist = math.hypot(desired[0] - pose[0], desired[1] - pose[1])
    assert math.hypot(e[0], e[1]) == pytest.approx(dist, rel=1e-12, abs=1e-12)
    assert -math.pi <= e[2] < math.pi
    assert abs(angle_diff(e[2], desired[2] - pose[2])) < 1e-12
    # Rotating the error back by theta gives the world-frame difference.
    c, s = math.cos(pose[2]), math.sin(pose[2])
    assert c * e[0] - s * e[1] == pytest.approx(desired[0] - pose[0], abs=1e-11)
    assert s * e[0] + c * e[1] == pytest.approx(desired[1] - pose[1], abs=1e-11)


def rigid_motion(pose, phi, tx, ty):
    x, y, th = pose
    c, s = math.cos(phi), math.sin(phi)
    return (c * x - s * y + tx, s * x + c * y + ty, th + phi)


@given(poses, poses, angles, coords, coords)
def test_error_is_invariant_under_rigid_motion(pose, desired, phi, tx, ty):
    before = kanayama_error(pose, desired)
    after = kanayama_error(
        rigid_motion(pose, phi, tx, ty), rigid_motion(desired, phi, tx, ty)
    )
    np.testing.assert_allclose(after[:2], before[:2], atol=1e-9)
    assert abs(angle_diff(after[2], before[2])) < 1e-9


def test_broadcasting():
    rng = np.random.default_rng(3)
    pose = rng.uniform(-2, 2, size=(4, 1, 3))
    desired = rng.uniform(-2, 2, size=(6, 3))
    e = kanayama_error(pose, desired)
    assert e.shape == (4, 6, 3)
    for i in range(4):
        for k in range(6):
            np.testing.assert_array_equal(
                e[i, k], kanayama_error(pose[i, 0], desired[k])
            )


# -------------------------------------------------------- error dynamics (6)


def arc(pose, v, omega, t):
    """Closed-form unicycle motion under constant (v, omega) (omega != 0)."""
    x, y, th = pose
    return (
        x + v / omega * (math.sin(th + omega * t) - math.sin(th)),
        y - v / omega * (math.cos(th + omega * t) - math.cos(th)),
        th + omega * t,
    )


turns = st.floats(0.05, 1.5).flatmap(lambda w: st.sampled_from([w, -w]))


@given(
    st.tuples(st.floats(-5, 5), st.floats(-5, 5), angles),
    st.tuples(st.floats(-5, 5), st.floats(-5, 5), angles),
    st.floats(-1.0, 1.0),
    turns,
    st.floats(0.05, 1.0),
    turns,
)
def test_error_dynamics_match_finite_differences(pose, desired, v, omega, v_r, omega_r):
    """Robot and desired trajectory both move as unicycles: e' follows (6)."""
    e0 = kanayama_error(pose, desired)
    assume(abs(abs(e0[2]) - math.pi) > 1e-3)  # the wrap is not differentiable
    h = 1e-5
    e_plus = kanayama_error(arc(pose, v, omega, h), arc(desired, v_r, omega_r, h))
    e_minus = kanayama_error(arc(pose, v, omega, -h), arc(desired, v_r, omega_r, -h))
    numeric = (e_plus - e_minus) / (2.0 * h)
    got = error_dynamics(e0, v_r, omega_r, np.array([v, omega]))
    np.testing.assert_allclose(got, numeric, atol=1e-6)


def test_error_dynamics_hand_values():
    # Zero error and the reference inputs: the error stays zero.
    np.testing.assert_allclose(
        error_dynamics([0.0, 0.0, 0.0], 0.3, 0.1, [0.3, 0.1]), [0.0, 0.0, 0.0]
    )
    # x_e' = v_r cos(th_e) - v + y_e w, y_e' = v_r sin(th_e) - x_e w, th_e' = w_r - w
    got = error_dynamics([1.0, 2.0, 0.5 * math.pi], 0.4, 0.2, [0.1, -0.3])
    np.testing.assert_allclose(got, [0.0 - 0.1 - 0.6, 0.4 + 0.3, 0.5], atol=1e-15)


def test_error_dynamics_broadcast():
    e = np.zeros((5, 3, 3))
    got = error_dynamics(e, np.full((5, 3), 0.3), np.zeros((5, 3)), np.zeros((5, 3, 2)))
    assert got.shape == (5, 3, 3)
    np.testing.assert_allclose(got[..., 0], 0.3)


def rk4_error(error, v, omega, v_r, omega_r, dt, n=400):
    """Integrate (6) with classic RK4 (pure Python, independent of the code)."""

    def rate(e):
        x, y, th = e
        return (
            v_r * math.cos(th) - v + y * omega,
            v_r * math.sin(th) - x * omega,
            omega_r - omega,
        )

    e = tuple(error)
    h = dt / n
    for _ in range(n):
        k1 = rate(e)
        k2 = rate(tuple(a + 0.5 * h * b for a, b in zip(e, k1, strict=True)))
        k3 = rate(tuple(a + 0.5 * h * b for a, b in zip(e, k2, strict=True)))
        k4 = rate(tuple(a + h * b for a, b in zip(e, k3, strict=True)))
        e = tuple(
            a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(e, k1, k2, k3, k4, strict=True)
        )
    return e


@given(
    st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3.0, 3.0)),
    st.floats(-0.5, 0.6),
    st.floats(-0.5, 0.5),
    st.floats(0.0, 0.6),
    st.floats(-0.5, 0.5),
)
def test_error_step_solves_the_error_dynamics(error, v, omega, v_r, omega_r):
    """The exact step of the error under constant inputs integrates (6)."""
    dt = 0.1
    got = error_step(*error, v, omega, v_r, omega_r, dt)
    expected = rk4_error(error, v, omega, v_r, omega_r, dt)
    np.testing.assert_allclose(got[:2], expected[:2], atol=1e-11)
    assert abs(angle_diff(got[2], expected[2])) < 1e-11


@given(
    st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3.0, 3.0)),
    st.floats(-0.5, 0.6),
    st.floats(-0.5, 0.5),
    st.floats(0.0, 0.6),
    st.floats(-0.5, 0.5),
)
def test_error_step_rate_is_the_error_dynamics(error, v, omega, v_r, omega_r):
    """(e(h) - e(-h)) / 2h -> e' of (6): a central finite difference."""
    h = 1e-5
    plus = np.array(error_step(*error, v, omega, v_r, omega_r, h))
    minus = np.array(error_step(*error, v, omega, v_r, omega_r, -h))
    numeric = (plus - minus) / (2.0 * h)
    numeric[2] = angle_diff(plus[2], minus[2]) / (2.0 * h)
    got = error_dynamics(error, v_r, omega_r, np.array([v, omega]))
    np.testing.assert_allclose(numeric, got, atol=1e-8)


def test_error_step_hand_values():
    # 1 m ahead on a straight reference at 0.3 m/s, the robot at 0.5 m/s:
    # x_e = 1 + 0.1 (0.3 - 0.5) = 0.98
    got = error_step(1.0, 0.0, 0.0, 0.5, 0.0, 0.3, 0.0, 0.1)
    np.testing.assert_allclose(got, [0.98, 0.0, 0.0], atol=1e-15)
    # the robot turns in place by 0.5 rad: the error turns by -0.5
    got = error_step(1.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 1.0)
    np.testing.assert_allclose(got, [math.cos(0.5), -math.sin(0.5), -0.5], atol=1e-15)
    # both follow the same arc: the error is unchanged
    got = error_step(0.0, 0.0, 0.0, 0.3, 0.2, 0.3, 0.2, 0.7)
    np.testing.assert_allclose(got, [0.0, 0.0, 0.0], atol=1e-15)


# --------------------------------------------------------------- costs


def test_stage_cost_hand_values():
    # L = 0.1 * 1 + 0.1 * 4 + 0.05 * 9
    assert float(stage_cost([1.0, 2.0, 3.0])) == pytest.approx(0.95)
    assert float(stage_cost([0.0, 0.0, 0.0])) == 0.0
    assert float(stage_cost([-1.0, 0.0, 0.0])) == pytest.approx(0.1)
    assert float(stage_cost([0.0, 0.0, math.pi])) == pytest.approx(0.05 * math.pi**2)
    w = CostWeights(1.0, 2.0, 3.0)
    assert float(stage_cost([1.0, 1.0, 1.0], w)) == pytest.approx(6.0)
    assert float(stage_cost([2.0, -1.0, 0.5], w)) == pytest.approx(4 + 2 + 0.75)


def test_paper_weights():
    assert (PAPER_WEIGHTS.q1, PAPER_WEIGHTS.q2, PAPER_WEIGHTS.q3) == (0.1, 0.1, 0.05)


def test_terminal_cost_hand_values():
    assert float(terminal_cost([1.0, 2.0, 3.0])) == pytest.approx(7.0)
    assert float(terminal_cost([0.0, 0.0, 0.0])) == 0.0
    assert float(terminal_cost([0.0, -2.0, 0.0])) == pytest.approx(2.0)


def test_costs_broadcast():
    e = np.arange(24, dtype=float).reshape(2, 4, 3)
    stage = stage_cost(e)
    term = terminal_cost(e)
    assert stage.shape == term.shape == (2, 4)
    for idx in np.ndindex(2, 4):
        x, y, t = e[idx]
        assert stage[idx] == pytest.approx(0.1 * x * x + 0.1 * y * y + 0.05 * t * t)
        assert term[idx] == pytest.approx(0.5 * (x * x + y * y + t * t))


@pytest.mark.parametrize(
    "q", [(-0.1, 0.1, 0.05), (0.1, -1.0, 0.05), (0.1, 0.1, float("nan"))]
)
def test_invalid_weights_are_refused(q):
    with pytest.raises(ValueError, match="q1, q2, q3"):
        CostWeights(*q)
