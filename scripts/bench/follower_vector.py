"""The Gymnasium face: ``Follower-v0``'s vector env against ``SyncVectorEnv`` of it.

``GYMNASIUM_COPIES`` copies of ``formation_env/Follower-v0`` on ``paper``,
the other robots on RH-LF, same-step autoreset; the ratio of the batched
vector env to Gymnasium's ``SyncVectorEnv`` of single envs, and the batched
vector env with next-step autoreset against itself with same-step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .measuring import Run, Setup, line, paired_ratio, ratio_text, say

SECTION = "gymnasium"

GYMNASIUM_COPIES = 1024
"""Copies of ``formation_env/Follower-v0`` in the vector-env figures."""


def follower_vector_setup(copies: int, sync: bool, mode: str = "SameStep") -> Setup:
    """``Follower-v0`` env-steps/s: its vector form, or ``SyncVectorEnv`` of it.

    ``mode``: the autoreset mode (``gymnasium.vector.AutoresetMode``'s value).
    """

    def setup() -> tuple[Callable[[int], Any], float]:
        from gymnasium.vector import AutoresetMode, SyncVectorEnv

        from formation_env.follower import FollowerEnv, FollowerVectorEnv

        if sync:
            env: Any = SyncVectorEnv(
                [lambda: FollowerEnv("paper") for _ in range(copies)],
                autoreset_mode=AutoresetMode(mode),
            )
        else:
            env = FollowerVectorEnv(copies, "paper", autoreset_mode=mode)
        env.reset(seed=0)
        low, high = env.single_action_space.low, env.single_action_space.high
        pool = np.random.default_rng(0).uniform(low, high, (8, copies, 2))
        pool = pool.astype(np.float32)

        def step(i: int) -> None:
            env.step(pool[i & 7])

        return step, float(copies)

    return setup


def run(state: Run) -> None:
    """Measure and print the section; records ``gym_vector``, ``gym_sync``, ratio."""
    copies = GYMNASIUM_COPIES
    say(
        f"\nGymnasium face (formation_env/Follower-v0 'paper', {copies} copies, "
        "the other robots on RH-LF; same-step autoreset)"
    )
    out = state.measure(
        [
            ("vector", follower_vector_setup(copies, sync=False)),
            ("sync", follower_vector_setup(copies, sync=True)),
            ("next", follower_vector_setup(copies, sync=False, mode="NextStep")),
        ]
    )
    vector_rate = state.record("gym_vector", "FollowerVectorEnv", out["vector"])
    next_rate = state.record("gym_vector_next", "FollowerVectorEnv next", out["next"])
    sync_rate = state.record("gym_sync", "SyncVectorEnv(FollowerEnv)", out["sync"])
    state.results["gym/sync"] = paired_ratio(vector_rate, sync_rate)
    line("FollowerVectorEnv (batched simulator)", vector_rate, "env-steps/s")
    line(
        "SyncVectorEnv of FollowerEnv",
        sync_rate,
        "env-steps/s",
        ratio_text(state.results["gym/sync"]),
    )
    state.results["gym/next"] = paired_ratio(next_rate, vector_rate)
    line(
        "FollowerVectorEnv, next-step autoreset",
        next_rate,
        "env-steps/s",
        ratio_text(state.results["gym/next"]).replace("theirs", "same-step"),
    )
