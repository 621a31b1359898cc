"""The render modes, and a formation drawn with matplotlib (the ``human`` window).

``rgb_array`` frames are drawn with numpy alone (``formation_env.raster``),
on every install; ``human`` opens a matplotlib window (the ``render``
extra). The envs advertise the modes this install serves
(``RENDER_MODES``), so Gymnasium's ``check_env`` and PettingZoo's
``render_test`` pass on the core install.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .extras import install_hint, missing
from .model.unicycle import FloatArray

KNOWN_RENDER_MODES = ("human", "rgb_array")
"""Every render mode of the envs, whatever is installed."""

RENDER_MODES = [
    mode for mode in KNOWN_RENDER_MODES if mode != "human" or not missing("matplotlib")
]
"""The render modes this install serves (the envs' ``metadata["render_modes"]``):
``rgb_array`` always, ``human`` where matplotlib is installed."""


def check_render_mode(mode: str | None) -> None:
    """Refuse a render mode that is none of ``KNOWN_RENDER_MODES``.

    ``"human"`` is accepted without matplotlib, and refused at ``reset``
    (``require_matplotlib``): PettingZoo's ``render_test`` makes an env in
    ``human`` mode only to read its ``metadata``.

    Raises:
        ValueError: an unknown mode, naming those this install serves.
    """
    if mode is not None and mode not in KNOWN_RENDER_MODES:
        raise ValueError(
            f"render_mode must be None or one of {RENDER_MODES}, got {mode!r}"
        )


def require_matplotlib() -> Any:
    """Import matplotlib, or fail with the extra to install."""
    try:
        import matplotlib
    except ImportError as error:
        raise ImportError(
            "render_mode='human' needs matplotlib (the render extra): "
            f"{install_hint('render')}; 'rgb_array' needs nothing more"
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
    """A matplotlib figure that draws an env's state, to an array or a window.

    The envs use it for ``human`` (their ``rgb_array`` frames are
    ``formation_env.raster``'s); ``rgb_array`` here is the same figure on the
    Agg canvas, with axes in metres and the time.
    """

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
