"""``formation train``: PPO followers, by stable-baselines3 or Ray RLlib.

The trainers live in the ``agents`` package, which imports the core (and
``formation_env.cli.arguments``); this module names them by ``module:attribute``
strings and imports them only when the command is built or run, so the
``formation`` tools never import ``agents`` at module level.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import Any

from ..extras import install_hint
from ..reading import shorten
from .arguments import add_option_argument, integer_type
from .common import check_options
from .scenario import SCENARIO_HELP, scenario_type

RLLIB_ARGUMENTS = "agents.rllib:add_rllib_arguments"
"""Adds the RLlib backend's options to the ``train`` parser."""

RLLIB_TRAINING = "agents.rllib:run_rllib_training"
"""Runs ``formation train --backend rllib``: ``(args, parser) -> exit code``."""

SB3_TRAINING = "agents.training:train"
"""Trains with stable-baselines3 (``--backend sb3``); returns a training result."""

RH_RESIDUAL_TRAINING = "agents.rh_residual_training:train"
"""Trains ``--kind ppo-rh-residual`` (the residual over ``rhlf-rh``); the same
arguments and result as ``SB3_TRAINING``."""

GAIN_SCHEDULE_TRAINING = "agents.gain_schedule_training:train"
"""Trains ``--kind gain-schedule`` (the learned gain schedule of the RH-LF law:
distilled from ``rhlf-rh``, tuned on ``J`` by evolution strategies); the same
arguments and result as ``SB3_TRAINING``."""

MAX_TIMESTEPS = 10**12
"""The largest ``--timesteps`` (about a year of the fastest training)."""

TRAINERS = {
    "ppo-rh-residual": RH_RESIDUAL_TRAINING,
    "gain-schedule": GAIN_SCHEDULE_TRAINING,
}
"""The ``--kind``s with a trainer of their own (the others: ``SB3_TRAINING``)."""


def load_attribute(target: str) -> Any:
    """The attribute named by ``module:attribute``, its module imported now."""
    module_name, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module_name), attribute)


def add_train_parser(commands: Any) -> None:
    """Add ``formation train`` (with the RLlib backend's options)."""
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
        choices=("ppo", "ppo-residual", "ppo-rh-residual", "gain-schedule"),
        default=None,
        help="ppo: the network's output is the action; ppo-residual: a correction "
        "added to the RH-LF law; ppo-rh-residual: a correction added to rhlf-rh, "
        "the best validated snapshot kept (its config agents/config/"
        "rh-residual.yaml); gain-schedule: the RH-LF law with margins from a "
        "network distilled from rhlf-rh and tuned on J by evolution strategies, "
        "--timesteps capping its env steps (agents/config/gain-schedule.yaml) "
        "(default: the config's kind)",
    )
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
        "for sb3; for rllib, agent steps (or use --iterations)",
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
    load_attribute(RLLIB_ARGUMENTS)(tr)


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
        exit_code: int = load_attribute(RLLIB_TRAINING)(args, parser)
        return exit_code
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
    options = dict(args.options)
    check_options(parser, [args.scenario], options)
    try:
        train = load_attribute(TRAINERS.get(args.kind, SB3_TRAINING))
    except ImportError as error:
        parser.error(f"training needs the rl extra ({install_hint('rl')}): {error}")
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
