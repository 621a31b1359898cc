"""Whole episodes of an array policy on the batched env: ``J`` per seed.

``batch_rollout(act, env, seeds)`` runs one episode per formation of a
``BatchedFormationEnv`` (made with ``auto_reset=False``), formation ``b``
reset with ``seeds[b]``, all stepped at once, and returns the paper's cost
``J`` (9) of each (minus its return), the part of it from ``late_after``
seconds on and, if asked, every observation seen. ``episode_costs`` makes
the env too. The episodes are the ones ``parallel_env(scenario).reset(seed=s)``
draws; they must all have the same length (true of ``random``).

The trainers score candidates and validation seeds with it, and
``scripts/learning_curve.py`` the snapshots of a run.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from ..batch import BatchedFormationEnv
from ..config import split_options

ArrayAct = Callable[[np.ndarray], Any]
"""``act``: observations ``(N, 5)`` to physical actions ``(N, 2)``."""


class BatchRollout(NamedTuple):
    """What ``batch_rollout`` measured, per formation."""

    cost: np.ndarray
    """``(B,)`` the paper's ``J`` (9) of each episode."""
    late_cost: np.ndarray
    """``(B,)`` its part from ``late_after`` seconds on."""
    states: np.ndarray | None
    """``(steps * B * m, 5)`` every observation, if recorded."""
    steps: int
    """Env steps taken: one per follower and control step."""


def batch_rollout(
    act: ArrayAct,
    env: BatchedFormationEnv,
    seeds: Sequence[int],
    *,
    record: bool = False,
    late_after: float = 20.0,
) -> BatchRollout:
    """One episode of ``act`` per formation of ``env``, from ``seeds``.

    Args:
        act: Observations ``(N, 5)`` to actions ``(N, 2)``, all followers of
            all formations at once.
        env: A batched env with ``auto_reset=False`` and one formation per seed.
        seeds: The seed of each formation's episode.
        record: Keep every observation (``BatchRollout.states``).
        late_after: Where the late part of ``J`` starts, in seconds.

    Raises:
        ValueError: the episodes end at different steps.
    """
    late_step = round(late_after / env.dt)
    obs = env.reset(seed=list(seeds))
    total = np.zeros(env.num_formations)
    late = np.zeros(env.num_formations)
    seen = []
    count = 0
    while True:
        flat = np.asarray(obs, dtype=np.float64).reshape(-1, 5)
        if record:
            seen.append(flat)
        out = env.step(np.asarray(act(flat)).reshape(obs.shape[:-1] + (2,)))
        count += 1
        cost = -out.reward.sum(axis=1)
        total += cost
        if count > late_step:
            late += cost
        ended = out.truncated | out.terminated
        if ended.all():
            states = np.concatenate(seen) if record else None
            return BatchRollout(total, late, states, count * flat.shape[0])
        if ended.any():
            raise ValueError(
                "the episodes of a batch rollout must end at the same step; these "
                f"of seeds {list(seeds)[:3]}... do not"
            )
        obs = out.observation


def episode_costs(
    act: ArrayAct,
    seeds: Sequence[int],
    scenario: str = "random",
    options: Mapping[str, Any] | None = None,
) -> np.ndarray:
    """The paper's ``J`` (9) of ``act`` on each seed's episode of ``scenario``.

    ``options`` are env and scenario options (``formation_env.config``),
    as ``--option`` takes them.
    """
    env_options, scenario_options = split_options(dict(options or {}))
    env = BatchedFormationEnv(
        len(seeds), scenario, scenario_options, auto_reset=False, **env_options
    )
    try:
        return batch_rollout(act, env, seeds).cost
    finally:
        env.close()
