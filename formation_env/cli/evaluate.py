"""``formation evaluate``: policies over scenarios and seeds, a table of means."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ..env import FormationEnv
from ..evaluation import (
    POLICY_SPEC_HELP,
    evaluate,
    format_table,
    save_log,
    time_per_step,
    write_rows,
)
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
from .outputs import distinct_names, write_manifest
from .scenario import SCENARIO_HELP, scenario_type

MAX_SEEDS = 1_000_000
"""The most seeds ``formation evaluate`` runs per scenario."""

EVALUATE_COMMAND = "formation evaluate"
"""The command that marks ``formation evaluate``'s outputs."""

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
"""The columns ``formation evaluate`` prints (then safety metrics, ms/step)."""


def add_evaluate_parser(commands: Any) -> None:
    """Add ``formation evaluate`` to the subcommands."""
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
        type=scenario_type,
        metavar="S",
        help=f"scenarios, each {SCENARIO_HELP} (default paper)",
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
        help=f"output directory: {OUT_RULE} (default runs/evaluate)",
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
    add_episode_arguments(ev)


def evaluate_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation evaluate``."""
    if not 1 <= args.seeds <= MAX_SEEDS:
        parser.error(f"--seeds must be >= 1 and <= {MAX_SEEDS:,}, got {args.seeds}")
    inputs = inputs_of(args.policies, args.scenarios)
    check_out(parser, args.out, EVALUATE_COMMAND, inputs)
    check_options(parser, args.scenarios, dict(args.options))
    policies = {
        spec: resolve(parser, spec, args.trust_pickles)
        for spec in dict.fromkeys(args.policies)
    }
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    if args.seeds > 1:
        for scenario in args.scenarios:
            if not FormationEnv(scenario, **dict(args.options)).batch.seeded:
                print(
                    f"note: {scenario} draws nothing from the seed (no random "
                    f"start, scenario or noise): its {args.seeds} seeds run the "
                    "same episode (for a deterministic policy)"
                )
    try:  # holds --out's lock for its length, and replaces it whole
        with staged_out(parser, args.out, EVALUATE_COMMAND, inputs) as stage:
            result, summary, written = _evaluate_into(args, policies, seeds, stage)
    except EveryEpisodeFailed as failed:  # nothing to score: --out left as it was
        print(f"formation evaluate: error: {failed}", file=sys.stderr)
        return 1
    written = [args.out / p.relative_to(stage) for p in written]
    for scenario in args.scenarios:
        env = FormationEnv(scenario, **dict(args.options))
        steps = env.batch.scenarios[0].num_steps(env.dt)
        if env.max_cycles is not None:
            steps = min(steps, env.max_cycles)
        note = settle_note(args.settle_time, steps * env.dt, scenario)
        if note:
            print(note)
    print(
        f"{len(policies)} policies x {len(args.scenarios)} scenarios x "
        f"{args.seeds} seeds; means over seeds (settling time over the settled ones):"
    )
    print(
        format_table(summary, [*SUMMARY_COLUMNS, *safety_columns(summary), "ms/step"])
    )
    if args.benchmark:
        print("\ntime per control step, 3 robots at once (benchmark):")
        for spec, policy in policies.items():
            print(f"  {spec}: {time_per_step(policy, n_agents=3):.3f} ms")
    print_files(written if len(written) <= 8 else written[:5] + [args.out / "logs"])
    for failure in result.failures:
        print(
            f"formation evaluate: {failure['policy']} on {failure['scenario']} "
            f"seed {failure['seed']} failed: {failure['error']}",
            file=sys.stderr,
        )
    return 1 if result.failures else 0


class EveryEpisodeFailed(Exception):
    """No episode ran to its end: the first one's error, for one line."""

    def __init__(self, failures: list[dict[str, Any]]) -> None:
        first = failures[0]
        cause = str(first["error"]).splitlines()[0] if first["error"] else "?"
        super().__init__(
            f"every episode failed ({len(failures)}), nothing to score; the first, "
            f"{first['policy']} on {first['scenario']} seed {first['seed']}: {cause}"
        )


def _evaluate_into(
    args: argparse.Namespace, policies: dict[str, Any], seeds: range, out: Path
) -> tuple[Any, list[dict[str, Any]], list[Path]]:
    """Run the episodes and write every file into ``out`` (the staging directory).

    Raises:
        EveryEpisodeFailed: no episode ran to its end (then nothing is written).
    """
    result = evaluate(
        policies,
        args.scenarios,
        seeds,
        dict(args.options),
        settle_time=args.settle_time,
        tolerance=args.tolerance,
        keep_logs=args.save_logs,
        progress=args.progress,
        keep_going=True,
    )
    if not result.rows:
        raise EveryEpisodeFailed(result.failures)
    summary = result.summary()
    for row in summary:
        row["ms/step"] = result.step_ms[row["policy"]]
    written = [
        *write_rows(result.rows, out / "metrics"),
        *write_rows(summary, out / "summary"),
    ]
    timing_path = atomic_write_text(
        out / "timing.json",
        json.dumps({"ms_per_control_step": result.step_ms}, indent=1),
    )
    written.append(timing_path)
    if result.logs:
        written.extend(save_logs(result.logs, out / "logs"))
    if result.failures:
        written.append(write_manifest(out / "failures.json", result.failures))
    return result, summary, written


def save_logs(logs: list[Any], directory: Path) -> list[Path]:
    """One log per (policy, scenario, seed) under ``directory``, and a manifest.

    File names come from ``distinct_names`` of the policy specs and scenario
    names, so none leaves ``directory`` and no two episodes share a file.
    """
    policies = distinct_names(log.policy for log in logs)
    scenarios = distinct_names(str(log.scenario) for log in logs)
    written: list[Path] = []
    manifest = []
    for log in logs:
        stem = f"{policies[log.policy]}_{scenarios[str(log.scenario)]}_{log.seed}"
        csv_path, json_path = save_log(log, directory / stem)
        written += [csv_path, json_path]
        manifest.append(
            {
                "policy": log.policy,
                "scenario": str(log.scenario),
                "seed": log.seed,
                "csv": csv_path.name,
                "json": json_path.name,
            }
        )
    written.append(write_manifest(directory / "manifest.json", manifest))
    return written
