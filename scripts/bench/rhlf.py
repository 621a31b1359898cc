"""RH-LF: the feedback law's actions/s on batches of observations.

``rhlf_feedback`` (eq. 14, gains 23, the switch and the clipping) at the
batch sizes ``RHLF_BATCHES``, and ``baselines.RHLFPolicy("feedback").act``
with its input checks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .measuring import Run, Setup, line, say

SECTION = "rhlf"
RHLF_BATCHES = (8192, 65536, 1048576)


def observations(batch: int) -> Any:
    rng = np.random.default_rng(0)
    obs = np.empty((batch, 5))
    obs[:, :2] = rng.normal(0.0, 0.5, (batch, 2))
    obs[:, 2] = rng.uniform(-np.pi, np.pi, batch)
    obs[:, 3] = rng.uniform(0.1, 0.5, batch)
    obs[:, 4] = rng.uniform(-0.3, 0.3, batch)
    return obs


def rhlf_setup(batch: int) -> Setup:
    """RH-LF feedback law (eq. 14, gains 23, switch, clipping) actions/s."""

    def setup() -> tuple[Callable[[int], Any], float]:
        from formation_env.model.control import rhlf_feedback

        obs = observations(batch)
        return (lambda _: rhlf_feedback(obs)), float(batch)

    return setup


def rhlf_policy_setup(batch: int) -> Setup:
    """``baselines.RHLFPolicy("feedback").act`` (with its input checks)."""

    def setup() -> tuple[Callable[[int], Any], float]:
        from formation_env.baselines import RHLFPolicy

        policy = RHLFPolicy("feedback")
        obs = observations(batch)
        return (lambda _: policy.act(obs)), float(batch)

    return setup


def run(state: Run) -> None:
    """Measure and print the section; records ``rhlf{B}`` and ``policy8192``."""
    say("\nRH-LF feedback law (eq. 14, gains 23, switch, clipping), batched")
    setups = [(f"rhlf{batch}", rhlf_setup(batch)) for batch in RHLF_BATCHES]
    setups.append(("policy8192", rhlf_policy_setup(8192)))
    out = state.measure(setups)
    for batch in RHLF_BATCHES:
        label = f"rhlf_feedback, {batch:>7d} observations/call"
        figure = state.record(f"rhlf{batch}", label, out[f"rhlf{batch}"])
        line(label, figure, "actions/s")
    label = "RHLFPolicy('feedback').act, 8192/call"
    line(label, state.record("policy8192", label, out["policy8192"]), "actions/s")
