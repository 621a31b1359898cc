"""``rllib_policy.json``: the description of a trained RLlib agent, written and read.

``train_rllib`` writes it beside RLlib's checkpoint files: the policy
mapping, where each module's weights are, how the module's output becomes a
physical action, the scenario, the seed and the command. It is the marker
``load_rllib_policy`` (and the ``--policy`` resolver) looks for. Needs no Ray
to import or to read.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from formation_env.storage.reading import parse_json, read_text

from .config import RLlibPPOConfig
from .env import policy_mapping

RLLIB_POLICY_FILE = "rllib_policy.json"
"""The marker of a trained RLlib agent: this package's description of it."""

RLLIB_CHECKPOINT_FILE = "rllib_checkpoint.json"
"""RLlib's own marker of a checkpoint directory."""

FORMAT = "formation-rllib-policy"
FORMAT_VERSION = 1


def module_dir(module_id: str) -> str:
    """Where RLlib keeps a module's weights inside an algorithm checkpoint."""
    from ray.rllib.core import (
        COMPONENT_LEARNER,
        COMPONENT_LEARNER_GROUP,
        COMPONENT_RL_MODULE,
    )

    return "/".join(
        (COMPONENT_LEARNER_GROUP, COMPONENT_LEARNER, COMPONENT_RL_MODULE, module_id)
    )


def describe_agent(
    *,
    scenario: str,
    env_options: Mapping[str, Any],
    env: Any,
    agents: Sequence[str],
    policies: str,
    seed: int,
    num_env_runners: int,
    address: str | None,
    ppo: RLlibPPOConfig,
    command: str,
    iterations: int,
    env_steps: int,
    agent_steps: int,
    seconds: float,
) -> dict[str, Any]:
    """The content of ``rllib_policy.json`` for an agent trained on ``env``.

    Args:
        scenario: The training scenario.
        env_options: The options of ``formation_env.parallel_env``.
        env: The training env (its action space, normalization and limits).
        agents: Its agents, in the env's order.
        policies: The layout, ``"shared"`` or ``"per-follower"``.
        seed: The training seed.
        num_env_runners: Ray actors that sampled.
        address: The Ray cluster, if any.
        ppo: The hyperparameters.
        command: The command line that trained it.
        iterations: Training iterations run so far.
        env_steps: Env steps sampled so far.
        agent_steps: Agent steps sampled so far.
        seconds: Wall time of the iterations so far.
    """
    import ray

    mapping = policy_mapping(policies, agents)
    space = env.action_space(agents[0])
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "algorithm": "PPO",
        "ray_version": ray.__version__,
        "policies": policies,
        "policy_mapping": mapping,
        "default_module": mapping[agents[0]],
        "modules": {m: module_dir(m) for m in sorted(set(mapping.values()))},
        "action": {
            "rllib_normalize_actions": True,
            "rllib_clip_actions": False,
            "space_low": [float(x) for x in space.low],
            "space_high": [float(x) for x in space.high],
            "env_normalize_actions": bool(env.normalize_actions),
            "limits_low": [float(x) for x in env.limits.low],
            "limits_high": [float(x) for x in env.limits.high],
        },
        "scenario": scenario,
        "env_options": dict(env_options),
        "seed": seed,
        "num_env_runners": num_env_runners,
        "address": address,
        "command": command,
        "iterations": iterations,
        "env_steps": env_steps,
        "agent_steps": agent_steps,
        "train_seconds": round(seconds, 1),
        "ppo": ppo.as_dict(),
    }


def is_rllib_checkpoint(path: str | Path) -> bool:
    """Whether ``path`` is a directory ``load_rllib_policy`` can load.

    True for ``train_rllib``'s output (``rllib_policy.json``) and for a bare
    RLlib algorithm checkpoint (``rllib_checkpoint.json``). Needs no Ray.
    """
    directory = Path(path)
    return directory.is_dir() and (
        (directory / RLLIB_POLICY_FILE).is_file()
        or (directory / RLLIB_CHECKPOINT_FILE).is_file()
    )


def read_record(directory: Path) -> dict[str, Any] | None:
    """The ``rllib_policy.json`` of ``directory`` (None if it has none).

    Raises:
        ValueError: the file is not a readable description of this format.
    """
    marker = directory / RLLIB_POLICY_FILE
    if not marker.is_file():
        return None
    record = parse_json(
        read_text(marker, "RLlib policy file"),
        f"{marker} is not a valid RLlib policy file",
    )
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise ValueError(f"{marker} is not a {FORMAT} file")
    missing = [k for k in ("policy_mapping", "modules", "action") if k not in record]
    if missing:
        raise ValueError(f"{marker} lacks {missing}")
    if int(record.get("format_version", 0)) > FORMAT_VERSION:
        raise ValueError(
            f"{marker} has format version {record['format_version']}; this install "
            f"reads up to {FORMAT_VERSION}: upgrade formation-env"
        )
    return record


def bare_checkpoint_modules(directory: Path) -> dict[str, str]:
    """Module id to its directory, for an RLlib checkpoint without our marker.

    Raises:
        ValueError: the checkpoint has no RLModules (not of the new API stack).
    """
    rl_module = directory / Path(module_dir("x")).parent
    if not rl_module.is_dir():
        raise ValueError(
            f"{directory} is an RLlib checkpoint without RLModules under {rl_module} "
            "(only new-API-stack algorithm checkpoints are supported)"
        )
    found = sorted(p.name for p in rl_module.iterdir() if p.is_dir())
    if not found:
        raise ValueError(f"{directory}: no RLModule in {rl_module}")
    return {m: module_dir(m) for m in found}
