"""The distilled NMPC follower against the classical ones: J on paper, median J / J_c.

``python scripts/nmpc_distillation.py AGENT [AGENT ...] [--held-out K]
[--cache FILE]`` measures each trained agent (a directory, e.g. the output
of ``formation train --kind nmpc-distill``, or any agent
``formation_env.agents.load_policy`` reads) on ``paper`` (seed 0: ``J``
summed over the followers) and on the first ``K`` held-out ``random`` seeds
of ``formation compare`` (``HELD_OUT_SEED_START + k``; no trainer trains or
selects on them): the median per seed of ``J / J_c`` against ``nmpc``,
``rhlf-rh`` and ``kanayama``, with the seeds it wins. Every episode runs on
``BatchedFormationEnv`` (the same episodes and ``J`` as ``formation
compare``'s; ``nmpc`` pays 0.863 on ``paper`` here as there), each
follower's policy ``reset`` first. The classical controllers' ``J`` are
computed once and kept in ``--cache`` (``nmpc``: one ``NMPCPolicy`` per
episode, ``formation_env.agents.nmpc_distill_training.rollout``, a few
seconds per episode).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.agents import load_policy
from formation_env.agents.nmpc_distill_training import rollout
from formation_env.baselines import KanayamaPolicy, RHLFPolicy
from formation_env.batch import BatchedFormationEnv
from formation_env.evaluation.comparison import HELD_OUT_SEED_START
from formation_env.sim.batch_rollout import batch_rollout

CLASSICAL = ("nmpc", "rhlf-rh", "kanayama")


def episodes(policy: Any, scenario: str, seeds: list[int]) -> np.ndarray:
    """``J`` per seed of ``policy`` (reset first) on ``scenario``, all at once."""
    env = BatchedFormationEnv(len(seeds), scenario, [{}] * len(seeds), auto_reset=False)
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()
    return batch_rollout(policy.act, env, seeds).cost


def classical(path: Path, count: int) -> dict[str, Any]:
    """The classical controllers' ``J`` on ``paper`` and the held-out seeds."""
    if path.exists():
        cached = json.loads(path.read_text())
        if len(cached["seeds"]) >= count:
            return cached
    seeds = [HELD_OUT_SEED_START + k for k in range(count)]
    out: dict[str, Any] = {"seeds": seeds}
    for name, policy in (
        ("rhlf-rh", RHLFPolicy(mode="receding-horizon")),
        ("kanayama", KanayamaPolicy()),
    ):
        out[name] = {
            "paper": float(episodes(policy, "paper", [0])[0]),
            "random": episodes(policy, "random", seeds).tolist(),
        }
    paper = BatchedFormationEnv(1, "paper", [{}], auto_reset=False)
    held = BatchedFormationEnv(len(seeds), "random", [{}] * count, auto_reset=False)
    out["nmpc"] = {
        "paper": float(rollout(paper, [0], None, []).cost[0]),
        "random": rollout(held, seeds, None, []).cost.tolist(),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    return out


def measure(agent: str, base: dict[str, Any], count: int) -> dict[str, Any]:
    """``J`` on ``paper``; per classical controller the median ``J / J_c`` and wins."""
    policy = load_policy(agent)
    seeds = base["seeds"][:count]
    j = episodes(policy, "random", seeds)
    out: dict[str, Any] = {
        "agent": agent,
        "paper": round(float(episodes(policy, "paper", [0])[0]), 4),
        "held_out": count,
    }
    for name in CLASSICAL:
        ratio = j / np.array(base[name]["random"][:count])
        out[name] = {
            "median": round(float(np.median(ratio)), 4),
            "wins": int(np.sum(ratio < 1)),
        }
    return out


def main() -> None:
    """Measure every agent; print one line each (and the classical ones)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("agents", nargs="+")
    parser.add_argument("--held-out", type=int, default=20)
    parser.add_argument(
        "--cache", type=Path, default=Path("runs/nmpc_distillation_classical.json")
    )
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = parser.parse_args()
    if args.held_out < 1:
        parser.error(f"--held-out must be >= 1, got {args.held_out}")
    base = classical(args.cache, args.held_out)
    print(
        "J on paper: "
        + ", ".join(f"{name} {base[name]['paper']:.4f}" for name in CLASSICAL)
    )
    rows = []
    for agent in args.agents:
        row = measure(agent, base, args.held_out)
        rows.append(row)
        print(
            f"{agent}: J on paper {row['paper']:.4f}; median J / J_c over "
            f"{args.held_out} held-out seeds (wins): "
            + ", ".join(
                f"{name} {row[name]['median']:.3f} ({row[name]['wins']})"
                for name in CLASSICAL
            )
        )
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
