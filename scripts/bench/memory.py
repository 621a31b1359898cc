"""Memory: the peak traced allocation of a big batched env, and this process's peak."""

from __future__ import annotations

import resource
import tracemalloc

import numpy as np

from .measuring import Run, reason_of, say

SECTION = "memory"


def batched_memory(batch: int, steps: int) -> float:
    """Peak traced allocation (MB) of a ``B``-formation env over ``steps``."""
    from formation_env.batch import BatchedFormationEnv

    tracemalloc.start()
    try:
        env = BatchedFormationEnv(batch, "paper")
        env.reset(seed=0)
        actions = np.zeros((batch, env.n_agents, 2))
        for _ in range(steps):
            env.step(actions)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return peak / 1e6


def run(state: Run) -> None:
    """Measure and print the section (a failure is ``missing``)."""
    say("\nMemory")
    try:
        traced = f"{batched_memory(4096, 50):>14,.0f} MB (tracemalloc)"
    except Exception as error:
        traced = f"not measured: {reason_of(error)}"
        state.missing.append(f"memory: {reason_of(error)}")
    say(f"  {'BatchedFormationEnv B=4096, peak allocation':<44s} {traced}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    label = "peak resident memory of this process"
    say(f"  {label:<44s} {peak:>14,.0f} MB (ru_maxrss)")
