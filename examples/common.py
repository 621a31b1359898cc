"""What every client example shares: its command line and its result.

Each example trains on ``--scenario`` (``random`` by default, a new formation
and path every episode) and then drives the followers of ``paper`` (seed 0)
through ``formation_env.parallel_env`` with the trained actors' deterministic
actions. A follower's ``J`` is minus the sum of its rewards over that episode,
the paper's cost (9) with ``R = 0`` (``docs/env.md``, "Observation, action, reward").

The last line an example prints is ``RESULT {json}``: the client, its
version, the algorithm, the budget, the wall time and ``J`` per follower,
which ``tests/test_examples.py`` reads.
"""

from __future__ import annotations

import argparse
import json
import random
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

import formation_env

TRAIN_OPTIONS: dict[str, Any] = {"normalize_actions": True, "observation_bound": 5.0}
"""The env options of every example: actions in ``Box(-1, 1)`` (every client
here assumes a symmetric action box, and Tianshou's and AgileRL's policies
squash to it) and a finite observation Box (``observation_bound`` in m on
``x_e``, ``y_e``), which BenchMARL's and AgileRL's normalizers need."""

EVALUATION_SCENARIO = "paper"
EVALUATION_SEED = 0

Actor = Callable[[Mapping[str, np.ndarray]], Mapping[str, Any]]
"""Observations ``{agent: (5,)}`` to actions ``{agent: (2,)}`` in ``Box(-1, 1)``."""


def parse_args(
    description: str, timesteps: int, algorithms: Sequence[str] = ()
) -> argparse.Namespace:
    """The command line of an example: budget, seed, training scenario, algorithm."""
    parser = argparse.ArgumentParser(description=description)
    if algorithms:
        parser.add_argument(
            "--algorithm",
            choices=list(algorithms),
            default=algorithms[0],
            help=f"the client's algorithm (default {algorithms[0]})",
        )
    parser.add_argument(
        "--timesteps",
        type=int,
        default=timesteps,
        help=f"training budget in env steps (default {timesteps}: a smoke run)",
    )
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument(
        "--scenario",
        default="random",
        help="training scenario (default random); J is always measured on paper",
    )
    args = parser.parse_args()
    if args.timesteps <= 0:
        parser.error(f"--timesteps must be a positive integer, got {args.timesteps}")
    return args


def seed_everything(seed: int) -> None:
    """Seed Python's ``random``, numpy's global generator and torch.

    The clients draw from all three (replay-buffer and minibatch sampling,
    exploration noise, network initialisation); the envs are seeded apart,
    by their first ``reset(seed=...)``. One thread for torch: its sums are
    then split the same way on every run.
    """
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(1)


def follower_costs(
    actor: Actor,
    scenario: str = EVALUATION_SCENARIO,
    seed: int = EVALUATION_SEED,
    **options: Any,
) -> dict[str, float]:
    """``J`` of every follower over one episode of ``scenario`` driven by ``actor``.

    Args:
        actor: observations ``{agent: (5,)}`` to actions ``{agent: (2,)}``.
        scenario: the evaluation scenario (``paper``).
        seed: the episode's seed.
        **options: env options (default ``TRAIN_OPTIONS``).

    Returns:
        ``{agent: J}``, ``J`` = minus the sum of the agent's rewards.
    """
    env = formation_env.parallel_env(scenario, **(options or TRAIN_OPTIONS))
    observations, _ = env.reset(seed=seed)
    costs = dict.fromkeys(env.agents, 0.0)
    while env.agents:
        actions = actor(observations)
        observations, rewards, _, _, _ = env.step(dict(actions))
        for agent, reward in rewards.items():
            costs[agent] -= float(reward)
    env.close()
    return costs


def rhlf_costs() -> dict[str, float]:
    """``J`` of every follower on ``paper`` under the RH-LF law (14)/(23)."""

    def rhlf(observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {
            agent: formation_env.rhlf_feedback(observation).action
            for agent, observation in observations.items()
        }

    return follower_costs(rhlf, normalize_actions=False)


def report(
    client: str,
    version: str,
    algorithm: str,
    args: argparse.Namespace,
    seconds: float,
    costs: Mapping[str, float],
) -> dict[str, Any]:
    """Print the example's result (a readable line, then ``RESULT {json}``)."""
    result = {
        "client": client,
        "version": version,
        "algorithm": algorithm,
        "timesteps": args.timesteps,
        "train_scenario": args.scenario,
        "seed": args.seed,
        "train_seconds": round(seconds, 1),
        "J": {agent: round(cost, 4) for agent, cost in costs.items()},
        "J_total": round(sum(costs.values()), 4),
        "J_total_rhlf": round(sum(rhlf_costs().values()), 4),
    }
    per_follower = ", ".join(f"{a} {c:.3f}" for a, c in costs.items())
    print(
        f"{client} {version} {algorithm}: {args.timesteps} steps on "
        f"{args.scenario} in {seconds:.1f} s; J on {EVALUATION_SCENARIO}: "
        f"{per_follower}, total {result['J_total']:.3f} "
        f"(RH-LF: {result['J_total_rhlf']:.3f})"
    )
    print("RESULT " + json.dumps(result))
    return result


class Stopwatch:
    """Wall time of a block: ``with Stopwatch() as watch: ...; watch.seconds``."""

    def __enter__(self) -> Stopwatch:
        self._start = time.perf_counter()
        self.seconds = 0.0
        return self

    def __exit__(self, *exc: object) -> None:
        self.seconds = time.perf_counter() - self._start
