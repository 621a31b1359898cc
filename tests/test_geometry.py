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
from formation_env.model.geometry import (
    COINCIDENT_BAND,
    SIDE_BAND,
    reference_sine,
    sboc_offset_row,
    soft_half_chord,
)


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


def test_reference_sine():
    ci, ck = np.array([0.0, 0.0]), np.array([2.0, 0.0])
    half = math.sqrt(0.5)
    assert reference_sine(ci, ck, [1.0, 1.0]) == pytest.approx(half)  # 45 deg left
    assert reference_sine(ci, ck, [1.0, -1.0]) == pytest.approx(-half)  # right
    assert reference_sine(ck, ci, [1.0, 1.0]) == pytest.approx(-half)  # line reversed
    assert reference_sine(ci, ck, [0.0, 3.0]) == pytest.approx(1.0)  # square angle
    assert reference_sine(ci, ck, [5.0, 0.0]) == 0.0  # collinear beyond R_k
    assert reference_sine(ci, ck, [-1.0, 0.0]) == 0.0  # collinear behind R_i
    assert reference_sine(ci, ci, [1.0, 1.0]) == 0.0  # coincident leaders
    assert reference_sine(ci, ck, ci) == 0.0  # follower on a leader
    # Poses (extra heading column) broadcast.
    sine = reference_sine(
        np.zeros((3, 3)), [[1.0, 0.0, 0.5]] * 3, [[0, 1, 0], [0, -1, 0], [2, 0, 0]]
    )
    np.testing.assert_allclose(sine, [1.0, -1.0, 0.0], atol=1e-15)


def test_soft_half_chord():
    c = 0.5
    x = np.linspace(0.0, 1.0, 2001)
    g = soft_half_chord(x, c)
    np.testing.assert_array_equal(g[x >= c * c], np.sqrt(x[x >= c * c]))
    assert g[0] == 0.0
    # C1 at the corner: value and slope 1 / (2 c) of the root.
    below = soft_half_chord(c * c * (1 - 1e-7), c)
    assert below == pytest.approx(c, rel=1e-6)
    slope = (soft_half_chord(c * c, c) - below) / (c * c * 1e-7)
    assert slope == pytest.approx(1.0 / (2.0 * c), rel=1e-4)
    # Lipschitz: slope at most 3 / (2 c) everywhere, increasing.
    assert np.all(np.diff(g) / np.diff(x) <= 1.5 / c + 1e-9)
    assert np.all(np.diff(g) > 0.0)
    assert soft_half_chord(4.0, 0.0) == 2.0  # corner 0: the root


@st.composite
def triangles(draw):
    """R_i, R_k and a follower position off the line R_i R_k."""
    ci = np.array([draw(st.floats(-10, 10)), draw(st.floats(-10, 10))])
    d = draw(st.floats(0.2, 10.0))
    phi = draw(st.floats(-math.pi, math.pi))
    ck = ci + d * np.array([math.cos(phi), math.sin(phi)])
    r_i = draw(st.floats(0.1, 10.0))
    alpha = draw(st.floats(0.01, math.pi - 0.01)) * draw(st.sampled_from([1, -1]))
    p = ci + r_i * np.array([math.cos(phi + alpha), math.sin(phi + alpha)])
    return ci, ck, p


def mirror(p, ci, ck):
    """Reflection of p across the line through ci and ck."""
    u = (ck - ci) / np.linalg.norm(ck - ci)
    rel = p - ci
    along = np.dot(rel, u) * u
    return ci + 2.0 * along - rel


def offset_from_line(ci, ck, q):
    """Signed distance of q from the line ci -> ck (positive left)."""
    u = (np.asarray(ck) - ci) / np.linalg.norm(np.asarray(ck) - ci)
    return cross2(u, np.asarray(q) - ci)


@given(triangles(), st.floats(-10, 10), st.floats(-10, 10))
def test_ssoc_on_the_reference_configuration_is_the_reference_position(tri, gx, gy):
    """Leaders where the reference puts them, and the leader frame's
    prediction there (the follower's reference): the reference position."""
    ci, ck, p = tri
    r_i, r_k = np.linalg.norm(p - ci), np.linalg.norm(p - ck)
    # |sine| l_ij is the follower's distance from the line.
    sine = reference_sine(ci, ck, p)
    assert sine * r_i == pytest.approx(offset_from_line(ci, ck, p), abs=1e-9)
    got = ssoc_desired_position(ci, ck, r_i, r_k, p)
    np.testing.assert_allclose(got, p, atol=1e-7)
    q = mirror(p, ci, ck)
    np.testing.assert_allclose(ssoc_desired_position(ci, ck, r_i, r_k, q), q, atol=1e-7)
    # Any prediction on the same side, well off the line: the same point.
    d = np.linalg.norm(ck - ci)
    if abs(sine) * r_i >= SIDE_BAND * r_i and d >= COINCIDENT_BAND * r_i:
        guess = ci + (p - ci) * 3.0 + (ck - ci) * 0.5
        if abs(offset_from_line(ci, ck, guess)) >= SIDE_BAND * r_i:
            got = ssoc_desired_position(ci, ck, r_i, r_k, guess)
            np.testing.assert_allclose(got, p, atol=1e-7)
            assert np.linalg.norm(got - ck) == pytest.approx(r_k, abs=1e-9)


def test_ssoc_hand_cases():
    # 3-4-5 triangle: R_i at 0, R_k at (5, 0), follower at (3.2, +-2.4), on
    # the side of the prediction (here 3 m from the line, beyond the band).
    ci, ck = [0.0, 0.0], [5.0, 0.0]
    left = ssoc_desired_position(ci, ck, 4.0, 3.0, [3.0, 3.0])
    np.testing.assert_allclose(left, [3.2, 2.4], atol=1e-14)
    right = ssoc_desired_position(ci, ck, 4.0, 3.0, [0.0, -0.8])
    np.testing.assert_allclose(right, [3.2, -2.4], atol=1e-14)
    # The paper's collinear shapes: sequential R3 two behind R1, one behind R2.
    seq = ssoc_desired_position([0.0, 0.0], [-1.0, 0.0], 2.0, 1.0, [-2.0, 0.0])
    np.testing.assert_allclose(seq, [-2.0, 0.0], atol=1e-15)
    # R2 0.2 m too far behind: on the line, (1.44 + 4 - 1) / 2.4 = 1.85 from R1.
    seq = ssoc_desired_position([0.0, 0.0], [-1.2, 0.0], 2.0, 1.0, [-2.0, 0.0])
    np.testing.assert_allclose(seq, [-1.85, 0.0], atol=1e-15)
    # ... where the exact intersections are +-0.76 m off the line: the one on
    # the prediction's side once it is 0.4 m (SIDE_BAND l_ij) off.
    chord = math.sqrt(4.0 - 1.85**2)
    below = ssoc_desired_position([0.0, 0.0], [-1.2, 0.0], 2.0, 1.0, [-2.0, -0.4])
    np.testing.assert_allclose(below, [-1.85, -chord], atol=1e-14)
    # Within the band, worked by hand: the prediction 0.1 m above the line
    # (offset o = -0.1 from the line R1 -> R2, which points along -x), s = -0.25:
    # the offset o + s (chord - g(o^2)), g(0.01) = r (1.5 - r / 2) c for r =
    # o^2 / c^2 = 1/16, c = 0.4.
    g = (1 / 16) * (1.5 - 1 / 32) * 0.4
    offset = -0.1 - 0.25 * (chord - g)
    got = ssoc_desired_position([0.0, 0.0], [-1.2, 0.0], 2.0, 1.0, [-2.0, 0.1])
    np.testing.assert_allclose(got, [-1.85, -offset], atol=1e-14)  # left of -x: -y
    # Collateral: R1 at 0, R2 at (0, 1) (left), R3 at (0, -1) (right).
    col = ssoc_desired_position([0.0, 0.0], [0.0, 1.0], 1.0, 2.0, [0.0, -1.0])
    np.testing.assert_allclose(col, [0.0, -1.0], atol=1e-15)
    # A reference inside the band, worked by hand: R_i at 0, R_k at (2, 0),
    # l_ij = 1, l_kj = sqrt(5 - 4 cos a) for the reference at angle a with
    # sin a = 0.1, and the prediction there.
    a = math.asin(0.1)
    r_k = math.sqrt(5.0 - 4.0 * math.cos(a))
    p = [math.cos(a), 0.1]
    got = ssoc_desired_position([0.0, 0.0], [2.0, 0.0], 1.0, r_k, p)
    np.testing.assert_allclose(got, p, atol=1e-14)
    # Move R_k to (1.9, 0): foot (3.61 + 1 - r_k^2) / 3.8; the half chord
    # squared 1 - foot^2 is above the corner 0.2^2, so it is the root; the
    # offset 0.1 + 0.5 (root - g(0.01)), g(0.01) = 0.01 (1.5 - 0.125) / 0.2.
    foot = (3.61 + 1.0 - r_k**2) / 3.8
    root = math.sqrt(1.0 - foot**2)
    offset = 0.1 + 0.5 * (root - 0.01 * (1.5 - 0.5 * 0.01 / 0.04) / 0.2)
    got = ssoc_desired_position([0.0, 0.0], [1.9, 0.0], 1.0, r_k, p)
    np.testing.assert_allclose(got, [foot, offset], atol=1e-14)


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
        ([0.0, 0.0], [0.7, 0.0], 3.0, 1.0, [3.0, 0.0]),
        # Nested, R_i's circle strictly inside R_k's.
        ([0.0, 0.0], [0.7, 0.0], 1.0, 4.0, [-1.0, 0.0]),
        # Zero separation to R_i: R_i's position.
        ([2.0, -1.0], [5.0, 0.0], 0.0, 1.0, [2.0, -1.0]),
    ],
)
@pytest.mark.parametrize("guess", [[0.3, 5.0], [0.3, -5.0], [7.0, 0.0]])
def test_ssoc_degenerate_circles(ci, ck, r_i, r_k, expected, guess):
    # Prediction on the line or well off it: the half chord is 0 either way.
    if ci[0] == ck[0]:
        guess = guess[::-1]
    got = ssoc_desired_position(ci, ck, r_i, r_k, guess)
    np.testing.assert_allclose(got, expected, atol=1e-7)


@given(
    st.lists(st.floats(-10, 10), min_size=4, max_size=4),
    st.floats(0.0, 5.0),
    st.floats(0.0, 5.0),
    st.floats(-3.0, 3.0),
)
def test_ssoc_prediction_on_the_line_keeps_the_point_on_it(coords, r_i, r_k, t):
    """A collinear reference (the paper's shapes): its prediction is on the line."""
    ci, ck = np.array(coords[:2]), np.array(coords[2:])
    if np.linalg.norm(ck - ci) < max(COINCIDENT_BAND * r_i, 1e-3):
        return
    got = ssoc_desired_position(ci, ck, r_i, r_k, ci + t * (ck - ci))
    assert abs(offset_from_line(ci, ck, got)) <= 1e-9 * max(1.0, r_i)


def test_ssoc_near_tangency_moves_in_proportion():
    # Exact intersections move by sqrt(eps) near tangency; this one by O(eps).
    ci, ck = [0.0, 0.0], [3.0, 0.0]
    for eps in (1e-3, 1e-6, 1e-9, 1e-12, 0.0, -1e-12, -1e-9, -1e-6, -1e-3):
        got = ssoc_desired_position(ci, ck, 1.0, 2.0 - eps, [1.0, 1.0])
        assert np.linalg.norm(got - [1.0, 0.0]) <= 20.0 * abs(eps) + 1e-15


def test_ssoc_coincident_leaders_point_towards_the_prediction():
    got = ssoc_desired_position([1.0, 2.0], [1.0, 2.0], 1.5, 0.5, [1.0, 5.0])
    np.testing.assert_allclose(got, [1.0, 3.5], atol=1e-14)
    got = ssoc_desired_position([1.0, 2.0], [1.0, 2.0 + 1e-12], 1.5, 0.5, [4, 6])
    np.testing.assert_allclose(got, [1.0 + 0.9, 2.0 + 1.2], atol=1e-11)
    # Prediction on R_i itself: any point of the circle, but a finite one.
    got = ssoc_desired_position([1.0, 2.0], [1.0, 2.0], 1.5, 0.5, [1.0, 2.0])
    assert np.all(np.isfinite(got))
    assert np.linalg.norm(got - [1.0, 2.0]) == pytest.approx(1.5)
    # Halfway into the band: halfway between the prediction and the
    # intersection on its side (equal circles: the foot at d / 2, the half
    # chord sqrt(1 - d^2 / 4), here on the right).
    d = 0.5 * COINCIDENT_BAND
    got = ssoc_desired_position([0.0, 0.0], [d, 0.0], 1.0, 1.0, [0.0, -1.0])
    point = np.array([d / 2, -math.sqrt(1.0 - d * d / 4)])
    np.testing.assert_allclose(got, 0.5 * (point + [0.0, -1.0]), atol=1e-15)


def test_ssoc_broadcasts_and_ignores_heading_columns():
    ci = np.zeros((4, 3, 3))
    ck = np.broadcast_to([5.0, 0.0, 1.0], (4, 3, 3))
    guess = np.broadcast_to([3.0, 3.0, 0.0], (4, 3, 3))
    got = ssoc_desired_position(ci, ck, np.full((4, 3), 4.0), 3.0, guess)
    assert got.shape == (4, 3, 2)
    np.testing.assert_allclose(got, np.broadcast_to([3.2, 2.4], (4, 3, 2)))


SCALES = [1e-150, 1e-100, 1e-12, 1e-6, 1e-3, 1.0, 1e3, 1e6, 1e12, 1e100, 1e150]
unit = st.floats(-1.0, 1.0)


@st.composite
def ssoc_inputs(draw):
    """Any inputs, degenerate ones on purpose, at any scale."""
    scale = draw(st.sampled_from(SCALES))
    ci = np.array([draw(unit), draw(unit)]) * scale
    kind = draw(
        st.sampled_from(["random", "coincident", "near", "band", "tangent", "collin"])
    )
    ck = np.array([draw(unit), draw(unit)]) * scale
    r_i = draw(st.floats(0.0, 2.0)) * scale
    r_k = draw(st.floats(0.0, 2.0)) * scale
    if kind == "coincident":
        ck = ci.copy()
    elif kind == "near":
        ck = ci + np.array([draw(unit), draw(unit)]) * scale * 1e-10
    elif kind == "band":  # leaders about COINCIDENT_BAND l_ij apart
        phi = draw(st.floats(-math.pi, math.pi))
        gap = COINCIDENT_BAND * r_i * draw(st.floats(0.0, 2.0))
        ck = ci + gap * np.array([math.cos(phi), math.sin(phi)])
    d = float(np.linalg.norm(ck - ci))
    if kind == "tangent":
        r_k = draw(st.sampled_from([d - r_i, r_i - d, r_i + d]))
        r_k = abs(r_k)
    guess = np.array([draw(unit), draw(unit)]) * scale
    if kind == "collin":
        guess = ci + draw(unit) * (ck - ci)
    return scale, ci, ck, r_i, r_k, guess


@settings(max_examples=400)
@given(ssoc_inputs())
def test_ssoc_is_finite_and_near_the_circle_about_r_i(inputs):
    scale, ci, ck, r_i, r_k, guess = inputs
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        got = ssoc_desired_position(ci, ck, r_i, r_k, guess)
    assert np.all(np.isfinite(got))
    radius = np.hypot(*(got - ci))
    # |foot| <= l_ij and |offset| <= (1 + SIDE_BAND) l_ij (the prediction's
    # offset, under SIDE_BAND l_ij, plus the half chord), or the prediction's
    # point of the circle.
    tol = 1e-12 * scale
    assert radius <= math.hypot(1.0, 1.0 + SIDE_BAND) * r_i * (1 + 1e-12) + tol


# The slope bound, from the pieces (m = |dp_i| + |dp_k|, d >= COINCIDENT_BAND
# l_ij = b l_ij outside the coincident blend): the axis turns by m / d, which
# moves the point by (|foot| + |offset|) m / d <= (2 + b) m / b; the foot
# moves by at most (1/2 + (1 + l_kj / l_ij) / (2 b)) m where it is not
# clipped; the offset by 3 / (2 TANGENT_BAND l_ij) * 2 l_ij = 3 / TANGENT_BAND
# times the foot's motion, and by (1 + 1 / SIDE_BAND + 3) times the
# prediction's offset's; the blend's weight by m / (b l_ij) times a gap of at
# most 3 l_ij. With l_kj <= 2 l_ij + d (else the foot is clipped) this is a
# few hundred at most. Measured: ~90 at worst (near-coincident leaders on
# tangent circles), under 10 along episodes (tests/test_continuity.py).
LIPSCHITZ = 400.0


@st.composite
def moving_leaders(draw):
    """An SSOC configuration, the env's prediction, and a small motion."""
    r_i = draw(st.floats(0.2, 3.0))
    kind = draw(st.sampled_from(["random", "band", "tangent", "collinear"]))
    ci = np.array([draw(st.floats(-5, 5)), draw(st.floats(-5, 5))])
    phi = draw(st.floats(-math.pi, math.pi))
    if kind == "band":
        d = COINCIDENT_BAND * r_i * draw(st.floats(0.01, 1.5))
    else:
        d = draw(st.floats(0.05, 6.0))
    ck = ci + d * np.array([math.cos(phi), math.sin(phi)])
    r_k = draw(st.floats(0.0, 6.0))
    if kind == "tangent":
        r_k = abs(draw(st.sampled_from([d - r_i, r_i - d, r_i + d]))) + draw(
            st.floats(-1e-6, 1e-6)
        )
        r_k = max(r_k, 0.0)
    # The prediction's direction from R_i; near the line for "collinear".
    heading = draw(st.floats(-math.pi, math.pi))
    if kind == "collinear":
        heading = (
            phi + draw(st.sampled_from([0.0, math.pi])) + draw(st.floats(-0.3, 0.3))
        )
    move = np.array([draw(unit) for _ in range(5)]) * 1e-7
    return ci, ck, r_i, r_k, heading, move


def _moved_point(case, moved: bool):
    ci, ck, r_i, r_k, heading, move = case
    if moved:
        ci, ck, heading = ci + move[:2], ck + move[2:4], heading + move[4]
    guess = ci + r_i * np.array([math.cos(heading), math.sin(heading)])
    return ssoc_desired_position(ci, ck, r_i, r_k, guess)


@settings(max_examples=500)
@given(moving_leaders())
def test_ssoc_moves_by_at_most_a_multiple_of_the_leaders_motion(case):
    """No jumps: the point is Lipschitz in the leaders' poses."""
    r_i, move = case[2], case[5]
    motion = np.linalg.norm(move[:2]) + np.linalg.norm(move[2:4]) + r_i * abs(move[4])
    jump = np.linalg.norm(_moved_point(case, True) - _moved_point(case, False))
    assert jump <= LIPSCHITZ * motion + 1e-12


def test_the_old_rule_jumped_where_this_one_does_not():
    """A collinear reference (``sequential``) with R2 a little too far: the
    old rule took the intersection nearer the prediction, which jumped 1.5 m
    as the prediction crossed the line; this one crosses with it."""
    ci, ck = np.array([0.0, 0.0]), np.array([-1.2, 0.0])
    above = ssoc_desired_position(ci, ck, 2.0, 1.0, [-2.0, 1e-9])
    below = ssoc_desired_position(ci, ck, 2.0, 1.0, [-2.0, -1e-9])
    assert np.linalg.norm(above - below) < 1e-8
    ys = np.linspace(-1.0, 1.0, 2001)  # the prediction sweeping across
    points = np.array([ssoc_desired_position(ci, ck, 2.0, 1.0, [-2.0, y]) for y in ys])
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert steps.max() <= 5.0 * (ys[1] - ys[0])
    # ... and at either end the exact intersection on its side.
    chord = math.sqrt(4.0 - 1.85**2)
    np.testing.assert_allclose(points[[0, -1]], [[-1.85, -chord], [-1.85, chord]])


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
    for guess in (p, mirror(p, ci, ck), ci - r_i * u, ci + 3.0 * r_i * u):
        got = ssoc_desired_position(ci, ck, r_i, r_k, guess)
        assert np.all(np.isfinite(got))
        assert np.hypot(*(got - ci)) <= r_i + 1e-9
        # Within about r * tilt of the follower (its own prediction: on it).
        assert np.hypot(*(got - p)) <= 2.0 * r * tilt + 1e-6


def test_ssoc_with_a_subnormal_separation_does_not_overflow():
    # Found by hypothesis under the emulated CPU's kernels: offside / width
    # overflowed for l_ij = 2.2e-319 (width = SIDE_BAND l_ij, subnormal).
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        got = ssoc_desired_position(
            np.array([0.0, 0.0]),
            np.array([0.0, 1e-6]),
            2.22507e-319,
            0.0,
            np.array([1e-6, 0.0]),
        )
    assert np.all(np.isfinite(got))


@given(coords, coords, angles, st.floats(0.0, 5.0), angles)
def test_the_sboc_offset_turned_by_the_leader_is_eq_4(x, y, theta, separation, bearing):
    # the step's form of (4): l (cos psi, sin psi) turned by theta_i, plus p_i
    along, across = sboc_offset_row(separation, bearing)
    assert math.hypot(along, across) == pytest.approx(separation, abs=1e-15)
    turned = (
        x + (math.cos(theta) * along - math.sin(theta) * across),
        y + (math.sin(theta) * along + math.cos(theta) * across),
    )
    expected = sboc_desired_pose([x, y, theta], separation, bearing, 0.0)
    np.testing.assert_allclose(turned, expected[:2], rtol=0, atol=1e-13)
