"""Learned followers against the classical controllers under noise and delay.

::

    .venv/bin/python scripts/realism_comparison.py [--seeds 100]
        [--agents ppo gain-schedule] [--baselines rhlf rhlf-rh kanayama nmpc]
        [--conditions a b c] [--actuator 0.02] [--option KEY=VALUE] [--out FILE]

runs every classical controller and every given learned agent (any
``--policy`` spec: a shipped agent's name or an agent's folder) with the
harness (``formation_env.evaluation.evaluate``) on the held-out ``random``
seeds ``HELD_OUT_SEED_START .. + N - 1`` (the ones ``formation compare`` uses;
training never sees them) under each condition:

* ``a``: pose noise 0.02 (m, m, rad) and a measurement delay of 3 steps;
* ``b``: pose noise 0.02 and a delay of 5 steps;
* ``c``: condition ``a`` plus actuator noise ``(s, s)`` (m/s, rad/s),
  ``s`` = ``--actuator``.

Every policy runs the same episodes: the same seed gives the same path,
start poses and noise draws (the env's own generator). For each condition it
prints a markdown table: per learned agent and classical controller ``c``, the
median over seeds of ``J / J_c`` (total ``J`` (9) of the episode, ``R = 0``)
and the number of seeds where the ratio is below 1; then the mean (and
median) ``J`` of every policy.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.cli.arguments import parse_option
from formation_env.evaluation import evaluate
from formation_env.evaluation.comparison import HELD_OUT_SEED_START, total_j
from formation_env.evaluation.policies import resolve_policy
from formation_env.storage.files import atomic_write_text

BASELINES = ("rhlf", "rhlf-rh", "kanayama", "nmpc")
AGENTS = ("ppo", "gain-schedule")
NOISE = 0.02
ACTUATOR = 0.02


def conditions(actuator: float = ACTUATOR) -> dict[str, tuple[str, dict[str, Any]]]:
    """``key -> (label, env options)`` of the three conditions."""
    return {
        "a": ("pose noise 0.02, delay 3", {"pose_noise": NOISE, "delay": 3}),
        "b": ("pose noise 0.02, delay 5", {"pose_noise": NOISE, "delay": 5}),
        "c": (
            f"pose noise 0.02, delay 3, actuator noise {actuator:g}",
            {"pose_noise": NOISE, "delay": 3, "actuator_noise": actuator},
        ),
    }


def ratios(
    rows: Sequence[Mapping[str, Any]], policy: str, reference: str
) -> np.ndarray:
    """``J(policy) / J(reference)`` per seed, on the seeds both ran (sorted)."""
    mine = total_j(rows, policy)
    base = total_j(rows, reference)
    seeds = sorted(set(mine) & set(base))
    if not seeds:
        raise ValueError(f"{policy!r} and {reference!r} share no episode")
    return np.array([mine[s] / base[s] for s in seeds])


def measure(
    policies: Mapping[str, Any],
    seeds: Sequence[int],
    options: Mapping[str, Mapping[str, Any]],
) -> dict[str, tuple[list[dict[str, Any]], dict[str, float]]]:
    """``condition -> (rows, ms per step per policy)`` of ``evaluate`` on ``random``."""
    return {
        key: (result.rows, result.step_ms)
        for key, opts in options.items()
        for result in [evaluate(policies, ["random"], seeds, dict(opts))]
    }


def markdown(
    label: str,
    rows: Sequence[Mapping[str, Any]],
    learned: Sequence[str],
    classical: Sequence[str],
    step_ms: Mapping[str, float] | None = None,
) -> str:
    """One condition's tables: the median ratios and the J of every policy."""
    n = len({int(r["seed"]) for r in rows})
    head = "| learned | " + " | ".join(f"vs `{c}`" for c in classical) + " |"
    lines = [
        f"**{label}** ({n} seeds): median of J / J_c (seeds below 1)",
        "",
        head,
        "|---|" + "---|" * len(classical),
    ]
    for agent in learned:
        cells = []
        for c in classical:
            r = ratios(rows, agent, c)
            cells.append(f"{np.median(r):.3f} ({int(np.sum(r < 1))}/{r.size})")
        lines.append(f"| `{agent}` | " + " | ".join(cells) + " |")
    lines += ["", "| policy | mean J | median J | ms per step |", "|---|---|---|---|"]
    for policy in [*classical, *learned]:
        j = np.array(list(total_j(rows, policy).values()))
        ms = (
            "-"
            if step_ms is None or policy not in step_ms
            else f"{step_ms[policy]:.2f}"
        )
        lines.append(f"| `{policy}` | {j.mean():.3f} | {np.median(j):.3f} | {ms} |")
    return "\n".join(lines)


def _agent(spec: str) -> tuple[str, str]:
    name, sep, path = spec.partition("=")
    if sep and name and path:
        return name, path
    return Path(spec.rstrip("/")).name or spec, spec


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100, help="held-out seeds (100)")
    parser.add_argument(
        "--agents",
        nargs="+",
        default=list(AGENTS),
        metavar="[NAME=]SPEC",
        help="learned agents: a --policy spec, optionally named (ppo gain-schedule)",
    )
    parser.add_argument(
        "--baselines", nargs="+", default=list(BASELINES), help="classical controllers"
    )
    parser.add_argument(
        "--conditions", nargs="+", default=["a", "b", "c"], choices=["a", "b", "c"]
    )
    parser.add_argument(
        "--actuator", type=float, default=ACTUATOR, help="actuator noise of c (0.02)"
    )
    parser.add_argument(
        "--option",
        dest="options",
        action="append",
        type=parse_option,
        default=[],
        metavar="KEY=VALUE",
        help="an extra env or scenario option for every condition",
    )
    parser.add_argument("--out", type=Path, help="also write the tables here")
    args = parser.parse_args(argv)
    if args.seeds < 1 or not args.actuator > 0:
        parser.error("--seeds must be >= 1 and --actuator > 0")
    agents = dict(_agent(a) for a in args.agents)
    if len(agents) != len(args.agents) or set(agents) & set(args.baselines):
        parser.error("the agents' names must differ from each other and the baselines")
    if len(set(args.baselines)) != len(args.baselines):
        parser.error("a baseline is named twice")
    policies = {b: resolve_policy(b) for b in args.baselines}
    policies.update({name: resolve_policy(spec) for name, spec in agents.items()})
    table = conditions(args.actuator)
    extra = dict(args.options)
    options = {k: {**table[k][1], **extra} for k in dict.fromkeys(args.conditions)}
    seeds = range(HELD_OUT_SEED_START, HELD_OUT_SEED_START + args.seeds)
    start = time.perf_counter()
    measured = measure(policies, seeds, options)
    seconds = time.perf_counter() - start
    parts = [
        markdown(table[k][0], rows, list(agents), args.baselines, ms)
        for k, (rows, ms) in measured.items()
    ]
    extra_text = "".join(f" {k}={v!r}" for k, v in extra.items())
    parts.append(
        f"(`random` seeds {seeds.start}..{seeds.stop - 1}{extra_text}; {seconds:.0f} s)"
    )
    text = "\n\n".join(parts)
    print(text)
    if args.out is not None:
        atomic_write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
