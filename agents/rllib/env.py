"""The formation env as RLlib sees it: the env creator and the policy mappings.

RLlib's own ``ParallelPettingZooEnv`` wraps ``formation_env.parallel_env`` as
it is. The followers share one module (``policies="shared"``) or each has
its own, named like the agent (``"per-follower"``). RLlib keeps agents in its
own order; ``env_order`` sorts names back to the env's (robot rows).
Needs no Ray to import.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

from formation_env.actions import robot_row
from formation_env.extras import install_hint

ENV_NAME = "formation_env"
"""The name ``train_rllib`` registers the env creator under with Ray Tune."""

POLICY_LAYOUTS = ("shared", "per-follower")
"""``shared``: one module for every agent; ``per-follower``: one per agent."""

SHARED_MODULE = "shared"
"""The module id of the shared policy."""

RLLIB_EXTRA_HINT = (
    "Ray RLlib is not installed: install the rllib extra, "
    f"{install_hint('rllib')} (it pins gymnasium 1.2.x, so use a "
    "separate venv, e.g. `make test-rllib` builds .venv-rllib)"
)


def require_rllib() -> None:
    """Import ``ray.rllib``, or raise an ``ImportError`` naming the extra."""
    try:
        import ray.rllib  # noqa: F401
    except ImportError as error:
        raise ImportError(f"{RLLIB_EXTRA_HINT} ({error})") from error


def make_rllib_env(env_config: Mapping[str, Any] | None = None) -> Any:
    """The env for RLlib: ``ParallelPettingZooEnv(formation_env.parallel_env(...))``.

    Args:
        env_config: Keyword arguments of ``formation_env.parallel_env``
            (``scenario``, ``render_mode`` and the env and scenario options).
            RLlib passes an ``EnvContext`` (a dict with the worker index).
    """
    require_rllib()
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import formation_env

    return ParallelPettingZooEnv(formation_env.parallel_env(**dict(env_config or {})))


def shared_policy_mapping(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """Every agent to the one shared module."""
    return SHARED_MODULE


def per_agent_policy_mapping(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """Each agent to its own module, named like the agent."""
    return str(agent_id)


def policy_mapping(layout: str, agents: Sequence[str]) -> dict[str, str]:
    """Agent name to module id for a layout of ``POLICY_LAYOUTS``."""
    if layout not in POLICY_LAYOUTS:
        raise ValueError(f"policies must be one of {POLICY_LAYOUTS}, got {layout!r}")
    if layout == "shared":
        return dict.fromkeys(agents, SHARED_MODULE)
    return {a: a for a in agents}


def is_agent_name(name: str) -> bool:
    """Whether ``name`` is an agent's name, ``robot_<k>`` (a module may be named so)."""
    try:
        robot_row(name)
    except ValueError:
        return False
    return True


def env_order(agents: Sequence[str]) -> list[str]:
    """Agent names in the env's order (``robot_2, ..., robot_10``), not RLlib's.

    Names that are not ``robot_<k>`` come last, in alphabetical order.
    """
    return sorted(
        agents,
        key=lambda a: (robot_row(a) if is_agent_name(a) else sys.maxsize, a),
    )
