"""``formation train --backend rllib``: its options and the run from parsed arguments.

``formation train`` adds ``add_rllib_arguments`` to its parser and calls
``run_rllib_training``, which hands the parsed values to
``formation_env.agents.rllib.train_rllib`` (Ray is imported there, on use).
"""

from __future__ import annotations

import argparse
import sys

from ..agents.rllib.config import RLlibPPOConfig
from ..agents.rllib.env import POLICY_LAYOUTS
from ..agents.rllib.training import train_rllib
from ..agents.training import scenario_defaults
from .arguments import add_option_argument


def add_rllib_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--backend rllib`` options to the ``formation train`` parser.

    Adds ``--policies``, ``--num-env-runners``, ``--address``,
    ``--iterations``, ``--train-batch-size``, ``--checkpoint-every``,
    ``--num-cpus`` and, unless the parser has it, ``--option KEY=VALUE``;
    ``run_rllib_training`` reads them with the train command's
    ``--scenario``, ``--timesteps``, ``--out`` and ``--seed``.
    """
    group = parser.add_argument_group(
        "RLlib backend (--backend rllib; needs the rllib extra)"
    )
    group.add_argument(
        "--policies",
        choices=POLICY_LAYOUTS,
        default="shared",
        help="one policy shared by every follower, or one per follower "
        "(default shared)",
    )
    group.add_argument(
        "--num-env-runners",
        type=int,
        default=0,
        metavar="K",
        help="Ray actors that sample episodes (default 0: the driver samples)",
    )
    group.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="run on this Ray cluster: 'auto' (a cluster this node belongs to, "
        "started with `ray start`), HOST:6379, or ray://HOST:10001 (Ray Client, "
        "in the rllib extra); default: start a local Ray instance for the run",
    )
    group.add_argument(
        "--iterations",
        type=int,
        default=None,
        metavar="N",
        help="training iterations (with --timesteps too: the first reached)",
    )
    group.add_argument(
        "--train-batch-size",
        type=int,
        default=RLlibPPOConfig.train_batch_size,
        metavar="N",
        help=f"env steps per iteration (default {RLlibPPOConfig.train_batch_size})",
    )
    group.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="N",
        help="also save the checkpoint every N iterations (default: at the end)",
    )
    group.add_argument(
        "--num-cpus",
        type=int,
        default=None,
        metavar="N",
        help="CPUs of the local Ray instance (default: all; refused with "
        "--address: a cluster's nodes set theirs with `ray start --num-cpus`)",
    )
    if "--option" not in parser._option_string_actions:
        add_option_argument(
            group,
            "an env or scenario option, e.g. n_robots=4 (repeatable; default: "
            "the scenario_options of agents/config/SCENARIO.yaml, as for sb3)",
        )


def run_rllib_training(
    args: argparse.Namespace, parser: argparse.ArgumentParser | None = None
) -> int:
    """Run ``formation train --backend rllib`` from parsed arguments.

    Reads ``args.scenario``, ``args.out``, ``args.seed``, ``args.timesteps``,
    ``args.options`` (a list of ``(key, value)``), ``args.progress`` and
    ``args.command_line`` where the train parser has them, and the options of
    ``add_rllib_arguments``. Errors go to ``parser.error`` (exit 2) when a
    parser is given, else they are raised; Ctrl-C or SIGTERM is one line on
    stderr and exit 130 (a Ray cluster joined runs on).

    Returns:
        0 on success, 130 when interrupted.
    """
    scenario = getattr(args, "scenario", None) or "random"
    iterations = getattr(args, "iterations", None)
    timesteps = getattr(args, "timesteps", None)
    try:
        if iterations is None and timesteps is None:
            raise ValueError("--backend rllib needs --iterations or --timesteps")
        sb3_only = [
            flag
            for flag, name in (("--resume", "resume"), ("--config", "config"))
            if getattr(args, name, None)
        ]
        if getattr(args, "kind", None) not in (None, "ppo"):
            sb3_only.append("--kind")
        if sb3_only:
            raise ValueError(
                f"{', '.join(sb3_only)}: for --backend sb3 only (RLlib's options: "
                "--policies, --num-env-runners, --address, --iterations, "
                "--train-batch-size, --checkpoint-every)"
            )
        batch = int(getattr(args, "train_batch_size", RLlibPPOConfig.train_batch_size))
        ppo = RLlibPPOConfig(
            train_batch_size=batch,
            minibatch_size=min(RLlibPPOConfig.minibatch_size, batch),
        )
        options = {
            **scenario_defaults(scenario),
            **dict(getattr(args, "options", None) or []),
        }
        result = train_rllib(
            scenario=scenario,
            out=getattr(args, "out", None) or "runs/rllib",
            iterations=iterations,
            timesteps=timesteps,
            seed=getattr(args, "seed", 0) or 0,
            policies=getattr(args, "policies", "shared"),
            num_env_runners=getattr(args, "num_env_runners", 0),
            address=getattr(args, "address", None),
            env_options=options,
            ppo=ppo,
            checkpoint_every=getattr(args, "checkpoint_every", None),
            num_cpus=getattr(args, "num_cpus", None),
            command=getattr(args, "command_line", None),
            log=print if getattr(args, "progress", True) else None,
        )
    except KeyboardInterrupt as interrupted:  # RLlibTrainingInterrupted: one line
        if parser is None:
            raise
        print(f"formation train: {interrupted}", file=sys.stderr)
        return 130
    except (ImportError, ValueError, FileExistsError) as error:
        if parser is None:
            raise
        parser.error(str(error))
    except ConnectionError as error:  # the cluster lost during the run
        if parser is None:
            raise
        parser.error(f"lost the Ray cluster: {error}")
    except OSError as error:  # a read-only or full disk
        if parser is None:
            raise
        parser.error(f"cannot write --out {getattr(args, 'out', None)}: {error}")
    per_iteration = (
        result.seconds / result.iterations if result.iterations else float("nan")
    )
    print(
        f"trained {result.iterations} iterations ({result.agent_steps} agent steps) "
        f"in {result.seconds:.1f} s ({per_iteration:.2f} s/iteration); wrote "
        f"{result.out} (evaluate with: formation evaluate --policy {result.out} "
        "--trust-pickles: its checkpoint is a pickle, yours)"
    )
    return 0
