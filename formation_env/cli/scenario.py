"""``formation scenario``: check a scenario (file or name), or draw its references.

``formation scenario check FILE`` reads and checks a scenario file (every
field, then the references against the limits (22)) and prints a summary;
``formation scenario show FILE --out DIR`` also draws the reference paths
with the formation at a few times (``paths.png``), the desired formation
parameters over time (``formation.png``) and the margin to the limits
(``limits.png``). ``scenario_type`` is the argparse type of every
``--scenario``: a registered name or a scenario file.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ..config import check_dt
from ..extras import install_hint
from ..model.unicycle import PAPER_LIMITS, InputLimits
from ..scenarios.builtin import SCENARIOS, get_scenario, is_scenario_file
from ..scenarios.reference import ReferenceTable
from ..scenarios.scenario import Scenario
from ..storage.files import atomic_path
from .arguments import integer_type
from .common import OUT_RULE, check_out, inputs_of, staged_out

SHOW_COMMAND = "formation scenario show"
"""The command that marks ``formation scenario show``'s outputs."""

SCENARIO_HELP = f"a scenario: one of {', '.join(SCENARIOS)}, or a scenario file (.yaml)"


def scenario_type(text: str) -> str:
    """An argparse type: a registered scenario name or an existing scenario file."""
    if text in SCENARIOS:
        return text
    if is_scenario_file(text):
        if not Path(text).exists():  # a FIFO or device: refused when read
            raise argparse.ArgumentTypeError(f"no scenario file {text!r}")
        return text
    raise argparse.ArgumentTypeError(
        f"unknown scenario {text!r}; expected one of {', '.join(SCENARIOS)} or a "
        "scenario file (.yaml)"
    )


def scenario_label(name: str) -> str:
    """A name for output paths: the scenario, or the file's stem."""
    return Path(name).stem if is_scenario_file(name) else name


def add_scenario_parser(commands: Any) -> None:
    """Add ``formation scenario {check,show}`` to the subcommands."""
    sc = commands.add_parser(
        "scenario",
        help="check a scenario file, or draw its references",
        description="Check a scenario (a file or a registered name): every "
        "field, then the references against the input limits (22). 'show' also "
        "draws paths.png (reference paths, the formation every few seconds), "
        "formation.png (the desired l, psi, beta of every follower) and "
        "limits.png (each robot's v_r and omega_r as a fraction of its limit).",
    )
    actions = sc.add_subparsers(dest="action", required=True, metavar="ACTION")
    for action, text in (("check", "validate only"), ("show", "validate and draw")):
        sub = actions.add_parser(action, help=text, description=text)
        sub.add_argument("file", metavar="FILE", help=SCENARIO_HELP)
        sub.add_argument(
            "--dt", type=float, default=0.1, help="control period, s (default 0.1)"
        )
        sub.add_argument(
            "--seed",
            type=integer_type(0),
            default=0,
            help="seed of a randomized scenario",
        )
        if action == "show":
            sub.add_argument(
                "--out",
                type=Path,
                required=True,
                metavar="DIR",
                help=f"output directory: {OUT_RULE}",
            )


def build(
    name: str, dt: float, seed: int = 0, limits: InputLimits = PAPER_LIMITS
) -> Scenario:
    """The scenario ``name`` (a file or a registered name), checked against (22)."""
    spec = get_scenario(name)
    scenario = spec.build(np.random.default_rng(seed), {}, dt, limits)
    scenario.reference(dt, limits)
    return scenario


def summary(scenario: Scenario, dt: float, limits: InputLimits = PAPER_LIMITS) -> str:
    """A few lines about a checked scenario."""
    table = scenario.reference(dt, limits)
    graph = ", ".join(
        f"R{j + 1}: {'SSOC' if len(lead) == 2 else 'SBOC'} on "
        + "+".join(f"R{i + 1}" for i in lead)
        for j, lead in enumerate(scenario.graph.leaders)
        if lead
    )
    space, time = scenario.fitted
    lines = [
        f"{scenario.name}: {scenario.n_robots} robots, {scenario.duration:.1f} s, "
        f"{len(table.time) - 1} steps of {dt:g} s",  # the table has t = 0 too
        f"graph: {graph}",
        f"shapes: {scenario.schedule.initial}"
        + "".join(
            f" -> {s.shape} ({s.start:g}-{s.end:g} s)"
            for s in scenario.schedule.switches
        ),
        f"peak v_r {table.v_r.max():.3f} m/s (v_max {limits.v_max}), "
        f"lowest v_r {table.v_r.min():.3f} m/s, peak |omega_r| "
        f"{np.abs(table.omega_r).max():.3f} rad/s (omega_max {limits.omega_max})",
    ]
    if (space, time) != (1.0, 1.0):
        lines.append(f"fitted to (22): path x{space:.3f} in space, speed x{time:.3f}")
    lines.append("OK: respects the input limits (22)")
    return "\n".join(lines)


def scenario_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Run ``formation scenario check|show``."""
    try:
        check_dt(args.dt, "--dt")
    except ValueError as error:
        parser.error(str(error))
    try:
        scenario_type(args.file)
        scenario = build(args.file, args.dt, args.seed)
    except (ValueError, argparse.ArgumentTypeError) as error:
        print(f"formation scenario {args.action}: {error}")
        return 2
    if args.action == "show":
        inputs = inputs_of(scenarios=[args.file])
        check_out(parser, args.out, SHOW_COMMAND, inputs)
    print(summary(scenario, args.dt))
    if args.action == "show":
        with staged_out(parser, args.out, SHOW_COMMAND, inputs) as stage:
            written = save_scenario_figures(scenario, args.dt, stage)
        for path in written:
            print(f"wrote {args.out / path.relative_to(stage)}")
    return 0


# ------------------------------------------------------------------- drawing


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise SystemExit(
            "drawing needs matplotlib (the plots extra): " + install_hint("plots")
        ) from None
    return plt


def draw_paths(
    ax: Any, scenario: Scenario, table: ReferenceTable, every: float
) -> None:
    """Reference paths of every robot, and the formation every ``every`` s."""
    from ..render import robot_colour

    pose = table.pose
    for polygon in scenario.obstacles:
        ax.fill(polygon[:, 0], polygon[:, 1], color="0.85", zorder=0)
    for j in range(scenario.n_robots):
        ax.plot(
            pose[:, j, 0],
            pose[:, j, 1],
            color=robot_colour(j),
            lw=1.2,
            label=f"R{j + 1}",
        )
    step = max(1, int(round(every / (table.time[1] - table.time[0]))))
    for k in range(0, len(table.time), step):
        for j, lead in enumerate(scenario.graph.leaders):
            for i in lead:
                ax.plot(pose[k, [i, j], 0], pose[k, [i, j], 1], color="0.55", lw=0.6)
        ax.scatter(
            pose[k, :, 0],
            pose[k, :, 1],
            s=9,
            zorder=3,
            c=[robot_colour(j) for j in range(scenario.n_robots)],
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def save_scenario_figures(
    scenario: Scenario, dt: float, out: Path, limits: InputLimits = PAPER_LIMITS
) -> list[Path]:
    """Draw ``paths.png``, ``formation.png`` and ``limits.png`` into ``out``."""
    from ..render import robot_colour

    plt = _pyplot()
    table = scenario.reference(dt, limits)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    fig, ax = plt.subplots(figsize=(6.5, 6), constrained_layout=True)
    draw_paths(ax, scenario, table, every=10.0)
    ax.set_title(f"{scenario.name}: reference paths, formation every 10 s")
    ax.legend(fontsize=7, ncol=2)
    written.append(_save(fig, out / "paths.png"))

    followers = range(1, scenario.n_robots)
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True, constrained_layout=True)
    rows = (
        ("l_ij (m)", table.separation),
        ("psi_ij (rad)", table.bearing),
        ("beta_ij (rad)", table.deviation),
    )
    for ax, (label, values) in zip(axes, rows, strict=True):
        for j in followers:
            lead = scenario.graph.leaders[j]
            ax.plot(
                table.time,
                values[:, j],
                color=robot_colour(j),
                label=f"R{lead[0] + 1}->R{j + 1}",
            )
            if label.startswith("l") and len(lead) == 2:
                ax.plot(
                    table.time,
                    table.separation2[:, j],
                    "--",
                    color=robot_colour(j),
                    label=f"R{lead[1] + 1}->R{j + 1}",
                )
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"{scenario.name}: desired formation parameters")
    written.append(_save(fig, out / "formation.png"))

    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True, constrained_layout=True)
    for j in range(scenario.n_robots):
        axes[0].plot(
            table.time,
            table.v_r[:, j] / limits.v_max,
            color=robot_colour(j),
            label=f"R{j + 1}",
        )
        bound = np.where(table.omega_r[:, j] >= 0, limits.omega_max, -limits.omega_min)
        axes[1].plot(
            table.time, np.abs(table.omega_r[:, j]) / bound, color=robot_colour(j)
        )
    for ax, label in zip(axes, ("v_r / v_max", "|omega_r| / omega limit"), strict=True):
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7, ncol=4)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"{scenario.name}: margin to the input limits (22)")
    written.append(_save(fig, out / "limits.png"))
    return written


def _save(fig: Any, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, metadata={"Software": None})
    _pyplot().close(fig)
    return path
