"""Trained RLlib agents behind the common policy interface.

``load_rllib_policy(path)`` returns a deterministic policy with the
interface of ``docs/policies.md``: each module's
``forward_inference``, the mean of its action distribution, mapped to
physical units as RLlib's env runner does (``normalize_actions``: ``[-1,
1]`` onto the action space's bounds), then as the env does
(``formation_env.actions.ActionMap``) and clipped to the limits (22). A bare
RLlib checkpoint of one's own script also loads (see ``load_rllib_policy``).
Needs no Ray to import.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from formation_env import actions as env_actions
from formation_env.model.unicycle import PAPER_LIMITS, FloatArray, InputLimits
from formation_env.policy import check_observation

from ..network import set_inference_threads
from .env import env_order, is_agent_name, require_rllib
from .record import (
    RLLIB_CHECKPOINT_FILE,
    RLLIB_POLICY_FILE,
    bare_checkpoint_modules,
    is_rllib_checkpoint,
    read_record,
)


@dataclass(frozen=True)
class ActionMap:
    """How a module's deterministic output becomes a physical action.

    RLlib's env runner maps the output onto the action space (``[-1, 1]``
    onto ``[low, high]``, then clipped) when ``rllib_normalize_actions``, or
    clips it to the space when ``rllib_clip_actions``; the env then maps
    ``Box(-1, 1)`` onto the limits when it was made with
    ``normalize_actions=True`` (``env_map``). The result is clipped to the
    limits (22).
    """

    space_low: tuple[float, ...] = tuple(PAPER_LIMITS.low)
    space_high: tuple[float, ...] = tuple(PAPER_LIMITS.high)
    rllib_normalize_actions: bool = True
    rllib_clip_actions: bool = False
    env_normalize_actions: bool = False
    limits_low: tuple[float, ...] = tuple(PAPER_LIMITS.low)
    limits_high: tuple[float, ...] = tuple(PAPER_LIMITS.high)
    env_map: env_actions.ActionMap = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.limits_low) != 2 or len(self.limits_high) != 2:
            raise ValueError(
                "limits_low and limits_high must be [v_min, omega_min] and "
                f"[v_max, omega_max], got {self.limits_low}, {self.limits_high}"
            )
        (v_min, omega_min), (v_max, omega_max) = self.limits_low, self.limits_high
        limits = InputLimits(v_min, v_max, omega_min, omega_max)
        env_map = env_actions.ActionMap.for_limits([limits], self.env_normalize_actions)
        object.__setattr__(self, "env_map", env_map)

    def __call__(self, output: FloatArray) -> FloatArray:
        """Physical actions ``(..., 2)`` for module outputs ``(..., 2)``."""
        low, high = np.asarray(self.space_low), np.asarray(self.space_high)
        action = np.asarray(output, dtype=np.float64)
        if self.rllib_normalize_actions:
            action = np.clip(low + (action + 1.0) * (high - low) / 2.0, low, high)
        elif self.rllib_clip_actions:
            action = np.clip(action, low, high)
        # The env's map, for one agent (its axis added, then dropped).
        command, _ = self.env_map.to_physical(action[..., None, :])
        lim_low, lim_high = np.asarray(self.limits_low), np.asarray(self.limits_high)
        return np.clip(command[..., 0, :], lim_low, lim_high)

    @classmethod
    def from_record(cls, record: Mapping[str, Any]) -> ActionMap:
        """From the ``action`` entry of ``rllib_policy.json``.

        Raises:
            ValueError: an entry is missing, unknown or of the wrong kind.
        """
        vectors = ("space_low", "space_high", "limits_low", "limits_high")
        flags = (
            "rllib_normalize_actions",
            "rllib_clip_actions",
            "env_normalize_actions",
        )
        unknown = sorted(set(record) - set(vectors) - set(flags))
        missing = sorted(set(vectors) - set(record))
        if unknown or missing:
            raise ValueError(f"action entries: unknown {unknown}, missing {missing}")
        try:
            low, high, lim_low, lim_high = (
                tuple(float(x) for x in record[k]) for k in vectors
            )
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"action bounds must be lists of numbers: {error}"
            ) from None
        return cls(
            space_low=low,
            space_high=high,
            rllib_normalize_actions=bool(record.get("rllib_normalize_actions", True)),
            rllib_clip_actions=bool(record.get("rllib_clip_actions", False)),
            env_normalize_actions=bool(record.get("env_normalize_actions", False)),
            limits_low=lim_low,
            limits_high=lim_high,
        )

    @classmethod
    def for_space(cls, low: ArrayLike, high: ArrayLike) -> ActionMap:
        """RLlib's defaults over a module's action space (a bare checkpoint).

        A ``Box(-1, 1)`` space is taken as the env's ``normalize_actions=True``.
        """
        low_, high_ = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        normalized = bool(np.all(low_ == -1.0) and np.all(high_ == 1.0))
        return cls(
            space_low=tuple(float(x) for x in low_),
            space_high=tuple(float(x) for x in high_),
            env_normalize_actions=normalized,
        )


class RLlibPolicy:
    """A trained RLlib agent with the common policy interface (deterministic).

    ``policy({agent: obs})`` runs each agent's module (one forward pass per
    module, over all of its agents). ``policy.act(obs)`` on bare arrays: with
    one module (shared), every row goes to it. With several (per-follower):
    if the last-but-one axis has exactly ``len(policy.agents)`` rows, row
    ``i`` is agent ``policy.agents[i]`` (the env's order ``robot_2, robot_3,
    ...``, as the evaluation harness stacks them); otherwise every row goes
    to the first follower's module (``default_module``). An agent the
    mapping does not know uses ``default_module`` too.

    Args:
        modules: Module id to RLModule (torch).
        mapping: Agent name to module id.
        default_module: The module for unknown agents and unmatched arrays.
        action_map: Module output to physical action.
        path: Where it was loaded from, for messages.
    """

    def __init__(
        self,
        modules: Mapping[str, Any],
        mapping: Mapping[str, str],
        default_module: str,
        action_map: ActionMap,
        path: str = "",
    ) -> None:
        missing = sorted(set(mapping.values()) - set(modules))
        if missing or default_module not in modules:
            raise ValueError(
                f"policy mapping names module(s) {missing or [default_module]} that "
                f"the checkpoint does not have ({sorted(modules)})"
            )
        self.modules = dict(modules)
        self.mapping = dict(mapping)
        self.agents = env_order(list(mapping))
        self.default_module = default_module
        self.action_map = action_map
        self.path = path
        self.name = f"rllib:{Path(path).name}" if path else "rllib"

    def _forward(self, module_id: str, obs: FloatArray) -> FloatArray:
        """Deterministic actions of one module for ``(m, 5)`` observations."""
        import torch

        module = self.modules[module_id]
        batch = {"obs": torch.as_tensor(obs, dtype=torch.float32)}
        with torch.no_grad():
            out = module.forward_inference(batch)
        dist_cls = module.get_inference_action_dist_cls()
        dist = dist_cls.from_logits(out["action_dist_inputs"]).to_deterministic()
        output = np.asarray(dist.sample().cpu().numpy(), dtype=np.float64)
        return self.action_map(output.reshape(obs.shape[0], -1)[:, :2])

    def module_for(self, agent: str) -> str:
        """The module id that drives ``agent``."""
        return self.mapping.get(agent, self.default_module)

    def act(self, obs: ArrayLike) -> FloatArray:
        """Actions ``(..., 2)`` for observations ``(..., 5)`` (rule: see the class)."""
        array = check_observation(obs)
        shape = array.shape[:-1]
        if len(self.modules) > 1 and len(shape) >= 1 and shape[-1] == len(self.agents):
            rows = array.reshape(-1, len(self.agents), 5)
            action = np.empty(rows.shape[:-1] + (2,))
            for i, agent in enumerate(self.agents):
                action[:, i] = self._forward(self.module_for(agent), rows[:, i])
            return action.reshape(shape + (2,))
        flat = array.reshape(-1, 5)
        if flat.shape[0] == 0:
            return np.zeros(shape + (2,))
        return self._forward(self.default_module, flat).reshape(shape + (2,))

    def __call__(self, observations: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """``{agent: action}`` (float32, physical units) for ``{agent: obs}``."""
        agents = list(observations)
        groups: dict[str, list[str]] = {}
        for agent in agents:
            groups.setdefault(self.module_for(agent), []).append(agent)
        actions: dict[str, np.ndarray] = {}
        for module_id, members in groups.items():
            obs = check_observation(np.stack([observations[a] for a in members]))
            values = self._forward(module_id, obs.reshape(len(members), 5))
            for agent, value in zip(members, values, strict=True):
                actions[agent] = value.astype(np.float32)
        return {a: actions[a] for a in agents}

    def reset(self) -> None:
        """No per-episode state."""

    def __repr__(self) -> str:
        return (
            f"RLlibPolicy(modules={sorted(self.modules)}, "
            f"mapping={self.mapping}, path={self.path!r})"
        )


def load_rllib_policy(path: str | Path) -> RLlibPolicy:
    """Load a trained RLlib agent as a deterministic policy (the common interface).

    ``path`` is ``train_rllib``'s output directory (its ``rllib_policy.json``
    gives the mapping and the action map), or a bare RLlib algorithm
    checkpoint from one's own PPO script over ``ParallelPettingZooEnv(
    formation_env.parallel_env(...))`` (new API stack). For a bare checkpoint:
    one module drives every agent; several must be named like the agents
    (``robot_2``, ...); actions follow RLlib's defaults (``normalize_actions``
    over the module's action space, a ``Box(-1, 1)`` space meaning the env's
    ``normalize_actions=True``). For anything else, write an
    ``rllib_policy.json`` beside it (the format ``train_rllib`` writes).
    Needs Ray RLlib (not a running Ray instance).

    Like every policy loaded for inference it sets torch's threads
    (``formation_env.agents.network.set_inference_threads``: one, unless
    ``FORMATION_TORCH_THREADS`` says otherwise).

    Raises:
        ImportError: Ray RLlib is not installed (the ``rllib`` extra).
        FileNotFoundError: ``path`` is not a directory of either kind.
        ValueError: the files are there but not a loadable agent.
    """
    directory = Path(path)
    if not is_rllib_checkpoint(directory):
        raise FileNotFoundError(
            f"no RLlib agent at {str(path)!r}: give the directory of "
            f"`formation train --backend rllib` (with {RLLIB_POLICY_FILE}) or an "
            f"RLlib algorithm checkpoint (with {RLLIB_CHECKPOINT_FILE})"
        )
    require_rllib()
    set_inference_threads()
    from ray.rllib.core.rl_module.rl_module import RLModule

    record = read_record(directory)
    if record is not None:
        module_dirs: dict[str, str] = dict(record["modules"])
        mapping: dict[str, str] = dict(record["policy_mapping"])
        default = str(
            record.get("default_module") or mapping[env_order(list(mapping))[0]]
        )
    else:
        module_dirs = bare_checkpoint_modules(directory)
        default = ""
    modules: dict[str, Any] = {}
    for module_id, relative in module_dirs.items():
        location = directory / relative
        try:
            modules[module_id] = RLModule.from_checkpoint(str(location.resolve()))
        except Exception as error:  # RLlib raises many kinds on a bad checkpoint
            raise ValueError(
                f"cannot load RLModule {module_id!r} from {location}: {error}"
            ) from error
    if record is not None:
        action_map = ActionMap.from_record(record["action"])
    else:
        ids = sorted(modules)
        if len(ids) == 1:
            mapping, default = {}, ids[0]
        elif all(is_agent_name(m) for m in ids):
            mapping = {m: m for m in ids}
            default = env_order(ids)[0]
        else:
            raise ValueError(
                f"{directory} has modules {ids}: which agent uses which is unknown; "
                f"write a {RLLIB_POLICY_FILE} with a policy_mapping beside it"
            )
        space = modules[default].action_space
        action_map = ActionMap.for_space(space.low, space.high)
    return RLlibPolicy(modules, mapping, default, action_map, str(directory))
