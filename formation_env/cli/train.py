"""``formation train``: trained followers, by stable-baselines3 or Ray RLlib.

The kinds of agent (``--kind``), their trainers and what each needs are the
table ``agents.kinds.KINDS``; a trainer's module (and torch) is imported
when the command runs. ``--backend rllib`` is ``formation_env.cli.rllib``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..agents.kinds import KINDS, get_kind
from ..storage.reading import shorten
from .arguments import add_option_argument, integer_type
from .common import check_options
from .rllib import add_rllib_arguments, run_rllib_training
from .scenario import SCENARIO_HELP, scenario_type

MAX_TIMESTEPS = 10**12
"""The largest ``--timesteps`` (about a year of the fastest training)."""


def kind_help() -> str:
    """What ``--kind`` takes: every kind of ``agents.kinds.KINDS``."""
    kinds = "; ".join(
        f"{kind.name}: {kind.summary}"
        + (f" (its recipe agents/config/{kind.recipe})" if kind.recipe else "")
        for kind in KINDS.values()
    )
    return f"{kinds} (default: the recipe's kind, else ppo)"


def add_train_parser(commands: Any) -> None:
    """Add ``formation train`` (with the RLlib backend's options)."""
    tr = commands.add_parser(
        "train",
        help="train a learned follower (--kind) on the batched env",
        description="Train one policy shared by every follower on the batched "
        f"env, of a kind of agent ({', '.join(KINDS)}). Writes to --out: "
        "policy.safetensors and policy.json (load with --policy DIR or "
        "formation_env.agents.load_policy), train.json (the command, seed and "
        "budget) and "
        "checkpoints/; for PPO also model.zip (the model with its optimizer) and "
        "tensorboard/, and --resume carries a killed run on from its last "
        "checkpoint to the same total. Hyperparameters come from --config, else "
        "the kind's recipe or agents/config/SCENARIO.yaml.",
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
    tr.add_argument("--kind", choices=tuple(KINDS), default=None, help=kind_help())
    tr.add_argument(
        "--scenario",
        default="random",
        type=scenario_type,
        metavar="S",
        help=f"the training scenario, {SCENARIO_HELP} (default random; paper is "
        "held out)",
    )
    tr.add_argument(
        "--timesteps",
        type=int,
        default=None,
        metavar="N",
        help="total env steps (one per follower slot and control step); required "
        "for sb3 (for gain-schedule, the cap of its evolution strategies' env "
        "steps, whole generations; its distillation is not counted); for rllib, "
        "agent steps (or use --iterations)",
    )
    tr.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="output directory: new, empty, or an earlier run's (--resume, "
        "--overwrite); a folder of yours or another command's output is refused",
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
        "--trust-pickles",
        action="store_true",
        help="let --resume load the run's checkpoints: they are pickles, which "
        "run code when loaded; only for runs you made",
    )
    tr.add_argument(
        "--overwrite",
        action="store_true",
        help="start over, deleting the files of the earlier run in --out (a folder "
        "formation train wrote; default: refuse)",
    )
    tr.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        help="do not show the progress bar",
    )
    add_option_argument(
        tr,
        "an env or scenario option for training, over the config's "
        "scenario_options, e.g. n_robots=4 or pose_noise=0.1 (repeatable)",
    )
    add_rllib_arguments(tr)


RLLIB_ONLY = (
    "policies",
    "num_env_runners",
    "address",
    "iterations",
    "train_batch_size",
    "checkpoint_every",
    "num_cpus",
)
"""The ``dest`` of the options that apply to ``--backend rllib`` only."""


def rllib_only_flags(
    args: argparse.Namespace, parser: argparse.ArgumentParser
) -> list[str]:
    """The RLlib-only options given (set to other than their defaults)."""
    flags = {a.dest: a.option_strings[0] for a in parser._actions if a.option_strings}
    return [
        flags[dest]
        for dest in RLLIB_ONLY
        if dest in flags and getattr(args, dest, None) != parser.get_default(dest)
    ]


def train_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation train``."""
    if args.backend == "rllib":
        return run_rllib_training(args, parser)
    if args.timesteps is None:
        parser.error("--timesteps is required (for --backend sb3)")
    if not 0 < args.timesteps <= MAX_TIMESTEPS:
        parser.error(
            f"--timesteps must be a positive integer of at most {MAX_TIMESTEPS:,}, "
            f"got {shorten(args.timesteps)}"
        )
    ignored = rllib_only_flags(args, parser)
    if ignored:
        parser.error(f"{', '.join(ignored)}: for --backend rllib only")
    try:  # what the kind needs, before any work
        train = get_kind(args.kind or "ppo").trainer()
    except ImportError as error:
        parser.error(str(error))
    options = dict(args.options)
    check_options(parser, [args.scenario], options)
    command = args.command_line
    try:
        result = train(
            args.scenario,
            args.timesteps,
            args.out,
            seed=args.seed,
            config=args.config,
            resume=args.resume,
            trust_pickles=args.trust_pickles,
            overwrite=args.overwrite,
            progress=args.progress,
            kind=args.kind,
            scenario_options=options,
            command=command,
        )
    except KeyboardInterrupt as interrupted:  # TrainingInterrupted: one line
        print(f"formation train: {interrupted}", file=sys.stderr)
        return 130
    except (ValueError, FileExistsError, FileNotFoundError) as error:
        parser.error(str(error))
    except OSError as error:  # a read-only or full disk
        parser.error(f"cannot write --out {args.out}: {error}")
    print(
        f"trained {result.steps_this_run} steps in {result.seconds:.1f} s "
        f"({result.steps_this_run / max(result.seconds, 1e-9):,.0f} steps/s; "
        f"{result.timesteps} in all); wrote {result.out} (evaluate with: "
        f"formation evaluate --policy {result.out})"
    )
    return 0
