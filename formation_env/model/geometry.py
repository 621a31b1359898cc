"""Leader-follower formation geometry: SBOC (4), SSOC, formation parameters.

Positions are ``(..., 2)``, poses ``(..., 3)``; all functions broadcast.
Conventions (``docs/env.md``'s, after the paper's section 2): the bearing
``psi_ij`` is measured in the leader's body frame, and ``beta_ij = theta_i -
theta_j``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ..compiled import compiled
from .unicycle import FloatArray, wrap_angle

COINCIDENT_TOLERANCE = 1e-9
"""Leader separations below this (m) count as coincident in SSOC."""

SIDE_BAND = 0.2
"""Fraction of ``l_ij``: an SSOC prediction closer than this to the line
``R_i -> R_k`` blends the point across the line (``ssoc_desired_position``)."""

TANGENT_BAND = SIDE_BAND
"""Half chords below this fraction of ``l_ij`` are softened (``soft_half_chord``);
at most ``SIDE_BAND``, so no reference configuration is softened."""

COINCIDENT_BAND = 0.2
"""Leaders closer than this fraction of ``l_ij`` blend the SSOC point into the
prediction's (``ssoc_desired_position``)."""


def formation_parameters(
    leader: ArrayLike,
    follower: ArrayLike,
    *,
    out: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Separation, bearing and orientation deviation of a leader-follower pair.

    With ``d = R(theta_i)^T (p_j - p_i)``: ``l_ij = |d|``,
    ``psi_ij = atan2(d_y, d_x)`` and ``beta_ij = wrap(theta_i - theta_j)``:
    the parameters that eq. (4) turns back into a pose.

    Args:
        leader: ``(..., 3)`` poses of ``R_i``.
        follower: ``(..., 3)`` poses of ``R_j``.
        out: Optional float64 array ``(..., 3)`` to hold ``l, psi, beta``.

    Returns:
        ``(l, psi, beta)``, each of shape ``(...)`` (views of ``out`` if given).
    """
    leader = np.asarray(leader, dtype=np.float64)
    diff = np.subtract(follower, leader, dtype=np.float64)
    cos_t, sin_t = np.cos(leader[..., 2]), np.sin(leader[..., 2])
    if out is None:
        out = np.empty(diff.shape)
    dx, dy = diff[..., 0], diff[..., 1]
    fwd = np.multiply(cos_t, dx)
    fwd += np.multiply(sin_t, dy)
    left = np.multiply(cos_t, dy)
    left -= np.multiply(sin_t, dx)
    separation, bearing, deviation = out[..., 0], out[..., 1], out[..., 2]
    np.hypot(fwd, left, out=separation)
    np.arctan2(left, fwd, out=bearing)
    np.negative(diff[..., 2], out=deviation)
    wrap_angle(deviation, out=deviation)
    return separation, bearing, deviation


def sboc_desired_pose(
    leader: ArrayLike,
    separation: ArrayLike,
    bearing: ArrayLike,
    deviation: ArrayLike,
    *,
    out: FloatArray | None = None,
) -> FloatArray:
    """Desired pose of an SBOC follower, eq. (4).

    ``p_d = p_i + l (cos(theta_i + psi), sin(theta_i + psi))`` and
    ``theta_d = theta_i - beta`` (eq. (4)'s ``+beta`` read with the paper's
    definition ``beta = theta_i - theta_j``).

    Args:
        leader: ``(..., 3)`` actual poses of the leader ``R_i``.
        separation: ``(...)`` desired separations ``l_ij``.
        bearing: ``(...)`` desired bearings ``psi_ij`` (leader body frame).
        deviation: ``(...)`` desired orientation deviations ``beta_ij``.
        out: Optional float64 array of the broadcast shape ``(..., 3)``.

    Returns:
        ``(..., 3)`` desired poses of ``R_j``.
    """
    leader = np.asarray(leader, dtype=np.float64)
    direction = leader[..., 2] + bearing
    if out is None:
        out = np.empty(np.broadcast(direction, separation, deviation).shape + (3,))
    np.add(leader[..., 0], np.multiply(separation, np.cos(direction)), out=out[..., 0])
    np.add(leader[..., 1], np.multiply(separation, np.sin(direction)), out=out[..., 1])
    heading = out[..., 2]
    np.subtract(leader[..., 2], deviation, out=heading)
    wrap_angle(heading, out=heading)
    return out


def reference_sine(
    leader_i: ArrayLike, leader_k: ArrayLike, follower: ArrayLike
) -> FloatArray:
    """Signed sine of the angle at ``R_i`` from ``R_i -> R_k`` to ``R_i -> R_j``.

    Positive where ``R_j`` stands left of the line ``R_i -> R_k``, negative
    right, 0 where the three points are collinear or two of them coincide.
    On the references it is the side of an SSOC follower (the side row of the
    reference table); ``|sine| * l_ij`` is ``R_j``'s distance from the line.
    """
    pi = np.asarray(leader_i, dtype=np.float64)[..., :2]
    to_k = np.asarray(leader_k, dtype=np.float64)[..., :2] - pi
    to_j = np.asarray(follower, dtype=np.float64)[..., :2] - pi
    kx, ky, jx, jy = to_k[..., 0], to_k[..., 1], to_j[..., 0], to_j[..., 1]
    cross = kx * jy - ky * jx
    scale = np.sqrt(kx * kx + ky * ky) * np.sqrt(jx * jx + jy * jy)
    return np.where(scale > 0.0, cross / np.where(scale > 0.0, scale, 1.0), 0.0)


def soft_half_chord(square: ArrayLike, corner: ArrayLike) -> FloatArray:
    """``sqrt(square)``, made Lipschitz below ``square = corner^2``.

    The half chord of two circles is ``sqrt(l_ij^2 - a^2)`` (``a`` the
    chord's foot), whose slope is infinite where the circles touch. Below
    ``corner^2`` it is replaced by the quadratic ``3 x / (2 c) - x^2 / (2
    c^3)``: 0 at 0, and equal to the root with its slope at ``c^2`` (C1), so
    the slope is at most ``3 / (2 c)``. ``corner = 0`` gives the root.

    Args:
        square: ``(...)`` values ``x >= 0``.
        corner: ``(...)`` ``c >= 0``.
    """
    x = np.asarray(square, dtype=np.float64)
    c = np.asarray(corner, dtype=np.float64)
    safe = np.where(c > 0.0, c, 1.0)
    ratio = np.minimum(x, c * c) / safe / safe  # x / c^2 where it is used
    quadratic = ratio * (1.5 - 0.5 * ratio) * c
    return np.where(x >= c * c, np.sqrt(x), quadratic)


def ssoc_desired_position(
    leader_i: ArrayLike,
    leader_k: ArrayLike,
    separation_ij: ArrayLike,
    separation_kj: ArrayLike,
    prediction: ArrayLike,
) -> FloatArray:
    """Desired position of an SSOC follower: the circles' intersection, made continuous.

    With ``d = |p_k - p_i|`` and ``u`` the unit vector ``R_i -> R_k``, the
    point is ``p_i + a u + h u_perp`` (``u_perp`` is ``u`` turned left):

    - the chord's foot ``a = (d^2 + l_ij^2 - l_kj^2) / (2 d)``, clipped to
      ``[-l_ij, l_ij]`` (where the circles do not meet, the point of the
      circle about ``R_i`` nearest the other circle);
    - the half chord ``w = soft_half_chord(l_ij^2 - a^2, TANGENT_BAND l_ij)``
      (the exact ``sqrt`` unless the circles nearly touch);
    - the side, that of ``prediction`` (the leader frame's ``p_i + R(theta_i)
      d_ij``): with ``o`` its signed offset from the line and ``s = clip(o /
      (SIDE_BAND l_ij), -1, 1)``, ``h = s w`` where ``|s| = 1`` (the exact
      intersection nearer the prediction), and ``h = o + s (w - w_o)``
      inside the band, ``w_o = soft_half_chord(o^2, ...)``. The two agree at
      ``|s| = 1``; as the prediction crosses the line the point crosses with
      it (no jump from one intersection to the other); on the reference's
      own configuration (where the prediction is the reference position) it
      is the reference position, collinear shapes included.
    - Leaders closer than ``COINCIDENT_BAND l_ij`` blend linearly in ``d``
      into the point of the circle about ``R_i`` towards ``prediction``
      (where they coincide, the line ``R_i -> R_k`` is undefined).

    Every piece is Lipschitz in the leaders' poses, so the point moves by at
    most a bounded multiple of the leaders' motion: it never jumps. The
    result is finite for all finite input of magnitude below about 1e150
    (beyond, the squares overflow).

    Args:
        leader_i: ``(..., 2+)`` positions of ``R_i`` (extra columns ignored).
        leader_k: ``(..., 2+)`` positions of ``R_k``.
        separation_ij: ``(...)`` desired ``l_ij >= 0``.
        separation_kj: ``(...)`` desired ``l_kj >= 0``.
        prediction: ``(..., 2+)`` the leader frame's guess of ``R_j``'s
            position, ``p_i + R(theta_i) d_ij`` (the SBOC point (4)).

    Returns:
        ``(..., 2)`` desired positions.
    """
    ci = np.asarray(leader_i, dtype=np.float64)
    ck = np.asarray(leader_k, dtype=np.float64)
    guess = np.asarray(prediction, dtype=np.float64)
    r_i = np.asarray(separation_ij, dtype=np.float64)
    r_k = np.asarray(separation_kj, dtype=np.float64)
    cix, ciy = ci[..., 0], ci[..., 1]

    # The axis R_i -> R_k, its length d and unit vector u (x, y components).
    ux = ck[..., 0] - cix
    uy = ck[..., 1] - ciy
    dist = np.hypot(ux, uy)
    coincident = dist < COINCIDENT_TOLERANCE
    safe = np.where(coincident, 1.0, dist)  # d, or 1 where the leaders coincide
    ux /= safe
    uy /= safe
    # The chord's foot: (d^2 + l_ij^2 - l_kj^2) / (2 d) from R_i along u, kept
    # on the circle about R_i; and the half chord across it.
    along = r_i - r_k
    along *= r_i + r_k
    along /= safe
    along += safe
    along *= 0.5
    along = np.maximum(np.minimum(along, r_i), -r_i)
    square = np.square(along)
    square = np.subtract(np.square(r_i), square)
    square = np.maximum(square, 0.0)
    corner = TANGENT_BAND * r_i
    chord = soft_half_chord(square, corner)
    # The prediction's side: its signed offset (guess - R_i) x u from the
    # line, blended across the line within SIDE_BAND l_ij of it.
    offside = ux * (guess[..., 1] - ciy)
    offside -= uy * (guess[..., 0] - cix)
    width = SIDE_BAND * r_i
    # clipped before the division: a tiny (subnormal) width cannot overflow
    side = np.clip(offside, -width, width) / np.where(width > 0.0, width, 1.0)
    side = np.where(width > 0.0, side, np.copysign(1.0, offside))
    blended = offside + side * (chord - soft_half_chord(np.square(offside), corner))
    across = np.where(np.abs(side) == 1.0, chord * side, blended)
    point = np.empty(across.shape + (2,))
    px, py = point[..., 0], point[..., 1]
    np.multiply(along, ux, out=px)
    px -= across * uy
    px += cix
    np.multiply(along, uy, out=py)
    py += across * ux
    py += ciy
    band = COINCIDENT_BAND * r_i
    near = dist < band
    if not near.any():
        return point

    towards = guess[..., :2] - ci[..., :2]
    towards_norm = np.hypot(towards[..., 0], towards[..., 1])
    fallback_dir = np.where(
        (towards_norm > COINCIDENT_TOLERANCE)[..., None],
        towards / np.where(towards_norm > 0, towards_norm, 1.0)[..., None],
        np.array([1.0, 0.0]),
    )
    fallback = ci[..., :2] + r_i[..., None] * fallback_dir
    weight = np.where(near, dist / np.where(near, band, 1.0), 1.0)
    weight = np.where(coincident, 0.0, weight)[..., None]
    return np.where(near[..., None], fallback + weight * (point - fallback), point)


@compiled
def _soft_half_chord_row(square: float, corner: float) -> float:
    """``soft_half_chord`` of one number."""
    if square >= corner * corner:
        return math.sqrt(square)
    ratio = square / corner / corner
    return ratio * (1.5 - 0.5 * ratio) * corner


@compiled
def ssoc_point_row(
    xi: float,
    yi: float,
    xk: float,
    yk: float,
    r_i: float,
    r_k: float,
    gx: float,
    gy: float,
) -> tuple[float, float]:
    """``ssoc_desired_position`` of one follower (compiled; the kernels' form)."""
    ux = xk - xi
    uy = yk - yi
    dist = math.sqrt(ux * ux + uy * uy)  # hypot to an ulp, a third of its cost
    coincident = dist < COINCIDENT_TOLERANCE
    safe = 1.0 if coincident else dist
    ux /= safe
    uy /= safe
    along = r_i - r_k
    along *= r_i + r_k
    along /= safe
    along += safe
    along *= 0.5
    along = max(min(along, r_i), -r_i)
    square = max(r_i * r_i - along * along, 0.0)
    corner = TANGENT_BAND * r_i
    chord = _soft_half_chord_row(square, corner)
    offside = ux * (gy - yi)
    offside -= uy * (gx - xi)
    width = SIDE_BAND * r_i
    if width > 0.0:
        side = min(max(offside / width, -1.0), 1.0)
    else:
        side = math.copysign(1.0, offside)
    if side == 1.0 or side == -1.0:
        across = chord * side
    else:
        across = offside + side * (
            chord - _soft_half_chord_row(offside * offside, corner)
        )
    px = along * ux
    px -= across * uy
    py = along * uy
    py += across * ux
    px += xi
    py += yi
    band = COINCIDENT_BAND * r_i
    if dist >= band:
        return px, py
    tx = gx - xi
    ty = gy - yi
    norm = math.hypot(tx, ty)
    if norm > COINCIDENT_TOLERANCE:
        fx, fy = xi + r_i * (tx / norm), yi + r_i * (ty / norm)
    else:
        fx, fy = xi + r_i, yi
    weight = 0.0 if coincident else dist / band
    return fx + weight * (px - fx), fy + weight * (py - fy)


@compiled(inline="always")
def sboc_offset_row(separation: float, bearing: float) -> tuple[float, float]:
    """The SBOC desired position (4) in the leader's frame: ``l (cos psi, sin psi)``.

    Turned by the leader's heading ``theta_i`` and added to its position, it
    is (4)'s ``p_i + l (cos(theta_i + psi), sin(theta_i + psi))`` (the
    angle-addition formulas).
    """
    return separation * math.cos(bearing), separation * math.sin(bearing)


@compiled
def sboc_offsets(
    separation: FloatArray, bearing: FloatArray, out_x: FloatArray, out_y: FloatArray
) -> None:
    """``sboc_offset_row`` of ``(T, n)`` separations and bearings, into ``out_*``."""
    for t in range(separation.shape[0]):
        for j in range(separation.shape[1]):
            out_x[t, j], out_y[t, j] = sboc_offset_row(separation[t, j], bearing[t, j])
