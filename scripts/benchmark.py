"""Throughput of the formation env, the batched simulator, RH-LF and PPO, vs peers.

One command (``make bench``)::

    .venv/bin/python scripts/benchmark.py [--quick] [--repeats K] [--seconds S]
        [--sections single,batched,gymnasium,render,rhlf,ppo,memory,soak]
        [--no-peers] [--no-ppo]

prints, on this machine, in one process (numpy and the numba kernels are
single-threaded; torch is set to one thread, also for the peers):

- ``FormationEnv`` steps/s on ``paper`` (random actions, resets included);
- batched formation-steps/s and robot-steps/s for B in 1, 64, 1024, 4096;
- ``rgb_array`` frames/s (numpy) against the env's steps/s, and against
  the matplotlib figure of the same state;
- RH-LF feedback-mode actions/s on batches of observations;
- SB3 PPO training env-steps/s on ``FormationVecEnv`` and the share of the
  training wall time spent in the env (by cProfile, and by a timer), with
  the training set-up (``prefetch``: the next episodes drawn in a worker
  process), over 16 rollouts (5 episodes of every formation, so that the
  auto-resets count as in a long run) after a first run of 16 rollouts
  from the first reset (whose share is printed too), and the worker's CPU
  time;
- the peak memory;
- MPE2 ``simple_spread`` (parallel, continuous, N=3; the newest
  ``simple_spread_vN`` that the installed mpe2 ships) and VMAS ``navigation``
  (3 agents, CPU) on the same settings, with the ratio ours/theirs;
- a soak (``--soak N``, 1,000,000 formation-steps by default, 20,000 with
  ``--quick``, 0 to skip): random, extreme and alternating-saturation actions
  over every scenario, with the realism options off and on, through
  ``BatchedFormationEnv`` (and a share through ``FormationEnv``), counting
  failures (an exception, a NaN or inf anywhere, a robot beyond
  ``SOAK_BOUND`` m);

and a table of the targets with the measured values.

Every rate is measured ``--repeats`` times (3 by default), our figure and its
peer's taken in turns, and printed as the median with the min-max over the
repeats; a ratio ours/theirs is taken per repeat (the two measured one after
the other) and printed the same way. The targets are judged on the medians.

Nothing is ever substituted for a measurement: the peers come from the
``bench`` extra, and a peer that does not
import or run, or a figure of ours that fails, is printed as not measured,
with the reason; every target that depends on it is NOT MEASURED, and the
script exits with status 1 (0 when every figure and target was measured,
whether the targets are met or not).

Each measured thing is a module of ``scripts/bench/`` (``single``,
``batched``, ``follower_vector``, ``render``, ``rhlf``, ``ppo``, ``memory``,
``soak``,
with ``measuring``, ``peers`` and ``targets``); this script parses the
options, loads the peers and runs the sections in order.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import subprocess
import sys
from typing import Any

# bench first: it puts numpy, the kernels and torch on one thread.
from bench import (
    batched,
    follower_vector,
    memory,
    ppo,
    render,
    rhlf,
    single,
    soak,
    targets,
)
from bench.measuring import NotMeasured, Run, cpu_share, reason_of, say
from bench.peers import load_mpe2, load_vmas

TIMED = (single, batched, follower_vector, render, rhlf, ppo)
"""The sections of rates, in order (then the CPU share of their loops)."""
UNTIMED = (memory, soak)
SECTIONS = tuple(section.SECTION for section in (*TIMED, *UNTIMED))


def tree_of_package() -> str:
    """Where ``formation_env`` is imported from, and that tree's commit."""
    spec = importlib.util.find_spec("formation_env")
    if spec is None or not spec.origin:
        return "formation_env: not found"
    path = os.path.abspath(spec.origin)
    root = os.path.dirname(os.path.dirname(path))
    text = f"formation_env from {path}"
    try:
        commit = subprocess.run(
            ["git", "-C", root, "log", "-1", "--format=%h %s"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        changed = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--", "formation_env"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.splitlines()
    except Exception:
        return text + " (not a git tree)"
    text += f"\n  tree at commit {commit[:72]}"
    if changed:
        text += f" (+ {len(changed)} uncommitted changes under formation_env/)"
    return text


def parse_sections(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = sorted(set(names) - set(SECTIONS))
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown section(s) {', '.join(unknown)}; "
            f"choose from {', '.join(SECTIONS)}"
        )
    return names


def arguments(argv: list[str] | None) -> argparse.Namespace:
    """The command line, checked (a bad value exits 2 with the reason)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="short runs (0.5 CPU-s per figure)"
    )
    parser.add_argument(
        "--seconds", type=float, default=None, help="CPU-s per figure and repeat"
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        metavar="K",
        help="measure every figure K times; print the median and min-max (3)",
    )
    parser.add_argument(
        "--sections",
        type=parse_sections,
        default=list(SECTIONS),
        metavar="LIST",
        help=f"comma-separated, from {','.join(SECTIONS)} (all)",
    )
    parser.add_argument("--no-peers", action="store_true", help="skip MPE2, VMAS")
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO run")
    parser.add_argument(
        "--soak",
        type=int,
        default=None,
        metavar="N",
        help="soak steps (default 1,000,000; 20,000 with --quick; 0 skips it)",
    )
    args = parser.parse_args(argv)
    if args.soak is not None and args.soak < 0:
        parser.error(f"--soak must be >= 0, got {args.soak}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.seconds is not None and args.seconds < 0:
        parser.error(f"--seconds must be >= 0, got {args.seconds}")
    return args


def load_peers(state: Run, sections: list[str], no_peers: bool) -> None:
    """The peers of the sections that run (never substituted), printed."""
    state.mpe2 = NotMeasured("not run (--sections)")
    state.vmas = NotMeasured("not run (--sections)")
    say("\nPeers")
    for key, section, name, loader in (
        ("mpe2", "single", "MPE2", load_mpe2),
        ("vmas", "batched", "VMAS", load_vmas),
    ):
        if section not in sections:
            continue
        peer: Any
        if no_peers:
            peer = NotMeasured("skipped (--no-peers)")
        else:
            try:
                peer = loader()
            except Exception as error:
                peer = NotMeasured(reason_of(error))
        if isinstance(peer, NotMeasured):
            say(f"  {name}: not measured: {peer}")
            state.missing.append(f"{name}: {peer}")
        else:
            say(f"  {name}: {peer[-1]}")
        setattr(state, key, peer)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark's sections; 0 when every figure and target was measured."""
    import numpy as np  # after bench: numpy on one thread (bench/__init__.py)

    args = arguments(argv)
    seconds = args.seconds if args.seconds is not None else 0.5 if args.quick else 1.5
    soak_steps = (
        args.soak if args.soak is not None else (20_000 if args.quick else 1_000_000)
    )
    skipped: dict[str, str] = {
        name: "not run (--sections)" for name in SECTIONS if name not in args.sections
    }
    if args.no_ppo:
        skipped.setdefault("ppo", "not run (--no-ppo)")
    if soak_steps == 0:
        skipped.setdefault("soak", "not run (--soak 0)")
    run = [name for name in SECTIONS if name not in skipped]
    state = Run(args.repeats, seconds, args.quick, soak_steps, skipped)
    cpu_share.clear()
    repeats = args.repeats

    say("formation_env benchmark")
    say(
        f"  python {platform.python_version()}, numpy {np.__version__}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"one process; {repeats} repeat{'s' if repeats != 1 else ''} of "
        f"{seconds:g} CPU-s per figure; rates per CPU second, median "
        "[min - max over the repeats]"
    )
    say(f"  {tree_of_package()}")
    say(f"  sections: {', '.join(run) or 'none'}")
    load_peers(state, run, args.no_peers)
    for section in TIMED:
        if section.SECTION in run:
            section.run(state)
    if cpu_share:
        say(
            f"\n  (this process had {100 * min(cpu_share):.0f}-"
            f"{100 * max(cpu_share):.0f}% of a core during the timed loops)"
        )
    for section in UNTIMED:
        if section.SECTION in run:
            section.run(state)
    return targets.report(state)


if __name__ == "__main__":
    sys.exit(main())
