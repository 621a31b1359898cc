"""``formation run``: one episode with its log, metrics, figures and comparison."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from ..agents.kinds import KINDS
from ..evaluation import (
    POLICY_SPEC_HELP,
    EpisodeLog,
    episode_metrics,
    format_table,
    run_episode,
    save_log,
    write_rows,
)
from ..extras import install_hint, missing, require
from ..storage.files import atomic_write_text
from .arguments import integer_type
from .common import (
    OUT_RULE,
    add_episode_arguments,
    check_options,
    check_out,
    inputs_of,
    print_files,
    resolve,
    safety_columns,
    settle_note,
    staged_out,
)
from .scenario import SCENARIO_HELP, scenario_label, scenario_type

BASELINES_COMPARED = ("rhlf", "rhlf-rh", "kanayama")
"""The baselines ``formation run`` compares by default (``nmpc`` is slow)."""

LEFT_OUT = {kind.name: kind for kind in KINDS.values() if missing(*kind.needs)}
"""The shipped agents whose needs are missing here (then not compared)."""


def _default_compared() -> tuple[str, ...]:
    """The policies ``formation run`` compares by default.

    The baselines and the shipped agent of every kind (``formation_env.agents.kinds``)
    whose needs are installed.
    """
    return (*BASELINES_COMPARED, *(name for name in KINDS if name not in LEFT_OUT))


def left_out_note() -> str:
    """The line that says which shipped agents are not compared, and why."""
    modules = sorted({m for kind in LEFT_OUT.values() for m in missing(*kind.needs)})
    extras = sorted({kind.extra for kind in LEFT_OUT.values()})
    return (
        f"the shipped agents {', '.join(LEFT_OUT)} are left out of the comparison: "
        f"they need {', '.join(modules)} (the {', '.join(extras)} extra): "
        + "; ".join(install_hint(extra) for extra in extras)
    )


RUN_COMMAND = "formation run"
"""The command that marks ``formation run``'s outputs."""

COMPARED = _default_compared()
"""The policies ``formation run`` compares by default."""

RUN_COLUMNS = (
    "robot",
    "J",
    "rms_position_error",
    "max_position_error",
    "rms_heading_error",
    "settling_time",
    "effort",
    "saturated_fraction",
    "min_distance",
)
"""The metrics ``formation run`` prints (and the safety metrics the rows have)."""


def add_run_parser(commands: Any) -> None:
    """Add ``formation run`` to the subcommands."""
    run = commands.add_parser(
        "run",
        help="one episode: log, metrics, Figs. 6-8, animation, comparison",
        description="Run one episode of a policy on a scenario. Writes to --out: "
        "log.csv/json (every step), metrics.csv/json (per follower and total), "
        "fig6_paths.png, fig7_formation.png, fig8_formation_errors.png, an "
        "animation, comparison.csv/json (J of the compared policies) and "
        "timing.json; prints the metrics and the comparison.",
    )
    run.add_argument(
        "--policy",
        default="rhlf",
        metavar="P",
        help=f"{POLICY_SPEC_HELP} (default rhlf)",
    )
    run.add_argument(
        "--scenario",
        default="paper",
        type=scenario_type,
        metavar="S",
        help=f"{SCENARIO_HELP} (default paper)",
    )
    run.add_argument(
        "--seed", type=integer_type(0), default=0, help="the env seed, >= 0 (default 0)"
    )
    run.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"output directory: {OUT_RULE} (default runs/<scenario>)",
    )
    run.add_argument(
        "--compare",
        nargs="+",
        default=list(COMPARED),
        metavar="P",
        help="policies to compare with --policy on the same scenario and seed, J "
        f"per follower and total (default: {' '.join(COMPARED)})",
    )
    run.add_argument(
        "--no-compare",
        dest="compare",
        action="store_const",
        const=[],
        help="skip the comparison",
    )
    run.add_argument(
        "--figures-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="also copy the three figures here (e.g. docs/figures)",
    )
    run.add_argument(
        "--animation",
        choices=("gif", "mp4", "none"),
        default="gif",
        help="animation format: gif (pillow), mp4 (needs imageio-ffmpeg), or none "
        "(default gif)",
    )
    add_episode_arguments(run)


def check_run_extras(parser: argparse.ArgumentParser, animation: str) -> None:
    """Refuse to start when the figures or the animation cannot be written."""
    try:
        require("plots", "matplotlib", what="formation run's figures (Figs. 6-8)")
    except ImportError as error:
        parser.error(f"{error} (formation evaluate scores policies without them)")
    needs = {
        "gif": ("plots", ("matplotlib", "PIL")),
        "mp4": ("video", ("imageio", "imageio_ffmpeg")),
    }
    if animation in needs:
        extra, modules = needs[animation]
        try:
            require(extra, *modules, what=f"--animation {animation}")
        except ImportError as error:
            parser.error(f"{error} (or --animation none)")


def run_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation run``."""
    out: Path = args.out or Path("runs") / scenario_label(args.scenario)
    options = dict(args.options)
    specs = [args.policy] + [p for p in args.compare if p != args.policy]
    inputs = inputs_of(specs, [args.scenario])
    check_run_extras(parser, args.animation)  # before any work
    check_out(parser, out, RUN_COMMAND, inputs)
    check_options(parser, [args.scenario], options)
    if args.figures_dir is not None:
        check_figures_dir(parser, args.figures_dir, out)
    policy = resolve(parser, args.policy, args.trust_pickles)
    if LEFT_OUT and args.compare == list(COMPARED):
        print(left_out_note())
    compared = {spec: resolve(parser, spec, args.trust_pickles) for spec in specs[1:]}
    logs: dict[str, EpisodeLog] = {}
    # the run holds --out's lock for its length, and replaces it whole
    with staged_out(parser, out, RUN_COMMAND, inputs) as stage:
        for spec in specs:
            try:
                logs[spec] = run_episode(
                    policy if spec == args.policy else compared[spec],
                    args.scenario,
                    args.seed,
                    options,
                    name=spec,
                    progress=args.progress,
                )
            except ValueError as error:  # a bad action, named by the checks
                parser.error(
                    f"{spec} on {args.scenario} seed {args.seed} failed: {error}"
                )
        written = _write_run(args, logs, stage)
    shown = [out / p.relative_to(stage) for p in written]
    if args.figures_dir is not None:
        shown += copy_figures(parser, out, args.figures_dir)
    print_files(shown)
    return 0


def check_figures_dir(
    parser: argparse.ArgumentParser, figures: Path, out: Path
) -> None:
    """Refuse a ``--figures-dir`` that is a file, or ``--out`` or inside it."""
    if figures.exists() and not figures.is_dir():
        parser.error(f"--figures-dir {figures} is a file; give a directory")
    where = figures.resolve()
    if where == out.resolve() or out.resolve() in where.parents:
        parser.error(
            f"--figures-dir {figures} is --out {out} or inside it, which holds "
            "the figures already; give another folder, or leave it out"
        )


def copy_figures(
    parser: argparse.ArgumentParser, out: Path, figures: Path
) -> list[Path]:
    """Copy the three figures of ``out`` into ``figures``; the copies."""
    from ..evaluation.plotting import FIGURE_FILES

    try:
        figures.mkdir(parents=True, exist_ok=True)
        return [
            Path(shutil.copyfile(out / name, figures / name))
            for name in FIGURE_FILES.values()
        ]
    except OSError as error:
        parser.error(
            f"wrote --out {out}, but cannot copy its figures to --figures-dir "
            f"{figures}: {error}"
        )


def _write_run(
    args: argparse.Namespace, logs: dict[str, EpisodeLog], out: Path
) -> list[Path]:
    """Write the run's files into ``out`` (the staging directory); their paths."""
    specs = list(logs)
    log = logs[args.policy]
    note = settle_note(args.settle_time, float(log.time[-1]), args.scenario)
    if note:
        print(note)
    rows = episode_metrics(log, args.settle_time, args.tolerance)
    written = [*save_log(log, out / "log"), *write_rows(rows, out / "metrics")]
    print(
        f"{args.policy} on {args.scenario} (seed {args.seed}): "
        f"{log.action.shape[0]} steps of {log.dt:g} s, "
        f"{1e3 * log.step_seconds:.3f} ms per control step"
    )
    print(format_table(rows, [*RUN_COLUMNS, *safety_columns(rows)]))

    from ..evaluation.plotting import animate, save_figures

    figures = save_figures(log, out)
    written.extend(figures.values())
    if args.animation != "none":
        written.append(animate(log, out / f"animation.{args.animation}"))

    timing = {spec: 1e3 * lg.step_seconds for spec, lg in logs.items()}
    if args.compare:
        table = []
        for spec in specs:
            lg = logs[spec]
            metrics = episode_metrics(lg, args.settle_time, args.tolerance)
            entry: dict[str, Any] = {"policy": spec}
            entry.update({f"J {m['robot']}": m["J"] for m in metrics})
            entry["ms/step"] = timing[spec]
            table.append(entry)
        written.extend(write_rows(table, out / "comparison"))
        print(f"\ncomparison on {args.scenario} (J per follower and total):")
        print(format_table(table, list(table[0])))
    timing_path = atomic_write_text(
        out / "timing.json", json.dumps({"ms_per_control_step": timing}, indent=1)
    )
    written.append(timing_path)
    return written
