"""``formation dataset``: a Minari dataset of one follower under a policy."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

from formation_env import __version__

from ..evaluation.dataset import (
    DATASET_COMMAND,
    METADATA_KEY,
    OPTIMUM,
    RecordedEpisode,
    check_dataset_id,
    check_dataset_target,
    collect_episodes,
    make_follower_env,
    optimum_actor,
    policy_actor,
    require_minari,
    write_dataset,
)
from ..evaluation.policies import POLICY_SPEC_HELP
from ..model.symbolic import require_casadi
from ..scenarios.builtin import is_scenario_file
from ..storage.output_folder import OutputRefused
from .arguments import add_option_argument, integer_type
from .common import add_trust_argument, check_options, resolve
from .scenario import SCENARIO_HELP, scenario_label, scenario_type

MAX_EPISODES = 100_000
"""The most seeds one ``formation dataset`` records."""

PLAIN_NAME = re.compile(r"[-_A-Za-z0-9]+")
"""A policy or scenario name that can stand in a dataset id as it is."""


def add_dataset_parser(commands: Any) -> None:
    """Add ``formation dataset`` to the subcommands."""
    ds = commands.add_parser(
        "dataset",
        help="record a Minari dataset of one follower (Follower-v0) under a "
        "policy (the dataset extra)",
        description="Run formation_env/Follower-v0 on --scenario for --seeds "
        "seeds, the learner driven by --policy and the other robots by the RH-LF "
        "law (Follower-v0's default), and write every step (observation, action, "
        "reward, termination, truncation) as the Minari dataset --id under "
        "Minari's data path (MINARI_DATASETS_PATH, else ~/.minari/datasets), with "
        "the env's spec, so that minari.load_dataset(ID).recover_environment() "
        "makes the env again and replaying an episode's actions from its seed "
        "gives its rewards. An existing id is refused; --overwrite replaces one "
        "this command wrote, never another.",
    )
    ds.add_argument(
        "--policy",
        required=True,
        metavar="P",
        help=f"the learner's policy: {POLICY_SPEC_HELP}; or {OPTIMUM}: the "
        "learner's optimal inputs for each seed's episode, the least J it can "
        "pay behind its leader (IPOPT, the mpc extra; about 15 s per paper "
        "episode; a learner led by R1 alone)",
    )
    ds.add_argument(
        "--scenario",
        default="paper",
        type=scenario_type,
        metavar="S",
        help=f"{SCENARIO_HELP} (default paper)",
    )
    ds.add_argument(
        "--seeds",
        type=integer_type(1, MAX_EPISODES),
        default=10,
        metavar="N",
        help="number of episodes, one per seed (default 10)",
    )
    ds.add_argument(
        "--seed-start",
        type=integer_type(0),
        default=0,
        metavar="K",
        help="the first seed: seeds K .. K+N-1 (default 0)",
    )
    ds.add_argument(
        "--id",
        dest="dataset_id",
        metavar="ID",
        help="the Minari dataset id, (namespace/)name-vN (default "
        "formation_env/S/P-v0 for a scenario and policy given by name)",
    )
    ds.add_argument(
        "--learner",
        metavar="AGENT",
        help="the follower recorded (default Follower-v0's, the first follower, "
        "robot_2)",
    )
    ds.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the dataset --id if an earlier formation dataset wrote it",
    )
    add_trust_argument(ds)
    add_option_argument(
        ds,
        "an env or scenario option, e.g. max_cycles=100; VALUE is a Python "
        "literal (repeatable); recorded in the env spec",
    )


def default_id(policy: str, scenario: str) -> str | None:
    """``formation_env/S/P-v0``, or None when a name cannot stand in an id."""
    label = scenario_label(scenario)
    if PLAIN_NAME.fullmatch(policy) and PLAIN_NAME.fullmatch(label):
        return f"formation_env/{label}/{policy}-v0"
    return None


def _report(total: int) -> Any:
    done = [0]

    def report(episode: RecordedEpisode) -> None:
        done[0] += 1
        print(
            f"formation dataset: episode {done[0]}/{total} (seed {episode.seed}): "
            f"{len(episode.rewards)} steps, J {episode.cost:.6f}",
            file=sys.stderr,
            flush=True,
        )

    return report


def _progress(line: str) -> None:
    print(f"formation dataset: optimum: {line}", file=sys.stderr, flush=True)


def dataset_command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``formation dataset``."""
    try:
        require_minari()
    except ImportError as error:
        parser.error(str(error))
    dataset_id = args.dataset_id or default_id(args.policy, args.scenario)
    if dataset_id is None:
        parser.error(
            f"give --id: the policy {args.policy!r} or scenario {args.scenario!r} "
            "is not a plain name to make formation_env/S/P-v0 of"
        )
    options = dict(args.options)
    check_options(parser, [args.scenario], options)
    # a scenario file is recorded in the env spec by its absolute path
    scenario = (
        str(Path(args.scenario).resolve())
        if is_scenario_file(args.scenario)
        else args.scenario
    )
    try:
        check_dataset_id(dataset_id)
        check_dataset_target(dataset_id, args.overwrite)
        env = make_follower_env(scenario, options, args.learner)
    except (ValueError, OutputRefused) as error:
        parser.error(str(error))
    if args.policy == OPTIMUM:
        try:
            require_casadi()
        except ImportError as error:
            parser.error(str(error))
        start = optimum_actor(scenario, options, _progress)
    else:
        start = policy_actor(resolve(parser, args.policy, args.trust_pickles))
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    try:
        episodes = collect_episodes(env, start, seeds, _report(len(seeds)))
    except ValueError as error:
        parser.error(str(error))
    learner = env.unwrapped.learner  # type: ignore[attr-defined]
    description = (
        f"formation_env/Follower-v0 on {args.scenario}: {learner} driven by "
        f"{args.policy}, the other robots by the RH-LF law; seeds {seeds[0]}.."
        f"{seeds[-1]}"
    )
    metadata = {
        "algorithm_name": args.policy,
        "author": {"formation_env"},
        "description": description,
        "requirements": [f"formation-env=={__version__}"],
        METADATA_KEY: {
            "command": DATASET_COMMAND,
            "command_line": getattr(args, "command_line", DATASET_COMMAND),
            "version": __version__,
            "policy": args.policy,
            "scenario": args.scenario,
            "learner": learner,
            "seeds": seeds,
            "options": options,
        },
    }
    try:
        path = write_dataset(
            dataset_id, episodes, env, metadata, overwrite=args.overwrite
        )
    except OutputRefused as error:
        parser.error(str(error))
    except OSError as error:
        parser.error(f"cannot write the dataset {dataset_id}: {error}")
    steps = sum(len(e.rewards) for e in episodes)
    mean = sum(e.cost for e in episodes) / len(episodes)
    print(
        f"dataset {dataset_id}: {len(episodes)} episodes, {steps} steps of "
        f"{learner} under {args.policy} on {args.scenario}; mean J {mean:.6f}"
    )
    print(f"wrote: {path}")
    print(f"load it: minari.load_dataset({dataset_id!r})")
    return 0
