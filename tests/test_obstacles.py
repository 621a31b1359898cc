"""Polygon obstacles, robot distances, contacts, and the paper's garden."""

from __future__ import annotations

import math

import numpy as np
import pytest

import formation_env as fe
from formation_env.scenarios.builtin import PAPER_GARDEN
from formation_env.sim.obstacles import (
    FAR,
    as_polygon,
    as_polygons,
    contacts,
    nearest_obstacle,
    nearest_robot,
    obstacle_distances,
    pack_polygons,
    polygon_area,
    polygon_distance,
    robot_distances,
)

SQUARE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
# An L: the unit notch [1, 2] x [1, 2] is cut out of the square.
ELL = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)


@pytest.mark.parametrize(
    ("point", "distance", "closest"),
    [
        ((3.0, 1.0), 1.0, (2.0, 1.0)),  # right of the right edge
        ((1.0, -0.5), 0.5, (1.0, 0.0)),  # below the bottom edge
        ((5.0, 6.0), 5.0, (2.0, 2.0)),  # off the corner: a 3-4-5 triangle
        ((0.5, 1.0), -0.5, (0.0, 1.0)),  # inside, nearest the left edge
        ((1.0, 1.0), -1.0, None),  # the centre: 1 m from every edge
        ((2.0, 1.5), 0.0, (2.0, 1.5)),  # on the boundary
    ],
)
def test_square_distances_by_hand(point, distance, closest):
    found = polygon_distance(point, SQUARE)
    assert found.distance == pytest.approx(distance, abs=1e-12)
    if closest is not None:
        np.testing.assert_allclose(found.closest, closest, atol=1e-12)
    reverse = polygon_distance(point, SQUARE[::-1])  # orientation does not matter
    assert reverse.distance == pytest.approx(distance, abs=1e-12)


def test_non_convex_notch_is_outside():
    # (1.5, 1.5) is in the notch of the L: outside, 0.5 m from its corner edges.
    assert polygon_distance((1.5, 1.5), ELL).distance == pytest.approx(0.5)
    assert polygon_distance((0.5, 1.5), ELL).distance == pytest.approx(-0.5)
    assert polygon_distance((1.5, 0.5), ELL).distance == pytest.approx(-0.5)
    assert polygon_area(ELL) == pytest.approx(3.0)


def test_packed_polygons_broadcast_over_points_and_obstacles():
    vertices, valid = pack_polygons([SQUARE, ELL + (10.0, 0.0)])
    assert vertices.shape == (2, 6, 2) and valid.all()
    points = np.array([[[3.0, 1.0], [11.5, 1.5]], [[-1.0, 0.0], [10.5, 0.5]]])
    found = obstacle_distances(points, vertices, valid)  # (2, 2 points, 2 polygons)
    assert found.distance.shape == (2, 2, 2)
    np.testing.assert_allclose(found.distance[0, 0], [1.0, math.hypot(7.0, 0.0)])
    np.testing.assert_allclose(found.distance[0, 1, 1], 0.5)
    np.testing.assert_allclose(found.distance[1, 1, 1], -0.5)
    # Padding (the square repeated its last vertex) changes nothing.
    alone = polygon_distance(points[..., :], SQUARE).distance
    np.testing.assert_allclose(found.distance[..., 0], alone, atol=1e-12)
    masked = obstacle_distances(points, vertices, [True, False]).distance
    assert np.all(masked[..., 1] == FAR)
    nearest = nearest_obstacle(points, vertices, valid)
    np.testing.assert_allclose(nearest, found.distance.min(-1))
    assert np.all(nearest_obstacle(points, np.zeros((0, 3, 2))) == FAR)


def test_robot_distances_and_contacts_by_hand():
    poses = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 1.0], [0.0, 0.5, 2.0]])
    d = robot_distances(poses)
    assert d[0, 1] == d[1, 0] == pytest.approx(5.0)
    assert d[0, 2] == pytest.approx(0.5)
    assert d[1, 2] == pytest.approx(math.hypot(3.0, 3.5))
    assert np.all(np.isinf(np.diag(d)))
    np.testing.assert_allclose(nearest_robot(poses), [0.5, math.hypot(3, 3.5), 0.5])
    # Discs of radius 0.3 touch below 0.6 between centres, 0.3 from an obstacle.
    touching = contacts(nearest_robot(poses), np.array([1.0, 0.29, 0.31]), 0.3)
    assert touching.tolist() == [True, True, True]
    touching = contacts(np.array([0.6, 0.7, 5.0]), np.array([1.0, 0.3, 0.31]), 0.3)
    assert touching.tolist() == [False, False, False]


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ([[0, 0], [1, 1]], "at least 3"),
        ([[0, 0], [1, 0], [np.nan, 1]], "finite"),
        ([[0, 0], [1, 1], [2, 2]], "zero area"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "at least 3 \\(x, y\\)"),
        ("square", "list of"),
        ([["a", 0], [1, 0], [0, 1]], "list of"),
    ],
)
def test_bad_polygons_say_what_is_allowed(value, message):
    with pytest.raises(ValueError, match=message):
        as_polygon(value)


def test_bad_obstacle_lists_say_what_is_allowed():
    with pytest.raises(ValueError, match="list of polygons"):
        as_polygons(3.0)
    with pytest.raises(ValueError, match=r"obstacles\[1\]"):
        as_polygons([SQUARE, [[0, 0]]])
    assert as_polygons(None) == () and as_polygons([]) == ()
    with pytest.raises(ValueError, match=r"circle: obstacles\[0\]"):
        fe.parallel_env("circle", obstacles=[[[0, 0], [1, 0]]])


def test_the_garden_is_inside_the_corner_and_clear_of_the_reference():
    scenario = fe.SCENARIOS["paper"].build(np.random.default_rng(0), {})
    assert len(scenario.obstacles) == 1
    garden = scenario.obstacles[0]
    np.testing.assert_array_equal(garden, np.array(PAPER_GARDEN))
    table = scenario.reference(0.1)
    distance = polygon_distance(table.pose[..., :2], garden).distance  # (T, n)
    # Every robot's reference stays 0.5 m clear; R2 (collateral, on its left)
    # passes at exactly 0.5 m on both straights.
    assert distance.min() == pytest.approx(0.5, abs=1e-9)
    assert distance[:, 1].min() == pytest.approx(0.5, abs=1e-9)
    assert distance[:, 0].min() > 1.2  # the leader goes round the corner at 2 m
    # The corner the path goes round, (10, 3), is inside the garden's bounds.
    assert polygon_distance((10.0, 3.0), garden).distance < 0
    # The start poses are clear of it too.
    assert polygon_distance(scenario.initial_poses[:, :2], garden).distance.min() > 2


def test_paper_without_the_garden_and_other_scenarios_with_obstacles():
    env = fe.parallel_env("paper", obstacles=[])
    env.reset(seed=0)
    assert env.scenario.obstacles == ()
    box = [[3.0, -3.0], [4.0, -3.0], [4.0, 3.0], [3.0, 3.0]]
    env = fe.parallel_env("straight", obstacles=[box])
    env.reset(seed=0)
    np.testing.assert_array_equal(env.scenario.obstacles[0], box)
