"""The paper's figures and an animation, drawn from an ``EpisodeLog``.

* Fig. 6 (``plot_paths``): the paths of all robots, actual solid and desired
  dashed, with their poses at the start and the end;
* Fig. 7 (``plot_formation``): the SBOC condition (``l12, psi12, beta12``)
  and the SSOC condition (``l13, l23, beta13``) of every follower, actual
  solid and desired dashed;
* Fig. 8 (``plot_formation_errors``): the errors of those parameters;
* ``animate``: the episode as a GIF (or MP4 with imageio-ffmpeg).

matplotlib (the ``plots`` extra) is imported inside the functions, so the
package imports without it. Figures are drawn on the Agg canvas, never in a
window.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..extras import install_hint
from ..model.unicycle import FloatArray, wrap_angle
from ..render import draw_obstacles, robot_colour, robot_marker
from ..storage.files import atomic_path
from . import EpisodeLog, formation_labels

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FIGURE_FILES = {
    "fig6": "fig6_paths.png",
    "fig7": "fig7_formation.png",
    "fig8": "fig8_formation_errors.png",
}
"""File names of the paper's figures as ``save_figures`` writes them."""

ANGLES = (1, 2)
"""Indices of the angles (``psi, beta``) among the formation parameters."""

PARAMETER_STYLE = {0: "tab:blue", 1: "tab:orange", 2: "tab:green", 3: "tab:purple"}


def _figure(width: float, height: float, constrained: bool = True) -> Figure:
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as error:  # pragma: no cover - depends on the install
        raise ImportError(
            "the figures need matplotlib: " + install_hint("plots")
        ) from error
    figure = Figure(
        figsize=(width, height), dpi=100, layout="constrained" if constrained else None
    )
    FigureCanvasAgg(figure)
    return figure


def _panels(log: EpisodeLog) -> list[tuple[int, int, str, list[int]]]:
    """Per follower agent: its agent index, robot, title and parameter indices."""
    out = []
    for a, j in enumerate(log.robots):
        lead = log.leaders[j]
        if len(lead) == 1:
            title = f"SBOC condition: R{lead[0] + 1} -> R{j + 1}"
            out.append((a, j, title, [0, 1, 2]))
        elif len(lead) == 2:
            title = f"SSOC condition: R{lead[0] + 1}, R{lead[1] + 1} -> R{j + 1}"
            out.append((a, j, title, [0, 3, 2]))
    return out


def formation_series(log: EpisodeLog, agent: int, index: int) -> tuple[FloatArray, ...]:
    """Actual, desired and error of one formation parameter, ready to plot.

    Angles are unwrapped along the desired curve and the actual is drawn
    within ``pi`` of it, so bearings near ``+-pi`` (a robot right behind its
    leader) do not jump; the error of an angle is wrapped to ``[-pi, pi)``.
    """
    actual = log.formation[:, agent, index]
    desired = log.formation_desired[:, agent, index]
    if index in ANGLES:
        error = wrap_angle(actual - desired)
        desired = np.unwrap(desired)
        return desired + error, desired, error
    return actual, desired, actual - desired


def plot_paths(log: EpisodeLog) -> Figure:
    """Fig. 6: every robot's path, actual (solid) against desired (dashed).

    Filled triangles are the actual poses at the start and the end, hollow
    ones the desired poses; the leader's desired path is its reference.
    Obstacles (the ``paper`` garden) are hatched grey.
    """
    figure = _figure(7.0, 6.0)
    ax = figure.add_subplot(1, 1, 1)
    draw_obstacles(ax, log.obstacles)
    for j in range(log.n_robots):
        colour = robot_colour(j)
        ax.plot(log.desired[:, j, 0], log.desired[:, j, 1], "--", color=colour, lw=1.0)
        ax.plot(
            log.poses[:, j, 0],
            log.poses[:, j, 1],
            "-",
            color=colour,
            lw=1.6,
            label=f"R{j + 1}",
        )
        for k in (0, -1):
            robot_marker(ax, log.poses[k, j], colour, size=0.22)
            robot_marker(ax, log.desired[k, j], colour, size=0.22, filled=False)
    ax.plot([], [], "k-", label="actual")
    ax.plot([], [], "k--", lw=1.0, label="desired")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.margins(0.08)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(
        f"Fig. 6: paths, {log.policy} on {log.scenario} "
        "(triangles: start and end poses; hollow: desired)",
        fontsize=9,
    )
    return figure


def _formation_figure(log: EpisodeLog, errors: bool) -> Figure:
    panels = _panels(log)
    figure = _figure(9.5, 2.8 * max(len(panels), 1))
    for row, (a, j, title, indices) in enumerate(panels):
        ax = figure.add_subplot(len(panels), 1, row + 1)
        labels = formation_labels(log.leaders, j)
        for index in indices:
            actual, desired, error = formation_series(log, a, index)
            colour = PARAMETER_STYLE[index]
            unit = "rad" if index in ANGLES else "m"
            if errors:
                ax.plot(
                    log.time, error, color=colour, label=f"{labels[index]} ({unit})"
                )
            else:
                ax.plot(
                    log.time, actual, color=colour, label=f"{labels[index]} ({unit})"
                )
                ax.plot(log.time, desired, "--", color=colour, lw=1.0)
        if errors:
            ax.axhline(0.0, color="k", lw=0.6)
        else:
            ax.plot([], [], "k-", label="actual")
            ax.plot([], [], "k--", lw=1.0, label="desired")
        ax.set_title(title + (" (actual - desired)" if errors else ""), fontsize=9)
        ax.set_ylabel("error (m, rad)" if errors else "m, rad")
        ax.grid(True, alpha=0.3)
        # Beside the axes, where it covers no curve.
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
        if row == len(panels) - 1:
            ax.set_xlabel("t (s)")
    return figure


def plot_formation(log: EpisodeLog) -> Figure:
    """Fig. 7: the SBOC and SSOC conditions, actual (solid) and desired (dashed).

    One panel per follower: ``l_ij, psi_ij, beta_ij`` for SBOC, ``l_ij, l_kj,
    beta_ij`` for SSOC (the paper's ``l12, psi12, beta12`` and ``l13, l23,
    beta13``).
    """
    return _formation_figure(log, errors=False)


def plot_formation_errors(log: EpisodeLog) -> Figure:
    """Fig. 8: the errors (actual - desired) of the parameters of Fig. 7."""
    return _formation_figure(log, errors=True)


def save_figures(
    log: EpisodeLog, directory: str | Path, dpi: int = 110
) -> dict[str, Path]:
    """Draw Figs. 6-8 of ``log`` into ``directory`` (names in ``FIGURE_FILES``)."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    drawn = {
        "fig6": plot_paths(log),
        "fig7": plot_formation(log),
        "fig8": plot_formation_errors(log),
    }
    paths = {}
    for key, figure in drawn.items():
        path = out / FIGURE_FILES[key]
        with atomic_path(path) as tmp:
            figure.savefig(tmp, dpi=dpi, metadata={"Software": None})
        paths[key] = path
    return paths


def animate(
    log: EpisodeLog,
    path: str | Path,
    *,
    fps: int = 10,
    max_frames: int = 150,
    dpi: int = 72,
) -> Path:
    """Write the episode as an animation: ``.gif`` (pillow) or ``.mp4``.

    Each frame shows the paths so far, the robots (filled) and their desired
    poses (hollow). Frames are taken every ``ceil(K / max_frames)`` steps.
    MP4 needs imageio with its ffmpeg plugin (the ``video`` extra).

    Returns:
        The path written.
    """
    target = Path(path)
    suffix = target.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animation must be .gif or .mp4, got {target.name!r}")
    steps = log.time.shape[0]
    stride = max(1, int(np.ceil(steps / max_frames)))
    frames = list(range(0, steps, stride))
    if frames[-1] != steps - 1:
        frames.append(steps - 1)
    images = _frames(log, frames, dpi, speed=stride * log.dt * fps)
    with atomic_path(target) as tmp:
        if suffix == ".gif":
            _write_gif(images, tmp, fps)
        else:
            _write_mp4(images, tmp, fps)
    return target


def _frames(
    log: EpisodeLog, frames: list[int], dpi: int, speed: float
) -> list[np.ndarray]:
    """Render the frames by blitting: the axes once, then only the moving parts."""
    figure = _figure(6.0, 5.0, constrained=False)
    figure.set_dpi(dpi)
    figure.subplots_adjust(left=0.12, right=0.97, bottom=0.1, top=0.93)
    ax = figure.add_subplot(1, 1, 1)
    points = np.concatenate(
        (log.poses[..., :2].reshape(-1, 2), log.desired[..., :2].reshape(-1, 2))
    )
    low, high = points.min(0), points.max(0)
    centre, half = 0.5 * (low + high), 0.5 * float(np.max(high - low)) + 0.6
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    draw_obstacles(ax, log.obstacles)
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{log.policy} on {log.scenario} (x{speed:.3g}; solid: actual, hollow and "
        "dashed: desired)",
        fontsize=9,
    )
    colours = [robot_colour(j) for j in range(log.n_robots)]
    desired = [
        ax.plot([], [], "--", color=c, lw=0.8, animated=True)[0] for c in colours
    ]
    actual = [ax.plot([], [], color=c, animated=True)[0] for c in colours]
    clock = ax.text(0.02, 0.96, "", transform=ax.transAxes, animated=True)
    canvas: Any = figure.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(figure.bbox)
    images = []
    for k in frames:
        canvas.restore_region(background)
        for j, colour in enumerate(colours):
            desired[j].set_data(log.desired[: k + 1, j, 0], log.desired[: k + 1, j, 1])
            actual[j].set_data(log.poses[: k + 1, j, 0], log.poses[: k + 1, j, 1])
            ax.draw_artist(desired[j])
            ax.draw_artist(actual[j])
            robot_marker(ax, log.desired[k, j], colour, size=0.22, filled=False)
            robot_marker(ax, log.poses[k, j], colour, size=0.22)
        for patch in list(ax.patches):
            ax.draw_artist(patch)
            patch.remove()
        clock.set_text(f"t = {log.time[k]:5.1f} s")
        ax.draw_artist(clock)
        images.append(np.array(np.asarray(canvas.buffer_rgba())[..., :3]))
    return images


def _write_gif(images: list[np.ndarray], path: Path, fps: int) -> None:
    try:
        from PIL import Image
    except ImportError as error:  # pragma: no cover - depends on the install
        raise ImportError(
            "GIF animations need pillow: " + install_hint("plots")
        ) from error
    first, *rest = [Image.fromarray(image).quantize(colors=64) for image in images]
    first.save(
        path,
        save_all=True,
        append_images=rest,
        duration=int(round(1000 / fps)),
        loop=0,
        optimize=True,
    )


def _write_mp4(images: list[np.ndarray], path: Path, fps: int) -> None:
    try:
        import imageio.v2 as imageio

        writer: Any = imageio.get_writer(path, fps=fps, macro_block_size=1)
    except (ImportError, ValueError, RuntimeError) as error:
        raise ImportError(
            "MP4 animations need imageio with ffmpeg (the video extra): "
            f"{install_hint('video')} (or write a .gif): {error}"
        ) from error
    with writer:
        for image in images:
            writer.append_data(image)


def plot_j_distribution(
    costs: dict[str, list[float]], path: str | Path, dpi: int = 110
) -> Path:
    """Box plot of the total ``J`` per episode of every policy (log scale).

    Args:
        costs: Policy name to the total ``J`` of each held-out episode.
        path: The PNG to write.
        dpi: Resolution.
    """
    figure = _figure(3.0 + 1.1 * len(costs), 4.0)
    ax = figure.add_subplot(1, 1, 1)
    names = list(costs)
    data = [np.asarray(costs[n], dtype=np.float64) for n in names]
    boxes = ax.boxplot(data, tick_labels=names, showmeans=True)
    for k, values in enumerate(data, start=1):
        jitter = np.linspace(-0.15, 0.15, values.size) if values.size > 1 else [0.0]
        ax.plot(k + np.asarray(jitter), values, ".", color="0.5", ms=3, alpha=0.6)
    ax.legend(
        [boxes["medians"][0], boxes["means"][0], boxes["boxes"][0]],
        ["median", "mean", "quartiles (whiskers: 1.5 IQR)"],
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=7,
    )
    ax.set_yscale("log")
    ax.set_ylabel("J per episode (total over followers)")
    ax.set_title(f"J over {data[0].size if data else 0} held-out random episodes")
    ax.grid(True, axis="y", alpha=0.3)
    out = Path(path)
    with atomic_path(out) as tmp:
        figure.savefig(tmp, dpi=dpi, metadata={"Software": None})
    return out
