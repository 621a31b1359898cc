"""Batched: ``BatchedFormationEnv`` formation-steps/s against VMAS ``navigation``.

For B in ``BATCH_SIZES`` (``paper``, 3 robots, auto-reset; the numba
kernels on one thread), and VMAS at the same ``num_envs`` (3 agents, CPU,
torch on one thread), with the ratio ours/theirs. At B = 4096 also MPE2
``simple_spread``'s single-env steps/s, measured in turns with ours (the
ratio is the target: absolute figures move between machines), and the
fraction of the flop-count limit (``limit``) that B = 4096 reaches.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from . import limit
from .measuring import (
    Figure,
    NotMeasured,
    Result,
    Run,
    Setup,
    line,
    paired_ratio,
    ratio_text,
    reason_of,
    say,
)

SECTION = "batched"
BATCH_SIZES = (1, 64, 1024, 4096)
RATIO_BATCH = 4096
"""The batch measured against MPE2's single env (and the limit)."""


def batched_setup(batch: int) -> Setup:
    """``BatchedFormationEnv`` formation-steps/s on ``paper`` (auto-reset on)."""

    def setup() -> tuple[Callable[[int], Any], float]:
        from formation_env.batch import BatchedFormationEnv

        env = BatchedFormationEnv(batch, "paper")
        env.reset(seed=0)
        low, high = env.limits.low, env.limits.high
        pool = np.random.default_rng(0).uniform(low, high, (8, batch, env.n_agents, 2))

        def step(i: int) -> None:
            env.step(pool[i & 7])

        return step, float(batch)

    return setup


def vmas_setup(torch: Any, vmas: Any, batch: int, max_steps: int) -> Setup:
    """VMAS ``navigation`` (3 agents, CPU) env-steps/s, resets included."""

    def setup() -> tuple[Callable[[int], Any], float]:
        torch.set_num_threads(1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = vmas.make_env(
                "navigation",
                num_envs=batch,
                device="cpu",
                continuous_actions=True,
                n_agents=3,
                max_steps=max_steps,
                seed=0,
            )
        env.reset()
        gen = torch.Generator().manual_seed(0)
        pool = torch.rand((8, 3, batch, 2), generator=gen) * 2.0 - 1.0

        def step(i: int) -> None:
            _, _, dones, _ = env.step(list(pool[i & 7]))
            if bool(dones.any()):
                for index in torch.nonzero(dones).flatten().tolist():
                    env.reset_at(index)

        return step, float(batch)

    return setup


def run(state: Run) -> None:
    """Measure and print the section; records ``batch{B}`` and ``vmas{B}``."""
    vmas = state.vmas
    say(
        "\nBatched (BatchedFormationEnv 'paper', 3 robots, auto-reset; "
        "numba kernels, one thread)"
    )
    say("  vs VMAS navigation (3 agents, CPU, torch 1 thread, max_steps 705)")
    for batch in BATCH_SIZES:
        setups = [("ours", batched_setup(batch))]
        if not isinstance(vmas, NotMeasured):
            setups.append(("vmas", vmas_setup(vmas[0], vmas[1], batch, 705)))
        if batch == RATIO_BATCH and not isinstance(state.mpe2, NotMeasured):
            from .single import mpe2_setup

            setups.append(("mpe2", mpe2_setup(state.mpe2[0])))
        out = state.measure(setups)
        rate = state.record(f"batch{batch}", f"batched B={batch}", out["ours"])
        line(f"B = {batch:>4d} formation-steps/s", rate, "formation-steps/s")
        if isinstance(rate, Figure):
            robots = Figure([3 * v for v in rate.values])
            line("         robot-steps/s", robots, "robot-steps/s")
        if isinstance(vmas, NotMeasured):
            peer_rate: Result = vmas
        else:
            peer_rate = state.record(f"vmas{batch}", f"VMAS B={batch}", out["vmas"])
        line(
            f"  VMAS num_envs = {batch:>4d}",
            peer_rate,
            "env-steps/s",
            ratio_text(paired_ratio(rate, peer_rate)),
        )
        if batch == RATIO_BATCH:
            mpe2_ratio(state, rate, out.get("mpe2"))
            limit_fraction(state, rate)


def mpe2_ratio(state: Run, rate: Result, mpe2: Result | None) -> None:
    """B = 4096 formation-steps/s over MPE2's single-env steps/s, in turns."""
    peer: Result = state.mpe2 if isinstance(state.mpe2, NotMeasured) else mpe2
    if peer is None:
        peer = NotMeasured("not run")
    peer = state.record("mpe2_at_batch", "MPE2 (in the batched section)", peer)
    ratio = state.record("batch/mpe2", "batched / MPE2", paired_ratio(rate, peer))
    line(
        "  MPE2 simple_spread, single env",
        peer,
        "steps/s",
        ratio_text(ratio),
    )


def limit_fraction(state: Run, rate: Result) -> None:
    """The flop-count limit of a ``paper`` step on this core, and B = 4096's share."""
    count = limit.total()
    say(
        f"  flop-count limit of a 'paper' formation-step: {count.flops} flops, "
        f"{count.divisions} divisions/square roots, {count.sin} sin, "
        f"{count.cos} cos, {count.sincos} sincos, {count.hypot} hypot "
        "(scripts/bench/limit.py)"
    )
    try:
        costs = limit.measure_costs()
    except Exception as error:  # reported, never substituted
        failed = NotMeasured(reason_of(error))
        state.record("limit_fraction", "flop-count limit", failed)
        return
    bound = limit.limit_rate(costs)
    say(
        f"    this core: peak {costs['flops'] / 1e9:.1f} GFLOP/s (vector FMA); "
        + ", ".join(
            f"{name} {1e9 * costs[name]:.1f} ns"
            for name in ("sin", "cos", "sincos", "hypot", "division", "sqrt")
        )
    )
    say(f"    limit {bound:,.0f} formation-steps/s ({3 * bound:,.0f} robot-steps/s)")
    fraction: Result = (
        Figure([v / bound for v in rate.values]) if isinstance(rate, Figure) else rate
    )
    state.record("limit_fraction", "fraction of the limit", fraction)
    if isinstance(fraction, Figure):
        say(
            f"    B = {RATIO_BATCH} reaches {100 * fraction.median:.0f}% of it "
            f"{fraction.spread('.0%')}"
        )
