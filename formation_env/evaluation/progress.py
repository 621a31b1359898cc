"""Progress bars (tqdm, when there is a terminal) and policy timing."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..model.unicycle import wrap_angle
from ..policy import as_policy


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, unit: str, enabled: bool, desc: str = "") -> Any:
    """A tqdm bar of ``total`` ``unit`` on stderr (a terminal), or a no-op.

    The bar is off when ``enabled`` is False, without tqdm, and when stderr is
    not a terminal.
    """
    if not enabled:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:
        return _NoBar()
    return tqdm(
        total=total, unit=unit, desc=desc, dynamic_ncols=True, leave=False, disable=None
    )


def time_per_step(
    policy: Any, n_agents: int = 3, steps: int = 300, seed: int = 0
) -> float:
    """Mean wall time (ms) of one control step of ``policy`` for ``n_agents``.

    The observations are random draws of plausible errors and reference
    velocities; a benchmark to print, not to assert on.
    """
    pol = as_policy(policy)
    rng = np.random.default_rng(seed)
    obs = np.empty((steps, n_agents, 5))
    obs[..., :2] = rng.normal(0.0, 0.5, (steps, n_agents, 2))
    obs[..., 2] = wrap_angle(rng.normal(0.0, 1.0, (steps, n_agents)))
    obs[..., 3] = rng.uniform(0.1, 0.5, (steps, n_agents))
    obs[..., 4] = rng.uniform(-0.3, 0.3, (steps, n_agents))
    pol.act(obs[0])  # warm up
    start = time.perf_counter()
    for k in range(steps):
        pol.act(obs[k])
    return 1e3 * (time.perf_counter() - start) / steps
