"""A formation drawn into an RGB array with numpy alone (``render_mode="rgb_array"``).

The frame of ``render()`` in ``rgb_array`` mode, on the core install (no
matplotlib): a white square with a grid of round metres, the obstacles,
every robot's path so far, the formation links (each follower to its
leaders), each robot's desired pose as a hollow triangle and its actual
pose as a filled one pointing along its heading, and its reference point
as a small cross. Pixels are set, not blended (no anti-aliasing). The view
is the one of the matplotlib window (``formation_env.render``): centred on
everything drawn, at least 6 m across.

Lines are sampled at every pixel along them; a triangle or an obstacle is
filled by the even-odd rule over the pixels of its bounding box.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from .model.unicycle import FloatArray

Frame = NDArray[np.uint8]
"""An ``(H, W, 3)`` uint8 image."""

FRAME_SIZE = 480
"""Pixels on each side of a frame (the matplotlib window's 6 in at 80 dpi)."""

ROBOT_RGB = (
    (214, 39, 40),
    (31, 119, 180),
    (44, 160, 44),
    (255, 127, 14),
    (148, 103, 189),
    (140, 86, 75),
)
"""Robot ``j``'s colour (``j`` modulo 6): matplotlib's ``tab:`` colours of
``formation_env.render.ROBOT_COLOURS``."""

BACKGROUND = 255
"""White (every channel)."""

GRID = (225, 225, 225)
"""The grid lines at round metres."""

LINK = (150, 150, 150)
"""A formation link: a follower to each of its leaders."""

OBSTACLE_FILL = (217, 217, 217)
"""An obstacle's inside (matplotlib's ``"0.85"``)."""

OBSTACLE_EDGE = (115, 115, 115)
"""An obstacle's outline (``"0.45"``)."""

ROBOT_BODY = np.array([[1.0, 0.0], [-0.6, 0.5], [-0.6, -0.5]])
"""A robot's triangle in its body frame, in units of its size (nose at +x)."""

ROBOT_SIZE = 0.25
"""A robot triangle's nose-to-centre length, m (as in the matplotlib figure)."""

MIN_ROBOT_PIXELS = 7.0
"""The least nose-to-centre length of a robot triangle, pixels (wide views)."""

MIN_SPAN = 4.0
"""The least extent (m) of what is drawn; the view adds 1 m on every side."""

GRID_STEPS = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0)
"""Grid spacings (m), the least that keeps at most 12 lines across the view."""


class View:
    """The square of the world a frame shows, and its pixel transform.

    Args:
        points: ``(k, 2)`` points (m) that must be in view.
        size: Pixels on each side.
    """

    def __init__(self, points: FloatArray, size: int = FRAME_SIZE) -> None:
        finite = points[np.isfinite(points).all(axis=1)]
        if finite.size == 0:
            finite = np.zeros((1, 2))
        low, high = finite.min(axis=0), finite.max(axis=0)
        self.centre = 0.5 * (low + high)
        self.half = 0.5 * max(float((high - low).max()), MIN_SPAN) + 1.0
        self.size = size
        self.scale = size / (2.0 * self.half)  # pixels per metre

    def pixels(self, xy: FloatArray) -> FloatArray:
        """``(..., 2)`` world points (m) to ``(..., 2)`` pixel ``(column, row)``."""
        column = (xy[..., 0] - self.centre[0] + self.half) * self.scale
        row = (self.centre[1] + self.half - xy[..., 1]) * self.scale
        return np.stack((column, row), axis=-1)


Canvas = NDArray[np.void]
"""An ``(H, W)`` view of a frame, one 3-byte RGB item per pixel: a colour is
set in one store per pixel (numpy's loops over a last axis of 3 are slow)."""


def canvas_of(frame: Frame) -> Canvas:
    """The ``(H, W)`` pixel view of an ``(H, W, 3)`` C-contiguous frame."""
    return frame.view("V3")[..., 0]


def rgb(colour: Sequence[int]) -> np.void:
    """One pixel's value, for ``Canvas`` items."""
    return np.array(colour, dtype=np.uint8).view("V3")[0]


def draw_lines(
    canvas: Canvas, starts: FloatArray, ends: FloatArray, colour: Sequence[int]
) -> None:
    """Set the pixels of the segments ``starts[k] -> ends[k]`` (pixel coordinates).

    Each segment is sampled twice per pixel of its length (so no pixel along
    it is skipped); samples outside the frame are dropped. ``starts`` and
    ``ends`` are ``(k, 2)``.
    """
    if len(starts) == 0:
        return
    length = np.abs(ends - starts).max(axis=1)
    length = np.where(np.isfinite(length), length, 0.0)
    # Samples half a pixel apart along the longer axis: none skips a pixel.
    counts = np.minimum(np.ceil(2.0 * length).astype(np.intp), 8 * canvas.shape[0]) + 1
    which = np.repeat(np.arange(len(starts)), counts)
    first = np.cumsum(counts) - counts
    along = (np.arange(which.size) - first[which]) / np.maximum(counts[which] - 1, 1)
    points = starts[which] + (ends[which] - starts[which]) * along[:, None]
    set_pixels(canvas, points, colour)


def draw_polyline(canvas: Canvas, points: FloatArray, colour: Sequence[int]) -> None:
    """The polyline through ``(k, 2)`` pixel points."""
    draw_lines(canvas, points[:-1], points[1:], colour)


def set_pixels(canvas: Canvas, points: FloatArray, colour: Sequence[int]) -> None:
    """Set the pixels that hold ``(k, 2)`` pixel points, those inside the frame."""
    height, width = canvas.shape
    with np.errstate(invalid="ignore"):
        column = np.floor(points[:, 0])
        row = np.floor(points[:, 1])
        inside = (column >= 0) & (column < width) & (row >= 0) & (row < height)
    canvas[row[inside].astype(np.intp), column[inside].astype(np.intp)] = rgb(colour)


def fill_polygon(canvas: Canvas, corners: FloatArray, colour: Sequence[int]) -> None:
    """Fill the polygon of ``(k, 2)`` pixel corners (even-odd rule, pixel centres).

    Along each row of the bounding box, the edges that cross the row's
    centre line, sorted by where they cross, bound the inside in pairs: a
    pixel centre is inside where an odd number of crossings lie left of it.
    """
    height, width = canvas.shape
    if not np.isfinite(corners).all():
        return
    low = np.maximum(np.floor(corners.min(axis=0)).astype(np.intp), 0)
    high = np.minimum(
        np.ceil(corners.max(axis=0)).astype(np.intp), (width - 1, height - 1)
    )
    if (high < low).any():
        return
    x = np.arange(low[0], high[0] + 1) + 0.5  # (columns,) the pixel centres
    y = np.arange(low[1], high[1] + 1) + 0.5  # (rows,) the rows' centre lines
    x0, y0 = corners[:, 0], corners[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    row, edge = np.nonzero((y0 > y[:, None]) != (y1 > y[:, None]))
    crossing = np.full((y.size, len(corners)), np.inf)
    crossing[row, edge] = x0[edge] + (y[row] - y0[edge]) * (x1[edge] - x0[edge]) / (
        y1[edge] - y0[edge]
    )
    crossing.sort(axis=1)
    inside = np.zeros((y.size, x.size), dtype=bool)
    for k in range(0, len(corners) - 1, 2):
        inside |= (crossing[:, k, None] < x) & (x <= crossing[:, k + 1, None])
    region = canvas[low[1] : high[1] + 1, low[0] : high[0] + 1]
    region[inside] = rgb(colour)


def robot_corners(pose: FloatArray, size: float = ROBOT_SIZE) -> FloatArray:
    """The world corners ``(3, 2)`` of a robot's triangle at ``(x, y, theta)``."""
    x, y, theta = pose
    c, s = np.cos(theta), np.sin(theta)
    return ROBOT_BODY * size @ np.array([[c, s], [-s, c]]) + (x, y)


def draw_grid(canvas: Canvas, view: View) -> None:
    """Lines at round metres, at most 12 across the view."""
    span = 2.0 * view.half
    step = next((g for g in GRID_STEPS if span / g <= 12), GRID_STEPS[-1])
    for axis in (0, 1):
        low = view.centre[axis] - view.half
        ticks = np.arange(np.ceil(low / step), np.floor((low + span) / step) + 1)
        world = np.zeros((ticks.size, 2))
        world[:, axis] = ticks * step
        at = np.floor(view.pixels(world)[:, axis]).astype(np.intp)
        at = at[(at >= 0) & (at < view.size)]
        if axis == 0:
            canvas[:, at] = rgb(GRID)
        else:
            canvas[at, :] = rgb(GRID)


def formation_frame(
    history: FloatArray,
    desired: FloatArray,
    reference: FloatArray,
    leaders: Sequence[Sequence[int]],
    obstacles: Sequence[FloatArray] = (),
    size: int = FRAME_SIZE,
) -> Frame:
    """The frame of one instant of a formation, ``(size, size, 3)`` uint8.

    Args:
        history: ``(T, n, 3)`` every robot's pose so far, the last row now.
        desired: ``(n, 3)`` the desired poses (SBOC (4), SSOC).
        reference: ``(n, >= 2)`` the reference points (their ``x, y``).
        leaders: ``leaders[j]``: robot ``j``'s leaders (0-based; the
            kinematic graph's ``InteractionGraph.leaders``).
        obstacles: Static obstacles, polygons ``(m, 2)`` (m).
        size: Pixels on each side.
    """
    now = history[-1]
    points = np.concatenate(
        (history[..., :2].reshape(-1, 2), desired[:, :2], reference[:, :2])
    )
    view = View(points, size)
    frame = np.empty((size, size, 3), dtype=np.uint8)
    frame.fill(BACKGROUND)
    canvas = canvas_of(frame)
    draw_grid(canvas, view)
    for polygon in obstacles:
        corners = view.pixels(np.asarray(polygon, dtype=np.float64))
        fill_polygon(canvas, corners, OBSTACLE_FILL)
        draw_polyline(canvas, np.concatenate((corners, corners[:1])), OBSTACLE_EDGE)
    pixels_now = view.pixels(now[:, :2])
    pairs = [(i, j) for j, lead in enumerate(leaders) for i in lead]
    if pairs:
        follower = np.array([j for _, j in pairs])
        leader = np.array([i for i, _ in pairs])
        draw_lines(canvas, pixels_now[leader], pixels_now[follower], LINK)
    robot = max(ROBOT_SIZE, MIN_ROBOT_PIXELS / view.scale)
    cross = np.array([[-1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [1.0, -1.0]]) * 3.0
    for j in range(now.shape[0]):
        colour = ROBOT_RGB[j % len(ROBOT_RGB)]
        draw_polyline(canvas, view.pixels(history[:, j, :2]), colour)
        hollow = view.pixels(robot_corners(desired[j], robot))
        draw_polyline(canvas, np.concatenate((hollow, hollow[:1])), colour)
        at = view.pixels(reference[j, :2]) + cross
        draw_lines(canvas, at[0::2], at[1::2], colour)
        fill_polygon(canvas, view.pixels(robot_corners(now[j], robot)), colour)
    return frame
