"""The exact zero-order-hold unicycle step (eq. 1) and the input limits (22)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formation_env import (
    PAPER_LIMITS,
    InputLimits,
    clip_action,
    unicycle_step,
    wrap_angle,
)
from formation_env.model.unicycle import (
    FLOOR_WRAP_SIZE,
    SMALL_TURN,
    half_turn_sincos,
    sin_ratio,
    step_heading_row,
    step_row,
    wrap_float,
    wrap_row,
)


def rk4_unicycle(
    pose: tuple[float, float, float], v: float, omega: float, dt: float, n: int = 2000
) -> tuple[float, float, float]:
    """Integrate eq. (1) with classic RK4 (pure Python, independent of the code)."""
    x, y, th = pose
    h = dt / n
    for _ in range(n):
        # x' = v cos th, y' = v sin th, th' = omega: th is linear in time, so the
        # stages only need th at t, t + h/2, t + h.
        c1, s1 = math.cos(th), math.sin(th)
        c2, s2 = math.cos(th + 0.5 * h * omega), math.sin(th + 0.5 * h * omega)
        c4, s4 = math.cos(th + h * omega), math.sin(th + h * omega)
        x += h / 6.0 * v * (c1 + 4.0 * c2 + c4)
        y += h / 6.0 * v * (s1 + 4.0 * s2 + s4)
        th += h * omega
    return x, y, th


def angle_diff(a: float, b: float) -> float:
    """Smallest signed difference of two angles."""
    return math.remainder(a - b, 2.0 * math.pi)


coords = st.floats(-100.0, 100.0)
headings = st.floats(-20.0, 20.0)
speeds = st.floats(-2.0, 2.0)
periods = st.floats(1e-6, 2.0)
turn_rates = st.one_of(
    st.floats(-3.0, 3.0),
    st.just(0.0),
    st.just(-0.0),
    # |omega dt| -> 0: the straight-line limit must be smooth, with no 0/0.
    st.floats(1e-300, 1e-6).flatmap(lambda w: st.sampled_from([w, -w])),
)


@given(coords, coords, headings, speeds, turn_rates, periods)
def test_step_matches_rk4(x, y, th, v, omega, dt):
    got = unicycle_step(np.array([x, y, th]), np.array([v, omega]), dt)
    ex, ey, eth = rk4_unicycle((x, y, th), v, omega, dt)
    assert np.all(np.isfinite(got))
    scale = 1e-9 * (1.0 + abs(x) + abs(y))
    assert got[0] == pytest.approx(ex, abs=scale)
    assert got[1] == pytest.approx(ey, abs=scale)
    assert abs(angle_diff(got[2], eth)) < 1e-9
    assert -math.pi <= got[2] < math.pi


@given(coords, coords, headings, speeds, periods)
def test_zero_turn_rate_is_a_straight_line(x, y, th, v, dt):
    got = unicycle_step([x, y, th], [v, 0.0], dt)
    assert got[0] == pytest.approx(x + v * dt * math.cos(th), abs=1e-12)
    assert got[1] == pytest.approx(y + v * dt * math.sin(th), abs=1e-12)
    assert abs(angle_diff(got[2], th)) < 1e-12


@given(headings, speeds, st.floats(1e-12, 1e-5), periods)
def test_straight_line_limit_is_continuous(th, v, omega, dt):
    """Tiny turn rates approach the straight line smoothly (no cancellation)."""
    turning = unicycle_step([0.0, 0.0, th], [v, omega], dt)
    straight = unicycle_step([0.0, 0.0, th], [v, 0.0], dt)
    # The arc leaves the line by about v dt^2 omega / 2.
    bound = abs(v) * dt * dt * omega + 1e-15
    assert np.hypot(*(turning[:2] - straight[:2])) <= bound


@given(headings)
def test_heading_is_wrapped(th):
    got = unicycle_step([0.0, 0.0, th], [0.0, 0.0], 0.1)
    assert -math.pi <= got[2] < math.pi
    assert abs(angle_diff(got[2], th)) < 1e-12


@pytest.mark.parametrize(
    "angle",
    [
        math.pi,
        -math.pi,
        np.nextafter(-math.pi, -4.0),
        np.nextafter(math.pi, 4.0),
        np.nextafter(math.pi, 0.0),
        3.0 * math.pi,
        -3.0 * math.pi,
        -1e-300,
        1e-300,
        0.0,
        -0.0,
        2.0 * math.pi,
        -2.0 * math.pi,
        1e6,
    ],
)
def test_wrap_angle_range(angle):
    got = float(wrap_angle(angle))
    assert -math.pi <= got < math.pi
    assert abs(angle_diff(got, angle)) < 1e-9


def test_wrap_angle_values():
    assert float(wrap_angle(math.pi)) == -math.pi
    assert float(wrap_angle(0.5 * math.pi)) == pytest.approx(0.5 * math.pi)
    assert float(wrap_angle(1.5 * math.pi)) == pytest.approx(-0.5 * math.pi)
    assert float(wrap_angle(-1.5 * math.pi)) == pytest.approx(0.5 * math.pi)
    assert wrap_angle(np.zeros((2, 3))).shape == (2, 3)


def test_quarter_circle():
    # v = 1, omega = pi/2 for 1 s: a quarter of the circle of radius 2/pi
    # centred at (0, 2/pi), ending at (2/pi, 2/pi) heading +y.
    r = 2.0 / math.pi
    got = unicycle_step([0.0, 0.0, 0.0], [1.0, 0.5 * math.pi], 1.0)
    np.testing.assert_allclose(got, [r, r, 0.5 * math.pi], atol=1e-15)


def test_quarter_circle_right_turn_from_rotated_start():
    # Heading +y, turning right (omega < 0): centre at (1 + r, 2), ends at
    # (1 + r, 2 + r) heading +x.
    r = 0.5
    omega = -1.0
    dt = 0.5 * math.pi  # a quarter turn at |omega| = 1
    got = unicycle_step([1.0, 2.0, 0.5 * math.pi], [r * abs(omega), omega], dt)
    np.testing.assert_allclose(got, [1.0 + r, 2.0 + r, 0.0], atol=1e-15)


def test_half_and_full_circle():
    r = 1.0 / math.pi
    half = unicycle_step([0.0, 0.0, 0.0], [1.0, math.pi], 1.0)
    np.testing.assert_allclose(half[:2], [0.0, 2.0 * r], atol=1e-15)
    assert half[2] == pytest.approx(-math.pi)  # pi wraps to -pi
    full = unicycle_step([3.0, -1.0, 0.3], [1.0, 2.0 * math.pi], 1.0)
    np.testing.assert_allclose(full, [3.0, -1.0, 0.3], atol=1e-14)


def test_straight_and_reverse():
    got = unicycle_step([1.0, 2.0, 0.25 * math.pi], [2.0, 0.0], 0.5)
    s = math.sqrt(0.5)
    np.testing.assert_allclose(got, [1.0 + s, 2.0 + s, 0.25 * math.pi], atol=1e-15)
    back = unicycle_step([1.0, 2.0, 0.0], [-0.5, 0.0], 2.0)
    np.testing.assert_allclose(back, [0.0, 2.0, 0.0], atol=1e-15)
    spin = unicycle_step([1.0, 2.0, 0.0], [0.0, 0.5], 2.0)
    np.testing.assert_allclose(spin, [1.0, 2.0, 1.0], atol=1e-15)


def test_zero_period_is_identity():
    pose = np.array([0.3, -0.7, 1.1])
    np.testing.assert_allclose(unicycle_step(pose, [0.4, 0.2], 0.0), pose, atol=1e-15)


def test_steps_compose():
    """Two half steps under constant inputs equal one full step (exactness)."""
    pose = np.array([0.5, -1.0, 2.5])
    action = np.array([0.45, -0.37])
    one = unicycle_step(pose, action, 0.8)
    two = unicycle_step(unicycle_step(pose, action, 0.4), action, 0.4)
    np.testing.assert_allclose(one[:2], two[:2], atol=1e-14)
    assert abs(angle_diff(one[2], two[2])) < 1e-14


def test_broadcasting_over_leading_dims():
    rng = np.random.default_rng(7)
    poses = rng.uniform(-3, 3, size=(4, 1, 3))
    actions = rng.uniform(-1, 1, size=(5, 2))
    got = unicycle_step(poses, actions, 0.3)
    assert got.shape == (4, 5, 3)
    for i in range(4):
        for k in range(5):
            expected = rk4_unicycle(tuple(poses[i, 0]), *actions[k], 0.3, n=200)
            np.testing.assert_allclose(got[i, k, :2], expected[:2], atol=1e-10)
            assert abs(angle_diff(got[i, k, 2], expected[2])) < 1e-10
    # One pose, many actions; many poses, one action; batched (B, n, .) arrays.
    assert unicycle_step(poses[0, 0], actions, 0.1).shape == (5, 3)
    assert unicycle_step(poses[:, 0], actions[0], 0.1).shape == (4, 3)
    batch = rng.uniform(-1, 1, size=(2, 3, 3))
    acts = rng.uniform(-1, 1, size=(2, 3, 2))
    out = unicycle_step(batch, acts, 0.1)
    assert out.shape == (2, 3, 3)
    np.testing.assert_array_equal(
        out[1, 2], unicycle_step(batch[1, 2], acts[1, 2], 0.1)
    )


def test_inputs_are_not_modified():
    pose = np.array([1.0, 2.0, 3.0])
    action = np.array([0.3, 0.2])
    unicycle_step(pose, action, 0.1)
    np.testing.assert_array_equal(pose, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(action, [0.3, 0.2])


# ------------------------------------------------ the one compiled step


@given(coords, coords, headings, speeds, turn_rates, periods)
def test_step_row_is_unicycle_step_and_rk4(x, y, th, v, omega, dt):
    got = step_row(x, y, th, v, omega, dt)
    assert got == tuple(unicycle_step([x, y, th], [v, omega], dt))
    ex, ey, eth = rk4_unicycle((x, y, th), v, omega, dt, n=500)
    scale = 1e-9 * (1.0 + abs(x) + abs(y))
    assert got[0] == pytest.approx(ex, abs=scale)
    assert got[1] == pytest.approx(ey, abs=scale)
    assert abs(angle_diff(got[2], eth)) < 1e-9


@given(coords, coords, headings, speeds, turn_rates, periods)
def test_the_step_by_turns_is_the_arc_of_cosines_of_sums(x, y, th, v, omega, dt):
    # independent: the chord along theta + h with libm's cos and sin of the sum
    x1, y1, th1, cos1, sin1 = step_heading_row(
        x, y, th, math.cos(th), math.sin(th), v, omega, dt
    )
    h = 0.5 * omega * dt
    chord = v * dt * (math.sin(h) / h if h else 1.0)
    scale = 1e-15 * (1.0 + abs(x) + abs(y))
    assert x1 == pytest.approx(x + chord * math.cos(th + h), abs=scale)
    assert y1 == pytest.approx(y + chord * math.sin(th + h), abs=scale)
    assert th1 == wrap_row(th + h + h)
    # the new heading's cos and sin, by two turns, are libm's of it to a few
    # ulp, plus the rounding of the sum theta + 2 h that the heading carries
    tol = 1e-15 + 4.0 * math.ulp(abs(th) + 2.0 * abs(h))
    assert cos1 == pytest.approx(math.cos(th1), abs=tol)
    assert sin1 == pytest.approx(math.sin(th1), abs=tol)


def test_the_step_by_turns_keeps_the_chord_ratio_of_sin_ratio():
    for omega in (0.0, -0.0, 1e-300, -3e-21, 2e-20, 1e-8, -0.7, 1.9, 30.0):
        h = omega * 0.05
        x1, _, _, _, _ = step_heading_row(0.0, 0.0, 0.0, 1.0, 0.0, 1.0, omega, 0.1)
        # along theta + h = h: x = chord cos(h); the chord's ratio is sin_ratio(h)
        assert x1 == pytest.approx(0.1 * sin_ratio(h) * math.cos(h), rel=4e-16)


def test_the_half_turn_series_are_within_an_ulp_of_50_digit_sin_and_cos():
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 50
    grid = np.concatenate(
        [
            np.linspace(-SMALL_TURN, SMALL_TURN, 4001),
            np.geomspace(1e-12, SMALL_TURN, 400),
            [np.nextafter(SMALL_TURN, 0.0), 0.0, -0.0, 5e-324],
        ]
    )
    for h in grid.tolist():
        sin_h, cos_h, ratio = half_turn_sincos(h)
        exact_sin = mpmath.sin(mpmath.mpf(h))
        exact_cos = mpmath.cos(mpmath.mpf(h))
        assert abs(mpmath.mpf(sin_h) - exact_sin) <= math.ulp(float(exact_sin)), h
        assert abs(mpmath.mpf(cos_h) - exact_cos) <= math.ulp(float(exact_cos)), h
        if h != 0.0:
            exact_ratio = exact_sin / mpmath.mpf(h)
            assert abs(mpmath.mpf(ratio) - exact_ratio) <= math.ulp(1.0), h
        # and libm's to an ulp
        assert sin_h == pytest.approx(math.sin(h), rel=2.3e-16, abs=5e-324)
        assert cos_h == pytest.approx(math.cos(h), rel=2.3e-16)
    assert half_turn_sincos(0.0) == (0.0, 1.0, 1.0)


def test_the_half_turn_above_the_series_is_libm():
    for h in (np.nextafter(SMALL_TURN, 1.0), -0.07, 0.3, -1.5, 2.9):
        assert half_turn_sincos(h) == (math.sin(h), math.cos(h), math.sin(h) / h)


def test_step_row_hand_worked():
    # a quarter circle of radius 1 from the origin heading +x: chord sqrt(2)
    # along pi/4 -> (1, 1), heading pi/2
    got = step_row(0.0, 0.0, 0.0, 0.5 * math.pi, 0.5 * math.pi, 1.0)
    np.testing.assert_allclose(got, [1.0, 1.0, 0.5 * math.pi], atol=1e-15)
    # straight: exactly x + v dt cos(theta) (the chord's sin(h)/h is 1.0)
    assert step_row(1.0, 2.0, 0.0, 0.5, 0.0, 2.0) == (2.0, 2.0, 0.0)


def test_unicycle_step_is_step_row_on_every_row_whatever_the_size():
    # from FLOOR_WRAP_SIZE poses on too (wrap_angle would switch to floor)
    rng = np.random.default_rng(11)
    n = 2 * FLOOR_WRAP_SIZE
    poses = rng.uniform(-4.0, 4.0, (n, 3))
    actions = rng.uniform(-0.6, 0.6, (n, 2))
    got = unicycle_step(poses, actions, 0.1)
    expected = [step_row(*p, *a, 0.1) for p, a in zip(poses, actions, strict=True)]
    np.testing.assert_array_equal(got, expected)
    # out= may be the pose array itself
    same = poses.copy()
    assert unicycle_step(same, actions, 0.1, out=same) is same
    np.testing.assert_array_equal(same, got)


@given(st.floats(-1e3, 1e3))
def test_sin_ratio_is_even_and_sin_a_over_a(a):
    assert sin_ratio(a) == sin_ratio(-a)
    if abs(a) >= 1e-20:
        assert sin_ratio(a) == math.sin(abs(a)) / abs(a)
    else:
        assert sin_ratio(a) == 1.0


def test_sin_ratio_hand_values():
    assert sin_ratio(0.0) == 1.0
    assert sin_ratio(-0.0) == 1.0
    assert sin_ratio(1e-300) == 1.0
    assert sin_ratio(0.5 * math.pi) == pytest.approx(2.0 / math.pi, rel=1e-15)
    assert abs(sin_ratio(math.pi)) < 1e-16
    # 1 - a^2 / 6 near 0 (no cancellation)
    assert sin_ratio(1e-4) == pytest.approx(1.0 - 1e-8 / 6.0, rel=1e-16)


@given(st.floats(-1e4, 1e4))
def test_wrap_row_is_wrap_angle(angle):
    assert wrap_row(angle) == float(wrap_angle(angle))
    assert -math.pi <= wrap_row(angle) < math.pi


def test_wrap_row_hand_values():
    below_pi = math.nextafter(math.pi, 0.0)
    assert wrap_row(math.pi) == -math.pi
    assert wrap_row(-math.pi) == -math.pi
    assert wrap_row(3.0 * math.pi) == -math.pi
    assert wrap_row(math.nextafter(-math.pi, -4.0)) == below_pi
    assert wrap_row(0.25) == pytest.approx(0.25, abs=1e-15)


# ------------------------------------------------------------- limits (22)


def test_paper_limits():
    lim = PAPER_LIMITS
    assert (lim.v_min, lim.v_max, lim.omega_min, lim.omega_max) == (
        -0.5,
        0.6,
        -0.5,
        0.5,
    )
    np.testing.assert_array_equal(lim.low, [-0.5, -0.5])
    np.testing.assert_array_equal(lim.high, [0.6, 0.5])


@pytest.mark.parametrize(
    ("action", "expected"),
    [
        ([0.3, 0.1], [0.3, 0.1]),
        ([1.0, -1.0], [0.6, -0.5]),
        ([-1.0, 1.0], [-0.5, 0.5]),
        ([0.6, -0.5], [0.6, -0.5]),
        ([-0.7, 0.2], [-0.5, 0.2]),
        ([0.2, 7.0], [0.2, 0.5]),
    ],
)
def test_clip_action_cases(action, expected):
    np.testing.assert_array_equal(clip_action(action), expected)


@given(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6))
def test_clip_action_property(v, omega):
    got = clip_action([v, omega])
    assert -0.5 <= got[0] <= 0.6
    assert -0.5 <= got[1] <= 0.5
    if -0.5 <= v <= 0.6:
        assert got[0] == v
    if -0.5 <= omega <= 0.5:
        assert got[1] == omega
    # The clipped action is the nearest admissible one.
    assert got[0] == min(max(v, -0.5), 0.6)
    assert got[1] == min(max(omega, -0.5), 0.5)


def test_clip_action_broadcasts_and_custom_limits():
    actions = np.array([[[1.0, 1.0], [-1.0, -1.0]]] * 3)
    got = clip_action(actions)
    assert got.shape == (3, 2, 2)
    np.testing.assert_array_equal(got[0], [[0.6, 0.5], [-0.5, -0.5]])
    lim = InputLimits(v_min=0.0, v_max=1.0, omega_min=-2.0, omega_max=1.0)
    np.testing.assert_array_equal(clip_action([-1.0, -3.0], lim), [0.0, -2.0])
    np.testing.assert_array_equal(clip_action([2.0, 3.0], lim), [1.0, 1.0])


@pytest.mark.parametrize(
    "values",
    [
        (0.6, 0.6, -0.5, 0.5),
        (0.7, 0.6, -0.5, 0.5),
        (-0.5, 0.6, 0.5, -0.5),
        (-0.5, float("nan"), -0.5, 0.5),
        (-0.5, 0.6, -float("inf"), 0.5),
    ],
)
def test_invalid_limits_are_refused(values):
    with pytest.raises(ValueError, match="limits"):
        InputLimits(*values)


def test_wrap_float_is_wrap_angle_to_the_bit():
    rng = np.random.default_rng(5)
    edges = [
        -math.pi,
        math.pi,
        np.nextafter(-math.pi, -4.0),
        np.nextafter(math.pi, 0.0),
        0.0,
        -0.0,
        2.0 * math.pi,
        -2.0 * math.pi,
        1e-300,
        -1e300,
    ]
    angles = np.concatenate([rng.normal(0.0, 30.0, 20_000), edges])
    got = np.array([wrap_float(a) for a in angles.tolist()])
    np.testing.assert_array_equal(got, wrap_angle(angles))
