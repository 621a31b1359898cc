"""Leader-follower formation geometry: SBOC (4), SSOC, formation parameters.

Positions are ``(..., 2)``, poses ``(..., 3)``; all functions broadcast.
Conventions (DESIGN.md section 2): the bearing ``psi_ij`` is measured in the
leader's body frame, and ``beta_ij = theta_i - theta_j``.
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
    leader: ArrayLike, follower: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Separation, bearing and orientation deviation of a leader-follower pair.

    With ``d = R(theta_i)^T (p_j - p_i)``: ``l_ij = |d|``,
    ``psi_ij = atan2(d_y, d_x)`` and ``beta_ij = wrap(theta_i - theta_j)``:
    the parameters that eq. (4) turns back into a pose.

    Args:
        leader: ``(..., 3)`` poses of ``R_i``.
        follower: ``(..., 3)`` poses of ``R_j``.

    Returns:
        ``(l, psi, beta)``, each of shape ``(...)``.
    """
    leader = np.asarray(leader, dtype=np.float64)
    follower = np.asarray(follower, dtype=np.float64)
    dx = follower[..., 0] - leader[..., 0]
    dy = follower[..., 1] - leader[..., 1]
    cos_t, sin_t = np.cos(leader[..., 2]), np.sin(leader[..., 2])
    fwd = cos_t * dx + sin_t * dy
    left = -sin_t * dx + cos_t * dy
    return (
        np.hypot(fwd, left),
        np.arctan2(left, fwd),
        wrap_angle(leader[..., 2] - follower[..., 2]),
    )


def sboc_desired_pose(
    leader: ArrayLike, separation: ArrayLike, bearing: ArrayLike, deviation: ArrayLike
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

    Returns:
        ``(..., 3)`` desired poses of ``R_j``.
    """
    leader = np.asarray(leader, dtype=np.float64)
    direction = leader[..., 2] + bearing
    return np.stack(
        np.broadcast_arrays(
            leader[..., 0] + separation * np.cos(direction),
            leader[..., 1] + separation * np.sin(direction),
            wrap_angle(leader[..., 2] - deviation),
        ),
        axis=-1,
    )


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
    cross = to_k[..., 0] * to_j[..., 1] - to_k[..., 1] * to_j[..., 0]
    scale = np.linalg.norm(to_k, axis=-1) * np.linalg.norm(to_j, axis=-1)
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
    ci = np.asarray(leader_i, dtype=np.float64)[..., :2]
    ck = np.asarray(leader_k, dtype=np.float64)[..., :2]
    guess = np.asarray(prediction, dtype=np.float64)[..., :2]
    r_i = np.asarray(separation_ij, dtype=np.float64)
    r_k = np.asarray(separation_kj, dtype=np.float64)
    side = np.asarray(side, dtype=np.float64)

    axis = ck - ci
    dist = np.linalg.norm(axis, axis=-1)
    coincident = dist < COINCIDENT_TOLERANCE
    safe = np.where(coincident, 1.0, dist)
    unit = axis / safe[..., None]
    normal = np.stack((-unit[..., 1], unit[..., 0]), axis=-1)

    along = np.clip((safe**2 + r_i**2 - r_k**2) / (2.0 * safe), -r_i, r_i)
    across = np.sqrt(np.maximum(r_i**2 - along**2, 0.0))
    base = ci + along[..., None] * unit
    rel_guess = guess - base
    nearer = np.where(np.sum(rel_guess * normal, axis=-1) >= 0.0, 1.0, -1.0)
    sign = np.where(side == 0.0, nearer, side)
    point = base + (sign * across)[..., None] * normal

    towards = guess - ci
    towards_norm = np.linalg.norm(towards, axis=-1)
    fallback_dir = np.where(
        (towards_norm > COINCIDENT_TOLERANCE)[..., None],
        towards / np.where(towards_norm > 0, towards_norm, 1.0)[..., None],
        np.array([1.0, 0.0]),
    )
    fallback = ci + r_i[..., None] * fallback_dir
    return np.where(coincident[..., None], fallback, point)
