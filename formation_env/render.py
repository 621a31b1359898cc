"""Drawing a formation with matplotlib (the ``render`` extra)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .extras import install_hint
from .model.unicycle import FloatArray


def require_matplotlib() -> Any:
    """Import matplotlib, or fail with the extra to install."""
    try:
        import matplotlib
    except ImportError as error:  # pragma: no cover - depends on the install
        raise ImportError(
            "rendering needs matplotlib: " + install_hint("render")
        ) from error
    return matplotlib


ROBOT_COLOURS = (
    "tab:red",
    "tab:blue",
    "tab:green",
    "tab:orange",
    "tab:purple",
    "tab:brown",
)


def robot_colour(j: int) -> str:
    """Colour of robot ``j`` (0-based) in every figure."""
    return ROBOT_COLOURS[j % len(ROBOT_COLOURS)]


def robot_marker(
    ax: Any, pose: FloatArray, colour: str, size: float = 0.25, filled: bool = True
) -> None:
    """Draw a unicycle as a triangle pointing along its heading."""
    x, y, theta = pose
    body = np.array([[1.0, 0.0], [-0.6, 0.5], [-0.6, -0.5]]) * size
    c, s = np.cos(theta), np.sin(theta)
    corners = body @ np.array([[c, s], [-s, c]]) + (x, y)
    from matplotlib.patches import Polygon

    ax.add_patch(
        Polygon(
            corners,
            closed=True,
            facecolor=colour if filled else "none",
            edgecolor=colour,
            lw=1.5,
        )
    )


def draw_obstacles(ax: Any, obstacles: Sequence[FloatArray]) -> None:
    """Draw static obstacles (polygons ``(m, 2)``) as grey patches."""
    from matplotlib.patches import Polygon

    for k, polygon in enumerate(obstacles):
        ax.add_patch(
            Polygon(
                np.asarray(polygon),
                closed=True,
                facecolor="0.85",
                edgecolor="0.45",
                hatch="//",
                lw=1.0,
                zorder=0,
                label="obstacle" if k == 0 else None,
            )
        )


class FormationRenderer:
    """A matplotlib figure that draws an env's state, to an array or a window."""

    def __init__(self, mode: str, fps: int) -> None:
        matplotlib = require_matplotlib()
        self.mode = mode
        self.fps = fps
        if mode == "rgb_array":
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.figure = Figure(figsize=(6, 6), dpi=80)
            FigureCanvasAgg(self.figure)
            self._plt = None
        else:
            import matplotlib.pyplot as plt

            self._plt = plt
            if matplotlib.get_backend().lower() != "agg":
                plt.ion()
            self.figure = plt.figure(figsize=(6, 6), dpi=80)
        self.axes = self.figure.add_subplot(1, 1, 1)

    def draw(
        self,
        history: FloatArray,
        desired: FloatArray,
        reference: FloatArray,
        time: float,
        title: str,
        obstacles: Sequence[FloatArray] = (),
    ) -> np.ndarray | None:
        """Draw obstacles, paths so far, robots, their desired and reference poses."""
        ax = self.axes
        ax.clear()
        draw_obstacles(ax, obstacles)
        n = history.shape[1]
        for j in range(n):
            colour = robot_colour(j)
            ax.plot(history[:, j, 0], history[:, j, 1], color=colour, lw=1.0)
            robot_marker(ax, history[-1, j], colour)
            robot_marker(ax, desired[j], colour, filled=False)
            ax.plot(*reference[j, :2], marker="x", color=colour, ms=5)
        points = np.concatenate(
            (history[..., :2].reshape(-1, 2), desired[:, :2], reference[:, :2])
        )
        centre = 0.5 * (points.min(0) + points.max(0))
        half = 0.5 * max(np.ptp(points, axis=0).max(), 4.0) + 1.0
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{title}  t = {time:.1f} s  (filled: actual, hollow: desired)")
        ax.grid(True, alpha=0.3)
        self.figure.canvas.draw()
        if self.mode == "rgb_array":
            buffer = np.asarray(self.figure.canvas.buffer_rgba())  # type: ignore[attr-defined]
            return np.ascontiguousarray(buffer[..., :3])
        if self._plt is not None and self._plt.get_backend().lower() != "agg":
            self._plt.pause(1.0 / self.fps)
        return None

    def close(self) -> None:
        """Close the window."""
        if self._plt is not None:
            self._plt.close(self.figure)
