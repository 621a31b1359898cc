"""SBOC (4), SSOC circle intersections and the formation parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_env import (
    formation_parameters,
    sboc_desired_pose,
    ssoc_desired_position,
)
from formation_env.geometry import reference_side


def angle_diff(a, b):
    return float(np.remainder(np.asarray(a) - b + np.pi, 2.0 * np.pi) - np.pi)


coords = st.floats(-100.0, 100.0)
angles = st.floats(-10.0, 10.0)
poses = st.tuples(coords, coords, angles)

# ------------------------------------------------------------------ SBOC (4)


def test_formation_parameters_hand_cases():
    # Paper shapes in R1's body frame (x forward, y left).
    sep, psi, beta = formation_parameters([0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    assert (float(sep), float(psi), float(beta)) == pytest.approx((1.0, math.pi / 2, 0))
    sep, psi, _ = formation_parameters([0.0, 0.0, 0.0], [0.0, -1.0, 0.0])
    assert (float(sep), float(psi)) == pytest.approx((1.0, -math.pi / 2))
    sep, psi, _ = formation_parameters([0.0, 0.0, 0.0], [-2.0, 0.0, 0.0])
    assert float(sep) == pytest.approx(2.0)
    assert abs(angle_diff(psi, math.pi)) < 1e-15
    # Leader heading +y at (1, 1), follower 1 m to its west is on its left;
    # beta = theta_i - theta_j.
    sep, psi, beta = formation_parameters([1.0, 1.0, math.pi / 2], [0.0, 1.0, 0.2])
    assert float(sep) == pytest.approx(1.0)
    assert float(psi) == pytest.approx(math.pi / 2)
    assert float(beta) == pytest.approx(math.pi / 2 - 0.2)


def test_sboc_hand_case():
    # p_d = p_i + l (cos(theta_i + psi), sin(theta_i + psi)), theta_d = theta_i - beta
    got = sboc_desired_pose([1.0, 1.0, math.pi / 2], 2.0, math.pi / 2, 0.3)
    np.testing.assert_allclose(got, [-1.0, 1.0, math.pi / 2 - 0.3], atol=1e-15)
    got = sboc_desired_pose([0.0, 0.0, 0.0], 1.0, 0.0, 0.0)
    np.testing.assert_allclose(got, [1.0, 0.0, 0.0], atol=1e-15)
    got = sboc_desired_pose([0.0, 0.0, 3.0], 0.0, 1.0, -1.0)
    np.testing.assert_allclose(got, [0.0, 0.0, 4.0 - 2.0 * math.pi], atol=1e-15)


@given(poses, poses)
def test_parameters_then_sboc_give_the_follower_back(leader, follower):
    sep, psi, beta = formation_parameters(leader, follower)
    assert sep >= 0
    assert -math.pi <= beta < math.pi
    got = sboc_desired_pose(leader, sep, psi, beta)
    np.testing.assert_allclose(got[:2], follower[:2], atol=1e-11)
    assert abs(angle_diff(got[2], follower[2])) < 1e-12


@given(poses, st.floats(1e-3, 50.0), angles, angles)
def test_sboc_then_parameters_give_the_parameters_back(leader, sep, psi, beta):
    follower = sboc_desired_pose(leader, sep, psi, beta)
    sep2, psi2, beta2 = formation_parameters(leader, follower)
    assert float(sep2) == pytest.approx(sep, rel=1e-9, abs=1e-11)
    assert abs(angle_diff(psi2, psi)) < 1e-8
    assert abs(angle_diff(beta2, beta)) < 1e-12


@given(poses, poses, angles, coords, coords)
def test_parameters_are_invariant_under_rigid_motion(leader, follower, phi, tx, ty):
    def move(p):
        c, s = math.cos(phi), math.sin(phi)
        return (c * p[0] - s * p[1] + tx, s * p[0] + c * p[1] + ty, p[2] + phi)

    before = formation_parameters(leader, follower)
    after = formation_parameters(move(leader), move(follower))
    assert float(after[0]) == pytest.approx(float(before[0]), abs=1e-10)
    if before[0] > 1e-6:
        assert abs(angle_diff(after[1], before[1])) < 1e-6
    assert abs(angle_diff(after[2], before[2])) < 1e-10


def test_sboc_and_parameters_broadcast():
    rng = np.random.default_rng(0)
    leaders = rng.uniform(-3, 3, size=(2, 4, 3))
    followers = rng.uniform(-3, 3, size=(2, 4, 3))
    sep, psi, beta = formation_parameters(leaders, followers)
    assert sep.shape == psi.shape == beta.shape == (2, 4)
    got = sboc_desired_pose(leaders, sep, psi, beta)
    assert got.shape == (2, 4, 3)
    np.testing.assert_allclose(got[..., :2], followers[..., :2], atol=1e-12)
    one = sboc_desired_pose(leaders[0, 0], np.array([1.0, 2.0]), 0.0, 0.0)
    assert one.shape == (2, 3)


# ------------------------------------------------------------------ SSOC


def cross2(a, b):
    return a[0] * b[1] - a[1] * b[0]


def test_reference_side():
    ci, ck = np.array([0.0, 0.0]), np.array([2.0, 0.0])
    assert reference_side(ci, ck, [1.0, 1.0]) == 1.0  # left of R_i -> R_k
    assert reference_side(ci, ck, [1.0, -1.0]) == -1.0  # right
    assert reference_side(ck, ci, [1.0, 1.0]) == -1.0  # the line reversed
    assert reference_side(ci, ck, [5.0, 0.0]) == 0.0  # collinear beyond R_k
    assert reference_side(ci, ck, [-1.0, 0.0]) == 0.0  # collinear behind R_i
    assert reference_side(ci, ci, [1.0, 1.0]) == 0.0  # coincident leaders
    assert reference_side(ci, ck, ci) == 0.0  # follower on a leader
    # Poses (extra heading column) broadcast.
    side = reference_side(
        np.zeros((3, 3)), [[1.0, 0.0, 0.5]] * 3, [[0, 1, 0], [0, -1, 0], [2, 0, 0]]
    )
    np.testing.assert_array_equal(side, [1.0, -1.0, 0.0])


@st.composite
def triangles(draw):
    """R_i, R_k and a follower position well off the line R_i R_k."""
    ci = np.array([draw(st.floats(-10, 10)), draw(st.floats(-10, 10))])
    d = draw(st.floats(0.2, 10.0))
    phi = draw(st.floats(-math.pi, math.pi))
    ck = ci + d * np.array([math.cos(phi), math.sin(phi)])
    r_i = draw(st.floats(0.1, 10.0))
    alpha = draw(st.floats(0.15, math.pi - 0.15)) * draw(st.sampled_from([1, -1]))
    p = ci + r_i * np.array([math.cos(phi + alpha), math.sin(phi + alpha)])
    return ci, ck, p


def mirror(p, ci, ck):
    """Reflection of p across the line through ci and ck."""
    u = (ck - ci) / np.linalg.norm(ck - ci)
    rel = p - ci
    along = np.dot(rel, u) * u
    return ci + 2.0 * along - rel


@given(triangles(), st.floats(-10, 10), st.floats(-10, 10))
def test_ssoc_exact_intersection_and_side(tri, gx, gy):
    ci, ck, p = tri
    r_i, r_k = np.linalg.norm(p - ci), np.linalg.norm(p - ck)
    side = math.copysign(1.0, cross2(ck - ci, p - ci))
    assert reference_side(ci, ck, p) == side
    guess = np.array([gx, gy])  # the side decides, not the prediction
    got = ssoc_desired_position(ci, ck, r_i, r_k, side, guess)
    assert np.linalg.norm(got - ci) == pytest.approx(r_i, abs=1e-9)
    assert np.linalg.norm(got - ck) == pytest.approx(r_k, abs=1e-9)
    np.testing.assert_allclose(got, p, atol=1e-8)
    assert reference_side(ci, ck, got) == side
    other = ssoc_desired_position(ci, ck, r_i, r_k, -side, guess)
    np.testing.assert_allclose(other, mirror(p, ci, ck), atol=1e-8)
    assert reference_side(ci, ck, other) == -side


@given(triangles(), st.floats(0.0, 0.45), st.floats(-math.pi, math.pi))
def test_ssoc_side_zero_takes_the_intersection_nearer_the_prediction(tri, f, a):
    ci, ck, p = tri
    r_i, r_k = np.linalg.norm(p - ci), np.linalg.norm(p - ck)
    q = mirror(p, ci, ck)
    gap = np.linalg.norm(p - q)
    noise = f * gap * np.array([math.cos(a), math.sin(a)])
    near_p = ssoc_desired_position(ci, ck, r_i, r_k, 0.0, p + noise)
    np.testing.assert_allclose(near_p, p, atol=1e-8)
    near_q = ssoc_desired_position(ci, ck, r_i, r_k, 0.0, q + noise)
    np.testing.assert_allclose(near_q, q, atol=1e-8)


def test_ssoc_hand_cases():
    # 3-4-5 triangle: R_i at 0, R_k at (5, 0), follower at (3.2, +-2.4).
    ci, ck = [0.0, 0.0], [5.0, 0.0]
    left = ssoc_desired_position(ci, ck, 4.0, 3.0, 1.0, [0.0, 0.0])
    np.testing.assert_allclose(left, [3.2, 2.4], atol=1e-14)
    right = ssoc_desired_position(ci, ck, 4.0, 3.0, -1.0, [0.0, 0.0])
    np.testing.assert_allclose(right, [3.2, -2.4], atol=1e-14)
    # The paper's collinear shapes: sequential R3 two behind R1, one behind R2.
    seq = ssoc_desired_position([0.0, 0.0], [-1.0, 0.0], 2.0, 1.0, 0.0, [-2.1, 0.3])
    np.testing.assert_allclose(seq, [-2.0, 0.0], atol=1e-7)
    # Collateral: R1 at 0, R2 at (0, 1) (left), R3 at (0, -1) (right).
    col = ssoc_desired_position([0.0, 0.0], [0.0, 1.0], 1.0, 2.0, 0.0, [0.1, -0.9])
    np.testing.assert_allclose(col, [0.0, -1.0], atol=1e-7)


@pytest.mark.parametrize(
    ("ci", "ck", "r_i", "r_k", "expected"),
    [
        # Externally tangent circles: the touching point.
        ([0.0, 0.0], [3.0, 0.0], 1.0, 2.0, [1.0, 0.0]),
        # Internally tangent, R_k's circle inside R_i's.
        ([0.0, 0.0], [1.0, 0.0], 3.0, 2.0, [3.0, 0.0]),
        # Internally tangent, R_i's circle inside R_k's.
        ([0.0, 0.0], [1.0, 0.0], 1.0, 2.0, [-1.0, 0.0]),
        # Disjoint: the point of R_i's circle nearest R_k's circle.
        ([0.0, 0.0], [5.0, 0.0], 1.0, 1.0, [1.0, 0.0]),
        ([1.0, 1.0], [1.0, 11.0], 2.0, 3.0, [1.0, 3.0]),
        # Nested, R_k's circle strictly inside R_i's.
        ([0.0, 0.0], [0.5, 0.0], 3.0, 1.0, [3.0, 0.0]),
        # Nested, R_i's circle strictly inside R_k's.
        ([0.0, 0.0], [0.5, 0.0], 1.0, 4.0, [-1.0, 0.0]),
        # Zero separation to R_i: R_i's position.
        ([2.0, -1.0], [5.0, 0.0], 0.0, 1.0, [2.0, -1.0]),
    ],
)
@pytest.mark.parametrize("side", [1.0, -1.0, 0.0])
def test_ssoc_degenerate_circles(ci, ck, r_i, r_k, expected, side):
    got = ssoc_desired_position(ci, ck, r_i, r_k, side, [0.3, 0.7])
    np.testing.assert_allclose(got, expected, atol=1e-7)


def test_ssoc_near_tangency_is_continuous():
    ci, ck = [0.0, 0.0], [3.0, 0.0]
    for eps in (1e-6, 1e-9, 1e-12, 0.0, -1e-12, -1e-9, -1e-6):
        got = ssoc_desired_position(ci, ck, 1.0, 2.0 - eps, 1.0, [0.0, 0.0])
        assert np.linalg.norm(got - [1.0, 0.0]) < 5e-3
        assert np.linalg.norm(got) == pytest.approx(1.0, abs=1e-12)


def test_ssoc_coincident_leaders_point_towards_the_prediction():
    got = ssoc_desired_position([1.0, 2.0], [1.0, 2.0], 1.5, 0.5, 1.0, [1.0, 5.0])
    np.testing.assert_allclose(got, [1.0, 3.5], atol=1e-14)
    got = ssoc_desired_position([1.0, 2.0], [1.0, 2.0 + 1e-12], 1.5, 0.5, 0.0, [4, 6])
    np.testing.assert_allclose(got, [1.0 + 0.9, 2.0 + 1.2], atol=1e-12)
    # Prediction on R_i itself: any point of the circle, but a finite one.
    got = ssoc_desired_position([1.0, 2.0], [1.0, 2.0], 1.5, 0.5, 0.0, [1.0, 2.0])
    assert np.all(np.isfinite(got))
    assert np.linalg.norm(got - [1.0, 2.0]) == pytest.approx(1.5)


def test_ssoc_broadcasts_and_ignores_heading_columns():
    ci = np.zeros((4, 3, 3))
    ck = np.broadcast_to([5.0, 0.0, 1.0], (4, 3, 3))
    got = ssoc_desired_position(ci, ck, np.full((4, 3), 4.0), 3.0, 1.0, ci)
    assert got.shape == (4, 3, 2)
    np.testing.assert_allclose(got, np.broadcast_to([3.2, 2.4], (4, 3, 2)))


SCALES = [1e-150, 1e-100, 1e-12, 1e-6, 1e-3, 1.0, 1e3, 1e6, 1e12, 1e100, 1e150]
unit = st.floats(-1.0, 1.0)


@st.composite
def ssoc_inputs(draw):
    """Any inputs, degenerate ones on purpose, at any scale."""
    scale = draw(st.sampled_from(SCALES))
    ci = np.array([draw(unit), draw(unit)]) * scale
    kind = draw(st.sampled_from(["random", "coincident", "near", "tangent", "collin"]))
    ck = np.array([draw(unit), draw(unit)]) * scale
    if kind == "coincident":
        ck = ci.copy()
    elif kind == "near":
        ck = ci + np.array([draw(unit), draw(unit)]) * scale * 1e-10
    r_i = draw(st.floats(0.0, 2.0)) * scale
    r_k = draw(st.floats(0.0, 2.0)) * scale
    d = float(np.linalg.norm(ck - ci))
    if kind == "tangent":
        r_k = draw(st.sampled_from([d - r_i, r_i - d, r_i + d]))
        r_k = abs(r_k)
    guess = np.array([draw(unit), draw(unit)]) * scale
    if kind == "collin":
        guess = ci + draw(unit) * (ck - ci)
    side = draw(st.sampled_from([-1.0, 0.0, 1.0]))
    return scale, ci, ck, r_i, r_k, side, guess


@settings(max_examples=400)
@given(ssoc_inputs())
def test_ssoc_is_finite_and_on_the_circle_about_r_i(inputs):
    scale, ci, ck, r_i, r_k, side, guess = inputs
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        got = ssoc_desired_position(ci, ck, r_i, r_k, side, guess)
    assert np.all(np.isfinite(got))
    tol = 1e-12 * scale
    radius = np.hypot(*(got - ci))
    assert radius <= r_i + tol
    # Always a point of the circle about R_i ...
    assert radius == pytest.approx(r_i, abs=tol)
    d = np.hypot(*(ck - ci))
    if d >= 1e-9:
        # ... and, of those, the one nearest the circle about R_k (0 where
        # they meet): |R_k q| - l_kj over q on the circle spans [|d - l_ij|, d + l_ij].
        gap = max(abs(d - r_i) - r_k, r_k - (d + r_i), 0.0)
        assert abs(np.hypot(*(got - ck)) - r_k) == pytest.approx(gap, abs=1e-6 * scale)


@given(
    st.floats(-100.0, 100.0),
    st.floats(-100.0, 100.0),
    st.floats(1e-6, 1e-3),
    st.floats(-math.pi, math.pi),
    st.floats(0.1, 3.0),
)
def test_ssoc_near_collinear_reference_stays_bounded(x, y, tilt, phi, r):
    """A follower almost on the line R_i R_k (the paper's shapes, perturbed)."""
    ci = np.array([x, y])
    u = np.array([math.cos(phi), math.sin(phi)])
    ck = ci - 1.0 * u  # R_k one behind R_i, follower r behind R_i, slightly off
    p = ci - r * np.array([math.cos(phi + tilt), math.sin(phi + tilt)])
    r_i, r_k = np.hypot(*(p - ci)), np.hypot(*(p - ck))
    for side in (-1.0, 0.0, 1.0):
        got = ssoc_desired_position(ci, ck, r_i, r_k, side, p)
        assert np.all(np.isfinite(got))
        assert np.hypot(*(got - ci)) <= r_i + 1e-9
        # Both intersections are within about r * tilt of the follower.
        assert np.hypot(*(got - p)) <= 2.0 * r * tilt + 1e-6
