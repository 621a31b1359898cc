"""The ``formation`` command: run a policy with its figures, or evaluate policies.

``formation run`` runs one episode of a policy on a scenario and writes its
log, metrics, the paper's Figs. 6-8 and an animation, and compares it with
the baselines; ``formation evaluate`` scores policies over scenarios and
seeds and prints a table. See ``formation --help``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shlex
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..comparison import DEFAULT_POLICIES, HELD_OUT_SEED_START, compare, update_readme
from ..evaluation import (
    DEFAULT_SETTLE_TIME,
    DEFAULT_TOLERANCE,
    SAFETY_METRICS,
    EpisodeLog,
    episode_metrics,
    evaluate,
    format_table,
    run_episode,
    save_log,
    time_per_step,
    write_rows,
)
from ..files import atomic_write_text
from ..policy import BUILTIN_POLICIES, POLICY_SPEC_HELP, resolve_policy
from ..scenarios import SCENARIOS, list_scenarios
from .arguments import (
    add_option_argument,
    integer_type,
    number_type,
)
from .arguments import parse_option as parse_option


def _default_compared() -> tuple[str, ...]:
    """The baselines, and the shipped PPO agents where the rl extra is installed."""
    baselines = ("rhlf", "rhlf-rh", "kanayama")
    if importlib.util.find_spec("stable_baselines3") is None:
        return baselines
    return (*baselines, "ppo", "ppo-residual")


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

SUMMARY_COLUMNS = (
    "policy",
    "scenario",
    "robot",
    "episodes",
    "J",
    "rms_position_error",
    "max_position_error",
    "settling_time",
    "settled",
    "saturated_fraction",
    "min_distance",
)








def check_options(
    parser: argparse.ArgumentParser, scenarios: Sequence[str], options: dict[str, Any]
) -> None:
    """Refuse bad ``--option`` values before anything runs (or is written)."""
    from ..env import FormationEnv

    for scenario in scenarios:
        try:
            FormationEnv(scenario, **options)
        except (ValueError, TypeError) as error:
            parser.error(f"--option on scenario {scenario}: {error}")


def _check_out(parser: argparse.ArgumentParser, out: Path) -> None:
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out} is a file; give a directory (new or existing)")




def _common(parser: argparse.ArgumentParser) -> None:
    add_option_argument(
        parser,
        "an env or scenario option for every episode, e.g. n_robots=5 or "
        "leader=ideal; VALUE is a Python literal (repeatable)",
    )
    parser.add_argument(
        "--settle-time",
        type=number_type(positive=False),
        default=DEFAULT_SETTLE_TIME,
        metavar="S",
        help="RMS and max errors are scored from this time on, in s "
        f"(default {DEFAULT_SETTLE_TIME:g})",
    )
    parser.add_argument(
        "--tolerance",
        type=number_type(positive=True),
        default=DEFAULT_TOLERANCE,
        metavar="M",
        help="position error in m under which a follower counts as settled "
        f"(default {DEFAULT_TOLERANCE:g})",
    )
    parser.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        help="do not show progress bars (they need tqdm, the plots extra)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``formation``."""
    scenarios = ", ".join(
        f"{n} ({s.description.rstrip('.').replace('``', '')})"
        for n, s in SCENARIOS.items()
    )
    policies = "; ".join(f"{n}: {d}" for n, d in BUILTIN_POLICIES.items())
    parser = argparse.ArgumentParser(
        prog="formation",
        description="Leader-follower formation control (Chen, Sun, Yang, IFAC "
        "2008): run the RH-LF controller and other policies, draw the paper's "
        "figures, and evaluate policies on scenarios and seeds.",
        epilog=f"Policies -- {policies}. Scenarios -- {scenarios}.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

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
        choices=list_scenarios(),
        help="the scenario (default paper)",
    )
    run.add_argument(
        "--seed", type=integer_type(0), default=0, help="the env seed, >= 0 (default 0)"
    )
    run.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output directory (default runs/<scenario>)",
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
    _common(run)

    ev = commands.add_parser(
        "evaluate",
        help="score policies over scenarios and seeds, print a table",
        description="Run every policy on every scenario and seed. Writes to --out: "
        "metrics.csv/json (every episode, per follower and total), "
        "summary.csv/json (means over seeds) and timing.json (ms per control "
        "step); with --save-logs, every episode's log under logs/. The same "
        "seeds give the same numbers.",
    )
    ev.add_argument(
        "--policy",
        dest="policies",
        nargs="+",
        required=True,
        metavar="P",
        help=f"one or more policies: {POLICY_SPEC_HELP}",
    )
    ev.add_argument(
        "--scenarios",
        nargs="+",
        default=["paper"],
        choices=list_scenarios(),
        metavar="S",
        help=f"scenarios, from {', '.join(list_scenarios())} (default paper)",
    )
    ev.add_argument(
        "--seeds",
        type=int,
        default=1,
        metavar="N",
        help="number of seeds per scenario (default 1)",
    )
    ev.add_argument(
        "--seed-start",
        type=integer_type(0),
        default=0,
        metavar="K",
        help="the first seed: seeds K .. K+N-1 (default 0)",
    )
    ev.add_argument(
        "--out",
        type=Path,
        default=Path("runs/evaluate"),
        metavar="DIR",
        help="output directory (default runs/evaluate)",
    )
    ev.add_argument(
        "--save-logs", action="store_true", help="also write every episode's log"
    )
    ev.add_argument(
        "--benchmark",
        action="store_true",
        help="also time one control step of each policy for a 3-robot formation "
        "(3 observations at once, 300 steps) and print it",
    )
    _common(ev)
    _train_parser(commands)
    _compare_parser(commands)
    return parser


def _compare_parser(commands: Any) -> None:
    cp = commands.add_parser(
        "compare",
        help="RH-LF (both modes), Kanayama and the PPO agents on paper and "
        "held-out random seeds: a markdown table and plots",
        description="Run every policy on paper (seed 0) and on --seeds held-out "
        "random seeds (disjoint from every training seed). Writes to --out: "
        "comparison.md (per follower and total: J, RMS and max position error, "
        "effort, saturated fraction; J ratios to rhlf), paper/POLICY/fig6-8, "
        "j_distribution.png, paper_metrics and random_metrics (csv/json); with "
        "--readme, replaces the comparison block of that README.",
    )
    cp.add_argument(
        "--policy",
        dest="policies",
        nargs="+",
        default=list(DEFAULT_POLICIES),
        metavar="P",
        help=f"policies (default: {' '.join(DEFAULT_POLICIES)}); {POLICY_SPEC_HELP}",
    )
    cp.add_argument(
        "--seeds", type=int, default=100, metavar="N", help="held-out seeds (100)"
    )
    cp.add_argument(
        "--seed-start",
        type=integer_type(0),
        default=HELD_OUT_SEED_START,
        metavar="K",
        help=f"the first held-out seed (default {HELD_OUT_SEED_START})",
    )
    cp.add_argument(
        "--out",
        type=Path,
        default=Path("runs/compare"),
        metavar="DIR",
        help="output directory (default runs/compare)",
    )
    cp.add_argument(
        "--readme",
        type=Path,
        default=None,
        metavar="FILE",
        help="replace the block between the comparison markers of FILE",
    )
    cp.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        help="do not show progress bars",
    )


def compare_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation compare``."""
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    _check_out(parser, args.out)
    specs = list(dict.fromkeys(args.policies))
    if "rhlf" not in specs:
        specs.insert(0, "rhlf")
    policies = {spec: _resolve(parser, spec) for spec in specs}
    result = compare(
        policies,
        args.out,
        n_seeds=args.seeds,
        seed_start=args.seed_start,
        progress=args.progress,
    )
    print(result.markdown)
    if args.readme is not None:
        command = args.command_line
        note = f"Generated by `{command}`.\n\n"
        try:
            update_readme(args.readme, result.markdown, note)
        except (OSError, ValueError) as error:
            parser.error(str(error))
        result.files.append(args.readme)
    _print_files(result.files if len(result.files) <= 8 else [args.out])
    return 0


def _train_parser(commands: Any) -> None:
    tr = commands.add_parser(
        "train",
        help="train PPO followers (stable-baselines3) on the batched env",
        description="Train one PPO policy shared by every follower on the batched "
        "vector env. Writes to --out: model.zip and policy.json (load with "
        "--policy DIR or agents.load_policy), train.json (the command, seed and "
        "budget), checkpoints/ (every checkpoint_every steps: model with its "
        "optimizer, normalization statistics) and tensorboard/. --resume carries a "
        "killed run on from its last checkpoint to the same total. Hyperparameters "
        "come from agents/config/SCENARIO.yaml or --config.",
    )
    tr.add_argument(
        "--algo", choices=("ppo",), default="ppo", help="the algorithm (default ppo)"
    )
    tr.add_argument(
        "--backend",
        choices=("sb3", "rllib"),
        default="sb3",
        help="sb3: stable-baselines3 on the batched env (the rl extra); rllib: Ray "
        "RLlib's multi-agent PPO, locally or on a cluster (the rllib extra) "
        "(default sb3)",
    )
    tr.add_argument(
        "--kind",
        choices=("ppo", "ppo-residual"),
        default=None,
        help="ppo: the network's output is the action; ppo-residual: a correction "
        "added to the RH-LF law (default: the config's kind)",
    )
    tr.add_argument(
        "--scenario",
        default="random",
        choices=list_scenarios(),
        help="the training scenario (default random; paper is held out)",
    )
    tr.add_argument(
        "--timesteps",
        type=int,
        default=None,
        metavar="N",
        help="total env steps (one per follower slot and control step); required "
        "for sb3; for rllib, agent steps (or use --iterations)",
    )
    tr.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="output directory"
    )
    tr.add_argument(
        "--seed", type=integer_type(0), default=0, help="PPO and env seed (default 0)"
    )
    tr.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="a hyperparameter YAML file (default agents/config/SCENARIO.yaml)",
    )
    tr.add_argument(
        "--resume",
        action="store_true",
        help="carry on from the newest checkpoint in --out",
    )
    tr.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        help="do not show the progress bar",
    )
    from agents.rllib import add_rllib_arguments

    add_rllib_arguments(tr)


def train_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation train``."""
    if args.backend == "rllib":
        from agents.rllib import run_rllib_training

        return run_rllib_training(args, parser)
    if args.timesteps is None:
        parser.error("--timesteps is required (for --backend sb3)")
    if args.timesteps <= 0:
        parser.error(f"--timesteps must be a positive integer, got {args.timesteps}")
    try:
        from agents.training import train
    except ImportError as error:
        parser.error(
            f"training needs the rl extra (pip install 'formation-env[rl]'): {error}"
        )
    command = args.command_line
    try:
        result = train(
            args.scenario,
            args.timesteps,
            args.out,
            seed=args.seed,
            config=args.config,
            resume=args.resume,
            progress=args.progress,
            kind=args.kind,
            command=command,
        )
    except (ValueError, FileExistsError, FileNotFoundError) as error:
        parser.error(str(error))
    print(
        f"trained {result.timesteps} steps in {result.seconds:.1f} s "
        f"({result.timesteps / max(result.seconds, 1e-9):,.0f} steps/s); "
        f"wrote {result.out} (evaluate with: formation evaluate --policy {result.out})"
    )
    return 0


def _resolve(parser: argparse.ArgumentParser, spec: str) -> Any:
    try:
        return resolve_policy(spec)
    except ValueError as error:
        parser.error(str(error))


def _safety_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The safety metrics some row has (a safety radius, or obstacles)."""
    return [m for m in SAFETY_METRICS if any(m in row for row in rows)]


def _print_files(paths: Sequence[Path]) -> None:
    print("wrote:", ", ".join(str(p) for p in paths))


def run_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation run``."""
    out: Path = args.out or Path("runs") / args.scenario
    options = dict(args.options)
    _check_out(parser, out)
    check_options(parser, [args.scenario], options)
    policy = _resolve(parser, args.policy)
    specs = [args.policy] + [p for p in args.compare if p != args.policy]
    compared = {spec: _resolve(parser, spec) for spec in specs[1:]}
    logs: dict[str, EpisodeLog] = {}
    for spec in specs:
        logs[spec] = run_episode(
            policy if spec == args.policy else compared[spec],
            args.scenario,
            args.seed,
            options,
            name=spec,
            progress=args.progress,
        )
    log = logs[args.policy]
    rows = episode_metrics(log, args.settle_time, args.tolerance)
    written = [*save_log(log, out / "log"), *write_rows(rows, out / "metrics")]
    print(
        f"{args.policy} on {args.scenario} (seed {args.seed}): "
        f"{log.action.shape[0]} steps of {log.dt:g} s, "
        f"{1e3 * log.step_seconds:.3f} ms per control step"
    )
    print(format_table(rows, [*RUN_COLUMNS, *_safety_columns(rows)]))

    from ..plotting import animate, save_figures

    figures = save_figures(log, out)
    written.extend(figures.values())
    if args.figures_dir is not None:
        args.figures_dir.mkdir(parents=True, exist_ok=True)
        for path in figures.values():
            written.append(Path(shutil.copyfile(path, args.figures_dir / path.name)))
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
    _print_files(written)
    return 0


def evaluate_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation evaluate``."""
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    _check_out(parser, args.out)
    check_options(parser, args.scenarios, dict(args.options))
    policies = {spec: _resolve(parser, spec) for spec in dict.fromkeys(args.policies)}
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    result = evaluate(
        policies,
        args.scenarios,
        seeds,
        dict(args.options),
        settle_time=args.settle_time,
        tolerance=args.tolerance,
        keep_logs=args.save_logs,
        progress=args.progress,
    )
    summary = result.summary()
    for row in summary:
        row["ms/step"] = result.step_ms[row["policy"]]
    written = [
        *write_rows(result.rows, args.out / "metrics"),
        *write_rows(summary, args.out / "summary"),
    ]
    timing_path = atomic_write_text(
        args.out / "timing.json",
        json.dumps({"ms_per_control_step": result.step_ms}, indent=1),
    )
    written.append(timing_path)
    for log in result.logs:
        written.extend(
            save_log(log, args.out / "logs" / f"{log.policy}_{log.scenario}_{log.seed}")
        )
    print(
        f"{len(policies)} policies x {len(args.scenarios)} scenarios x "
        f"{args.seeds} seeds; means over seeds (settling time over the settled ones):"
    )
    print(
        format_table(summary, [*SUMMARY_COLUMNS, *_safety_columns(summary), "ms/step"])
    )
    if args.benchmark:
        print("\ntime per control step, 3 robots at once (benchmark):")
        for spec, policy in policies.items():
            print(f"  {spec}: {time_per_step(policy, n_agents=3):.3f} ms")
    _print_files(written if len(written) <= 8 else written[:5] + [args.out / "logs"])
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formation`` console script."""
    parser = build_parser()
    words = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(words)
    args.command_line = "formation " + " ".join(shlex.quote(w) for w in words)
    if args.command == "run":
        return run_command(args, parser)
    if args.command == "train":
        return train_command(args, parser)
    if args.command == "compare":
        return compare_command(args, parser)
    return evaluate_command(args, parser)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
