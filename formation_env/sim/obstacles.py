"""Static polygon obstacles and robot contacts: distances, array-first.

A polygon is an ``(m, 2)`` array of its vertices in order (either
orientation, ``m >= 3``, closed implicitly: the last vertex joins the
first). Several polygons are packed into one ``(K, M, 2)`` array, each
padded to ``M`` vertices by repeating its last vertex (a zero-length edge,
which changes neither the distance nor the inside test), with a ``(K,)``
mask of the real ones (``pack_polygons``); a scenario without obstacles
packs to ``K = 0``.

Robots are discs of radius ``r`` (the env's ``safety_radius``): two robots
touch when their centres are closer than ``2 r``, a robot touches an
obstacle when its centre is closer than ``r`` to it (or inside it).
Every function broadcasts over leading dimensions; none loops over robots
or obstacles in Python.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..model.unicycle import FloatArray

FAR = 1e6
"""Distance (m) reported to a padded (absent) obstacle: finite, beyond any scene."""


def _is_number(value: Any) -> bool:
    """Whether ``value`` is a real number (not a bool, a string or an object)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def _all_numbers(vertices: Any) -> bool:
    """Whether every coordinate of ``vertices`` (lists or an array) is a number."""
    if isinstance(vertices, np.ndarray):
        return vertices.dtype.kind in "iuf"
    if isinstance(vertices, (str, bytes)) or not isinstance(vertices, Sequence):
        return _is_number(vertices)
    return all(_all_numbers(v) for v in vertices)


def as_polygon(vertices: Any, name: str = "obstacle") -> FloatArray:
    """Check one polygon: an ``(m, 2)`` array of numbers, ``m >= 3``, of nonzero area.

    Every coordinate is a number (not a bool or a string) within ``FAR`` of
    the origin.

    Raises:
        ValueError: naming ``name``, what was wrong and what is allowed.
    """
    allowed = (
        f"{name} must be a list of (x, y) vertices, numbers in m, e.g. "
        "[[0, 0], [1, 0], [1, 1]]"
    )
    if not _all_numbers(vertices):
        raise ValueError(f"{allowed}; got {vertices!r}")
    try:
        array = np.array(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{allowed}; got {vertices!r}") from None
    if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 3:
        raise ValueError(
            f"{name} must be a list of at least 3 (x, y) vertices in m, got an "
            f"array of shape {array.shape}"
        )
    if not np.all(np.abs(array) <= FAR):
        raise ValueError(
            f"{name}'s vertices must be finite and within {FAR:g} m of the origin, "
            f"got {array.tolist()}"
        )
    if not abs(polygon_area(array)) > 1e-12:
        raise ValueError(f"{name} has zero area: {array.tolist()}")
    array.setflags(write=False)
    return array


def as_polygons(obstacles: Any, name: str = "obstacles") -> tuple[FloatArray, ...]:
    """Check a sequence of polygons (``as_polygon`` each); ``None`` is none."""
    if obstacles is None:
        return ()
    if isinstance(obstacles, (str, bytes)) or not isinstance(
        obstacles, (Sequence, np.ndarray)
    ):
        raise ValueError(
            f"{name} must be a list of polygons, each a list of (x, y) vertices "
            f"in m, got {obstacles!r}"
        )
    return tuple(as_polygon(p, f"{name}[{k}]") for k, p in enumerate(obstacles))


def polygon_area(vertices: ArrayLike) -> float:
    """Signed area of a polygon ``(m, 2)`` (shoelace; positive anticlockwise)."""
    v = np.asarray(vertices, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def pack_polygons(
    polygons: Sequence[Any], size: int | None = None
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Polygons as one ``(K, M, 2)`` vertex array and a ``(K,)`` mask.

    Args:
        polygons: ``K`` polygons ``(m_k, 2)``.
        size: Pad to at least this many vertices ``M`` (default the largest).
    """
    count = len(polygons)
    width = max([len(p) for p in polygons] + [size or 3])
    packed = np.zeros((count, width, 2))
    for k, polygon in enumerate(polygons):
        p = np.asarray(polygon, dtype=np.float64)
        packed[k, : len(p)] = p
        packed[k, len(p) :] = p[-1]
    return packed, np.ones(count, dtype=bool)


class PolygonDistance(NamedTuple):
    """Signed distance from points to polygons and the nearest boundary points."""

    distance: FloatArray  # (...) negative inside the polygon
    closest: FloatArray  # (..., 2) the nearest point of the polygon's boundary


def polygon_distance(
    points: ArrayLike, vertices: ArrayLike, closest: bool = True
) -> PolygonDistance:
    """Signed distance of points to polygons (negative inside), and the closest points.

    The distance is that to the nearest edge (segment); the inside test is
    the even-odd rule (a point on the boundary has distance 0).

    Args:
        points: ``(..., 2)`` points.
        vertices: ``(..., M, 2)`` polygons, broadcasting with ``points``'
            leading dimensions.
        closest: Also find the closest points (else they are NaN).

    Returns:
        ``(...)`` signed distances in m and ``(..., 2)`` closest boundary points.
    """
    p = np.asarray(points, dtype=np.float64)[..., None, :]  # (..., 1, 2)
    a = np.asarray(vertices, dtype=np.float64)  # (..., M, 2)
    b = np.roll(a, -1, axis=-2)
    edge = b - a
    offset = p - a  # (..., M, 2)
    length_sq = np.sum(edge * edge, axis=-1)
    along = np.sum(offset * edge, axis=-1)
    t = np.clip(along / np.where(length_sq > 0.0, length_sq, 1.0), 0.0, 1.0)
    nearest = a + t[..., None] * edge  # (..., M, 2)
    gap = p - nearest
    dist = np.hypot(gap[..., 0], gap[..., 1])  # (..., M)
    if closest:
        k = np.argmin(dist, axis=-1)[..., None]
        distance = np.take_along_axis(dist, k, axis=-1)[..., 0]
        point = np.take_along_axis(nearest, k[..., None], axis=-2)[..., 0, :]
    else:
        distance = dist.min(axis=-1)
        point = np.full(distance.shape + (2,), np.nan)
    # Even-odd rule: edges that straddle the point's y, crossed right of it.
    ay, by = a[..., 1], b[..., 1]
    py = p[..., 1]
    straddle = (ay > py) != (by > py)
    rise = np.where(straddle, by - ay, 1.0)
    x_cross = a[..., 0] + (py - ay) * edge[..., 0] / rise
    crossings = np.count_nonzero(straddle & (p[..., 0] < x_cross), axis=-1)
    inside = crossings % 2 == 1
    return PolygonDistance(np.where(inside, -distance, distance), point)


def obstacle_distances(
    points: ArrayLike,
    vertices: ArrayLike,
    valid: ArrayLike | None = None,
    closest: bool = True,
) -> PolygonDistance:
    """Signed distances of ``P`` points to each of ``K`` packed polygons.

    Args:
        points: ``(..., P, 2)`` points (robot positions).
        vertices: ``(..., K, M, 2)`` packed polygons (``pack_polygons``).
        valid: ``(..., K)`` mask of the real polygons; the others are ``FAR``.
        closest: Also find the closest points.

    Returns:
        ``(..., P, K)`` signed distances and ``(..., P, K, 2)`` closest points.
    """
    p = np.asarray(points, dtype=np.float64)[..., :, None, :]  # (..., P, 1, 2)
    v = np.asarray(vertices, dtype=np.float64)[..., None, :, :, :]  # (..., 1, K, M, 2)
    found = polygon_distance(p, v, closest)
    if valid is None:
        return found
    mask = np.asarray(valid, dtype=bool)[..., None, :]  # (..., 1, K)
    return PolygonDistance(np.where(mask, found.distance, FAR), found.closest)


def nearest_obstacle(
    points: ArrayLike, vertices: ArrayLike, valid: ArrayLike | None = None
) -> FloatArray:
    """``(..., P)`` signed distance of each point to its nearest obstacle (or FAR)."""
    points = np.asarray(points, dtype=np.float64)
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.shape[-3] == 0:
        return np.full(points.shape[:-1], FAR)
    found = obstacle_distances(points, vertices, valid, closest=False)
    return found.distance.min(axis=-1)


def robot_distances(positions: ArrayLike) -> FloatArray:
    """``(..., n, n)`` centre distances between robots, ``inf`` on the diagonal.

    Args:
        positions: ``(..., n, 2)`` robot positions (or poses ``(..., n, 3)``).
    """
    xy = np.asarray(positions, dtype=np.float64)[..., :2]
    gap = xy[..., None, :, :] - xy[..., :, None, :]
    distance = np.hypot(gap[..., 0], gap[..., 1])
    n = xy.shape[-2]
    distance[..., np.arange(n), np.arange(n)] = np.inf
    return distance


def nearest_robot(positions: ArrayLike) -> FloatArray:
    """``(..., n)`` centre distance of each robot to its nearest other robot."""
    return robot_distances(positions).min(axis=-1)


def contacts(
    robot_distance: ArrayLike, obstacle_distance: ArrayLike, radius: float
) -> NDArray[np.bool_]:
    """Which robots touch another robot or an obstacle (discs of ``radius``).

    Args:
        robot_distance: ``(..., n)`` distance to the nearest other robot.
        obstacle_distance: ``(..., n)`` signed distance to the nearest obstacle.
        radius: The robots' radius in m.

    Returns:
        ``(..., n)``: ``robot_distance < 2 radius`` or ``obstacle_distance < radius``.
    """
    return (np.asarray(robot_distance) < 2.0 * radius) | (
        np.asarray(obstacle_distance) < radius
    )
