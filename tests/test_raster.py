"""The numpy rasterizer of ``rgb_array`` frames (``formation_env.raster``)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import formation_env
from formation_env import raster


def blank(size=64):
    frame = np.full((size, size, 3), 255, dtype=np.uint8)
    return frame, raster.canvas_of(frame)


def painted(frame, colour):
    return (frame == np.array(colour, dtype=np.uint8)).all(axis=2)


def centres(size):
    x, y = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    return np.stack((x.ravel(), y.ravel()), axis=1)


def test_a_triangle_fills_the_pixel_centres_inside_it():
    corners = np.array([[5.3, 7.1], [50.2, 20.7], [18.9, 58.4]])
    frame, canvas = blank()
    raster.fill_polygon(canvas, corners, (1, 2, 3))
    # Inside: the same side of all three edges (cross products), independently.
    p = centres(64)
    sides = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        sides.append(
            (b[0] - a[0]) * (p[:, 1] - a[1]) - (b[1] - a[1]) * (p[:, 0] - a[0])
        )
    sides = np.array(sides)
    inside = ((sides > 0).all(axis=0) | (sides < 0).all(axis=0)).reshape(64, 64)
    assert np.array_equal(painted(frame, (1, 2, 3)), inside)
    assert not painted(frame, (255, 255, 255))[inside].any()


def test_a_concave_polygon_by_the_even_odd_rule():
    path = pytest.importorskip("matplotlib.path")
    corners = np.array(
        [[4.2, 4.4], [60.1, 4.7], [60.3, 30.2], [30.6, 12.3], [4.5, 59.8]]
    )
    frame, canvas = blank()
    raster.fill_polygon(canvas, corners, (9, 9, 9))
    inside = path.Path(corners).contains_points(centres(64)).reshape(64, 64)
    assert np.array_equal(painted(frame, (9, 9, 9)), inside)


def test_a_polygon_partly_outside_the_frame_is_clipped():
    frame, canvas = blank()
    raster.fill_polygon(
        canvas, np.array([[-20.0, -20.0], [40.3, -20.0], [-20.0, 40.3]]), (5, 5, 5)
    )
    mask = painted(frame, (5, 5, 5))
    p = centres(64).reshape(64, 64, 2)
    assert np.array_equal(mask, p[..., 0] + p[..., 1] < 20.3)


def test_lines_set_every_pixel_along_them_and_nothing_outside():
    frame, canvas = blank()
    raster.draw_lines(
        canvas, np.array([[3.5, 10.5]]), np.array([[40.5, 10.5]]), (7, 7, 7)
    )
    mask = painted(frame, (7, 7, 7))
    assert mask[10, 3:41].all() and mask.sum() == 38
    frame, canvas = blank()
    raster.draw_polyline(
        canvas, np.array([[-50.0, 5.5], [100.0, 5.5], [5.5, np.nan]]), (7, 7, 7)
    )
    assert painted(frame, (7, 7, 7)).sum() == 64  # clipped, NaN dropped


def test_a_frame_shows_robots_links_and_paths():
    history = np.array(
        [[[0.0, 0.0, 0.0], [-1.0, 1.0, 0.0]], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]
    )
    desired = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    reference = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    frame = raster.formation_frame(history, desired, reference, ((), (0,)))
    assert frame.shape == (raster.FRAME_SIZE, raster.FRAME_SIZE, 3)
    assert frame.dtype == np.uint8
    view = raster.View(
        np.concatenate(
            (history[..., :2].reshape(-1, 2), desired[:, :2], reference[:, :2])
        )
    )
    for j, pose in enumerate(history[-1]):
        column, row = view.pixels(pose[:2]).astype(int)
        assert tuple(frame[row, column]) == raster.ROBOT_RGB[j]
    # The link R1 - R2 at its middle, R1's path halfway along it.
    column, row = view.pixels(np.array([0.5, 0.5])).astype(int)
    assert tuple(frame[row, column]) == raster.LINK
    column, row = view.pixels(np.array([0.5, 0.0])).astype(int)
    assert tuple(frame[row, column]) == raster.ROBOT_RGB[0]
    assert painted(frame, (255, 255, 255)).mean() > 0.8  # the background
    assert painted(frame, raster.GRID).any()


def test_the_env_frame_is_the_rasterized_state():
    env = formation_env.parallel_env("paper", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step({a: np.array([0.3, 0.1], np.float32) for a in env.agents})
    sim = env.sim
    expected = raster.formation_frame(
        np.asarray(env._history),
        sim.tracking.desired[0],
        sim.row("pose")[0],
        env.scenario.graph.leaders,
        env.scenario.obstacles,
    )
    assert np.array_equal(env.render(), expected)
    assert len(env._history) == 6


def test_without_matplotlib_only_rgb_array_is_advertised_and_human_is_refused():
    code = (
        "import sys\n"
        "sys.modules['matplotlib'] = None\n"
        "import gymnasium, formation_env\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "assert formation_env.FormationEnv.metadata['render_modes'] == ['rgb_array']\n"
        "check_env(gymnasium.make('formation_env/Follower-v0').unwrapped)\n"
        "env = formation_env.parallel_env('paper', render_mode='human')\n"
        "try:\n"
        "    env.reset(seed=0)\n"
        "except ImportError as error:\n"
        "    print(error)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "render_mode='human' needs matplotlib (the render extra)" in done.stdout
