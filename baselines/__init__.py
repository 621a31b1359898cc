"""Baseline policies: the paper's RH-LF controller, Kanayama's law and NMPC.

All three have the policy interface of ``docs/policies.md``
(``formation_env.policy``): ``policy(observations)`` on
PettingZoo dicts and ``policy.act(obs)`` on arrays ``(..., 5) -> (..., 2)``
in physical units: the observation is the Kanayama error (5) and the
reference velocities, the action the inputs ``(v, omega)`` inside (22).
"""

from __future__ import annotations

from .kanayama import KanayamaGains, KanayamaPolicy, kanayama_law
from .nmpc import NMPCConfig, NMPCPolicy
from .receding_horizon import RecedingHorizonConfig, plan
from .rhlf import BRANCH_NAMES, RHLFPolicy, RHLFStep, in_terminal_region

__all__ = [
    "BRANCH_NAMES",
    "KanayamaGains",
    "KanayamaPolicy",
    "NMPCConfig",
    "NMPCPolicy",
    "RHLFPolicy",
    "RHLFStep",
    "RecedingHorizonConfig",
    "in_terminal_region",
    "kanayama_law",
    "plan",
]
