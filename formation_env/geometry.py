"""Leader-follower formation geometry: SBOC (4), SSOC, formation parameters.

Positions are ``(..., 2)``, poses ``(..., 3)``; all functions broadcast.
Conventions (``docs/env.md``'s, after the paper's section 2): the bearing
``psi_ij`` is measured in the leader's body frame, and ``beta_ij = theta_i -
theta_j``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .unicycle import FloatArray, wrap_angle

COINCIDENT_TOLERANCE = 1e-9
"""Leader separations below this (m) count as coincident in SSOC."""

COLLINEAR_TOLERANCE = 1e-6
"""``|sin|`` of the angle at ``R_i`` below which an SSOC reference is collinear."""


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


def reference_side(
    leader_i: ArrayLike, leader_k: ArrayLike, follower: ArrayLike
) -> FloatArray:
    """Side of the line ``R_i -> R_k`` on which ``R_j`` stands: +1 left, -1 right.

    Returns 0 where the three points are collinear (``|sin|`` of the angle at
    ``R_i`` below ``COLLINEAR_TOLERANCE``), or where two of them coincide.
    """
    pi = np.asarray(leader_i, dtype=np.float64)[..., :2]
    to_k = np.asarray(leader_k, dtype=np.float64)[..., :2] - pi
    to_j = np.asarray(follower, dtype=np.float64)[..., :2] - pi
    kx, ky, jx, jy = to_k[..., 0], to_k[..., 1], to_j[..., 0], to_j[..., 1]
    cross = kx * jy - ky * jx
    scale = np.sqrt(kx * kx + ky * ky) * np.sqrt(jx * jx + jy * jy)
    return np.where(np.abs(cross) > COLLINEAR_TOLERANCE * scale, np.sign(cross), 0.0)


def ssoc_desired_position(
    leader_i: ArrayLike,
    leader_k: ArrayLike,
    separation_ij: ArrayLike,
    separation_kj: ArrayLike,
    side: ArrayLike,
    prediction: ArrayLike,
) -> FloatArray:
    """Desired position of an SSOC follower: the circles' intersection.

    The point at distance ``l_ij`` from ``R_i`` and ``l_kj`` from ``R_k``, on
    the ``side`` (+1 left, -1 right) of the line ``R_i -> R_k``. Where the
    side is 0 (a collinear reference) the intersection nearer to
    ``prediction`` is taken. Where the circles do not meet, the point of the
    circle about ``R_i`` nearest to the circle about ``R_k``. Where the leaders
    coincide, the point of the circle about ``R_i`` towards ``prediction``.
    The result is finite and within ``l_ij`` of ``R_i`` for all finite input
    of magnitude below about 1e150 (beyond, the squares overflow), tangent and
    disjoint circles included.

    Args:
        leader_i: ``(..., 2+)`` positions of ``R_i`` (extra columns ignored).
        leader_k: ``(..., 2+)`` positions of ``R_k``.
        separation_ij: ``(...)`` desired ``l_ij >= 0``.
        separation_kj: ``(...)`` desired ``l_kj >= 0``.
        side: ``(...)`` in ``{-1, 0, +1}``, from ``reference_side``.
        prediction: ``(..., 2+)`` a guess for ``R_j``'s position, such as
            ``p_i + R(theta_i) d_ij`` from the leader frame.

    Returns:
        ``(..., 2)`` desired positions.
    """
    ci = np.asarray(leader_i, dtype=np.float64)
    ck = np.asarray(leader_k, dtype=np.float64)
    guess = np.asarray(prediction, dtype=np.float64)
    r_i = np.asarray(separation_ij, dtype=np.float64)
    r_k = np.asarray(separation_kj, dtype=np.float64)
    side = np.asarray(side, dtype=np.float64)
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
    across = np.square(along)
    across = np.subtract(np.square(r_i), across)
    across = np.sqrt(np.maximum(across, 0.0))
    # On the reference's side of the axis, or where the reference is
    # collinear (side 0) on the guess's: the sign of (guess - R_i) x u (the
    # foot is on the axis).
    offside = ux * (guess[..., 1] - ciy)
    offside -= uy * (guess[..., 0] - cix)
    across = across * np.where(side == 0.0, np.copysign(1.0, offside), side)
    point = np.empty(across.shape + (2,))
    px, py = point[..., 0], point[..., 1]
    np.multiply(along, ux, out=px)
    px -= across * uy
    px += cix
    np.multiply(along, uy, out=py)
    py += across * ux
    py += ciy
    if not coincident.any():
        return point

    towards = guess[..., :2] - ci[..., :2]
    towards_norm = np.hypot(towards[..., 0], towards[..., 1])
    fallback_dir = np.where(
        (towards_norm > COINCIDENT_TOLERANCE)[..., None],
        towards / np.where(towards_norm > 0, towards_norm, 1.0)[..., None],
        np.array([1.0, 0.0]),
    )
    fallback = ci[..., :2] + r_i[..., None] * fallback_dir
    return np.where(coincident[..., None], fallback, point)
