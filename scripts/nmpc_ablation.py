"""NMPC's ablation: J on ``paper``, the median J / J_rhlf-rh on held-out seeds, ms.

``python scripts/nmpc_ablation.py [--seeds N] [--first K] [--max-cycles M]
[CONFIG ...]`` runs ``formation_env.baselines.NMPCPolicy`` with each
``NMPCConfig`` given as JSON (``'{"terminal_time": null}'``; by default the
rows of ``docs/comparison.md``, "NMPC: what mattered") on ``paper`` (seed 0)
and on the held-out ``random`` seeds ``HELD_OUT_SEED_START + K ..`` (those
``formation compare`` uses), and prints, one line each: ``J`` on ``paper``
per follower and in total, the median over the seeds of ``J / J_rhlf-rh``
(``rhlf-rh`` run on the same episodes) with the seeds it wins, and the
wall and CPU milliseconds per 3-robot control step on ``paper`` (around
each ``act``; the first call, which builds the solver, not counted).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import formation_env
from formation_env.baselines import NMPCConfig, NMPCPolicy, RHLFPolicy
from formation_env.evaluation import run_episode
from formation_env.evaluation.comparison import HELD_OUT_SEED_START

ROWS = (
    {"reference_motion": "observed", "terminal_time": None, "rate_weight": 0.0},
    {"measured_jump": None, "terminal_time": None, "rate_weight": 0.0},
    {"measured_jump": None, "rate_weight": 0.0},
    {"reference_motion": "observed"},
    {"measured_jump": None},
    {},
)
"""The paper's problem, the changes one by one and together, the default."""


def episode_j(policy: object, scenario: str, seed: int, options: dict) -> float:
    """``J`` of one episode, summed over the followers."""
    log = run_episode(policy, scenario, seed, options)
    return float(np.sum(log.cost[1:, log.robots]) * log.dt)


def step_milliseconds(policy: NMPCPolicy) -> tuple[float, float]:
    """Wall and CPU ms per ``act`` on ``paper``, the first call left out."""
    env = formation_env.parallel_env(scenario="paper")
    observations, _ = env.reset(seed=0)
    policy.reset()
    wall = cpu = 0.0
    calls = 0
    while env.agents:
        obs = np.stack([observations[a] for a in env.agents]).astype(np.float64)
        start, start_cpu = time.perf_counter(), time.process_time()
        action = policy.act(obs)
        if calls:
            wall += time.perf_counter() - start
            cpu += time.process_time() - start_cpu
        calls += 1
        observations, *_ = env.step(dict(zip(env.agents, action, strict=True)))
    return 1e3 * wall / (calls - 1), 1e3 * cpu / (calls - 1)


def main() -> None:
    """Run every configuration and print its line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("configs", nargs="*", type=json.loads)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--first", type=int, default=0)
    parser.add_argument("--max-cycles", type=int, default=None)
    args = parser.parse_args()
    options = {"max_cycles": args.max_cycles} if args.max_cycles else {}
    seeds = [HELD_OUT_SEED_START + args.first + k for k in range(args.seeds)]
    reference = RHLFPolicy(mode="receding-horizon")
    baseline = [episode_j(reference, "random", s, options) for s in seeds]
    for row in args.configs or ROWS:
        policy = NMPCPolicy(NMPCConfig(**row))
        log = run_episode(policy, "paper", 0)
        per = np.sum(log.cost[1:, log.robots], axis=0) * log.dt
        ratios = np.array(
            [
                episode_j(policy, "random", s, options) / b
                for s, b in zip(seeds, baseline, strict=True)
            ]
        )
        wall, cpu = step_milliseconds(policy)
        median = f"{np.median(ratios):.3f}" if len(ratios) else "-"
        print(
            f"{json.dumps(row)}: J on paper {per.sum():.4f} "
            f"({', '.join(f'{x:.4f}' for x in per)}); median J / J_rhlf-rh "
            f"{median} over {len(seeds)} seeds, wins {int(np.sum(ratios < 1))}; "
            f"{wall:.2f} ms wall, {cpu:.2f} ms CPU per step",
            flush=True,
        )


if __name__ == "__main__":
    main()
