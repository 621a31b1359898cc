"""Single env: ``FormationEnv`` steps/s on ``paper`` against MPE2 ``simple_spread``.

Both through the PettingZoo parallel API, random actions, resets included;
the ratio ours/theirs per repeat (measured in turns).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .measuring import (
    NotMeasured,
    Result,
    Run,
    Setup,
    line,
    package,
    paired_ratio,
    ratio_text,
    say,
)

SECTION = "single"


def parallel_env_loop(env: Any, low: Any, high: Any) -> Callable[[int], Any]:
    """Steps of a PettingZoo parallel env: uniform random actions in
    ``[low, high]`` from a pool, resets included."""
    env.reset(seed=0)
    agents = list(env.possible_agents)
    pool = np.random.default_rng(0).uniform(
        low, high, (4096, len(agents)) + np.shape(low)
    )
    pool = pool.astype(np.float32)

    def step(i: int) -> None:
        if not env.agents:
            env.reset()
        a = pool[i & 4095]
        env.step({agent: a[j] for j, agent in enumerate(agents)})

    return step


def formation_env_setup() -> tuple[Callable[[int], Any], float]:
    """``FormationEnv`` on ``paper``: random actions in the Box, resets included."""
    env = package().parallel_env("paper")
    return parallel_env_loop(env, env.limits.low, env.limits.high), 1.0


def mpe2_setup(module: Any) -> Setup:
    """MPE2 ``simple_spread`` (N=3, continuous), the same loop."""

    def setup() -> tuple[Callable[[int], Any], float]:
        env = module.parallel_env(N=3, continuous_actions=True)
        space = env.action_space(env.possible_agents[0])
        return parallel_env_loop(env, space.low, space.high), 1.0

    return setup


def run(state: Run) -> None:
    """Measure and print the section; records ``env``, ``mpe2``, ``env/mpe2``."""
    mpe2 = state.mpe2
    say("\nSingle env (PettingZoo parallel API, random actions, resets included)")
    setups: list[tuple[str, Setup]] = [("env", formation_env_setup)]
    if not isinstance(mpe2, NotMeasured):
        setups.append(("mpe2", mpe2_setup(mpe2[0])))
    out = state.measure(setups)
    ours = state.record("env", "FormationEnv 'paper'", out["env"])
    if isinstance(mpe2, NotMeasured):
        theirs: Result = mpe2
        state.results["mpe2"] = mpe2
    else:
        theirs = state.record("mpe2", "MPE2 simple_spread", out["mpe2"])
    state.results["env/mpe2"] = paired_ratio(ours, theirs)
    line("FormationEnv 'paper' (3 robots, 2 agents)", ours, "steps/s")
    name = "simple_spread"
    if not isinstance(mpe2, NotMeasured):
        name = mpe2[0].__name__.rpartition(".")[2]
    line(
        f"MPE2 {name} (N=3, continuous)",
        theirs,
        "steps/s",
        ratio_text(state.results["env/mpe2"]),
    )
