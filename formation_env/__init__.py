"""formation_env: leader-follower formations of unicycle robots as a PettingZoo env.

The system of Chen, Sun and Yang, "A Receding-Horizon Formation Tracking
Controller with Leader-Follower Strategies" (IFAC 2008).
"""

from __future__ import annotations

from typing import Any

from .env import FormationEnv
from .model.control import PAPER_GAINS, RHLFGains, rhlf_feedback
from .model.geometry import (
    formation_parameters,
    sboc_desired_pose,
    ssoc_desired_position,
)
from .model.tracking import (
    PAPER_WEIGHTS,
    CostWeights,
    error_dynamics,
    kanayama_error,
    stage_cost,
    terminal_cost,
)
from .model.unicycle import (
    PAPER_LIMITS,
    InputLimits,
    clip_action,
    unicycle_step,
    wrap_angle,
)
from .scenarios.builtin import SCENARIOS, Scenario, list_scenarios, scenario_options
from .scenarios.file import load_scenario
from .sim.simulator import FormationSimulator

__all__ = [
    "PAPER_GAINS",
    "PAPER_LIMITS",
    "PAPER_WEIGHTS",
    "SCENARIOS",
    "CostWeights",
    "FormationEnv",
    "FormationSimulator",
    "InputLimits",
    "RHLFGains",
    "Scenario",
    "clip_action",
    "env",
    "error_dynamics",
    "formation_parameters",
    "kanayama_error",
    "list_scenarios",
    "load_scenario",
    "parallel_env",
    "rhlf_feedback",
    "sboc_desired_pose",
    "scenario_options",
    "ssoc_desired_position",
    "stage_cost",
    "terminal_cost",
    "unicycle_step",
    "wrap_angle",
]

__version__ = "0.1.0"


def parallel_env(
    scenario: str = "paper", render_mode: str | None = None, **options: Any
) -> FormationEnv:
    """The formation env in PettingZoo's parallel form (see ``FormationEnv``)."""
    return FormationEnv(scenario=scenario, render_mode=render_mode, **options)


def env(scenario: str = "paper", render_mode: str | None = None, **options: Any) -> Any:
    """The formation env in PettingZoo's AEC form (``parallel_to_aec``).

    Each action is checked when its agent gives it (``formation_env.aec``).
    """
    from .aec import checked_aec

    return checked_aec(parallel_env(scenario, render_mode, **options))


def _register() -> None:
    import gymnasium

    from .follower import ENV_ID

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="formation_env.follower:FollowerEnv",
            vector_entry_point="formation_env.follower:FollowerVectorEnv",
        )
    try:
        from pettingzoo.env_registry.registration import parallel_registry, register
    except ImportError:  # pragma: no cover - pettingzoo < 1.27 has no registry
        return
    if "formation_env/Formation-v0" not in parallel_registry:
        register("parallel", "formation_env/Formation-v0", entry_point=parallel_env)
        register("aec", "formation_env/Formation-v0", entry_point=env)


_register()
