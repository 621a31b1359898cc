"""A learned residual over RH-LF's receding-horizon mode (``rhlf-rh``).

The action is the receding-horizon choice of ``baselines.RHLFPolicy(mode=
"receding-horizon")`` (the paper's Fig. 4 search over the gains inside (16),
priced with (9), (12), (13)) plus a learned correction:

    u = clip(u_rh(obs) + residual_scale * half_range * clip(a(obs), -1, 1))

clipped to (22), where ``a`` is a PPO actor (tanh MLP) on the normalized
observation and ``half_range`` the half-width of each input's limits. The
actor's output layer starts at zero, so the deterministic policy starts
*exactly* at ``rhlf-rh``; PPO then trains the correction on ``random`` with
the paper's reward ``-L dt`` (13). Training never sees ``paper`` nor the
held-out seeds of ``formation_env.comparison``: every ``eval_every`` steps
the deterministic policy is scored on the validation seeds
``VALIDATION_SEED_START + k`` (their own range of ``random``) and the
snapshot with the least median ``J / J_rhlf-rh`` over them is the agent
that is written (``agents.rh_residual_training``).

An agent directory holds ``policy.safetensors`` (the actor,
``agents.network``) and ``policy.json`` with ``"kind": "ppo-rh-residual"``
(the head below); ``load_rh_residual(path)`` reads them, executing nothing.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.actions import ActionMap
from formation_env.files import atomic_write_text
from formation_env.unicycle import PAPER_LIMITS, FloatArray

from .network import ACTOR_FILE, ActorNetwork
from .policy import (
    POLICY_FILE,
    check_normalization,
    head_kind,
    normalize_observations,
    read_head,
    resolve_model_dir,
)

KIND = "ppo-rh-residual"
"""The ``kind`` of the head in ``policy.json``."""

VALIDATION_SEED_START = 500_000_000
"""Validation seeds of ``random`` are ``VALIDATION_SEED_START + k``: far above
the training seeds (``seed + b``) and below the held-out seeds
(``formation_env.comparison.HELD_OUT_SEED_START``)."""


def receding_horizon_base() -> Any:
    """The base controller: RH-LF in receding-horizon mode, the paper's gains."""
    from baselines import RHLFPolicy

    return RHLFPolicy(mode="receding-horizon")


@dataclass(frozen=True)
class RHResidualHead:
    """How the actor's output becomes an action on top of ``rhlf-rh``.

    Attributes:
        residual_scale: The correction's size in half-ranges of (22) (> 0).
        obs_mean: Observation normalization mean ``(5,)`` (from training).
        obs_var: Observation normalization variance ``(5,)``.
        clip_obs: Normalized observations are clipped to ``+-clip_obs``.
        epsilon: Added to the variance before the square root.
        kind: Always ``"ppo-rh-residual"`` (what ``policy.json`` says it is).
    """

    residual_scale: float = 0.2
    obs_mean: tuple[float, ...] = (0.0,) * 5
    obs_var: tuple[float, ...] = (1.0,) * 5
    clip_obs: float = 10.0
    epsilon: float = 1e-8
    kind: str = KIND

    def __post_init__(self) -> None:
        if self.kind != KIND:
            raise ValueError(f"kind must be {KIND!r}, got {self.kind!r}")
        check_normalization(
            self.obs_mean,
            self.obs_var,
            (self.residual_scale, self.clip_obs, self.epsilon),
            positive=True,
        )

    def normalize(self, obs: FloatArray) -> FloatArray:
        """Normalize observations as ``VecNormalize`` did in training."""
        return normalize_observations(obs, self)

    def to_action(self, output: FloatArray, base: FloatArray) -> FloatArray:
        """``base + residual_scale * half_range * clip(output, -1, 1)``, in (22).

        Args:
            output: ``(..., 2)`` the actor's outputs.
            base: ``(..., 2)`` the ``rhlf-rh`` actions at the same observations.
        """
        half_range = ActionMap.for_limits([PAPER_LIMITS], normalized=True).half_range[0]
        bounded = np.clip(np.asarray(output, dtype=np.float64), -1.0, 1.0)
        action = np.asarray(base, dtype=np.float64) + (
            self.residual_scale * half_range * bounded
        )
        return np.clip(action, PAPER_LIMITS.low, PAPER_LIMITS.high)

    def save(self, directory: str | Path) -> None:
        """Write ``policy.json`` (atomically)."""
        atomic_write_text(
            Path(directory) / POLICY_FILE, json.dumps(asdict(self), indent=2)
        )

    @classmethod
    def load(cls, path: str | Path) -> RHResidualHead:
        """Read ``policy.json``; a wrong or unknown field is refused, naming it."""
        return read_head(path, cls, f"{KIND} policy file")


class RHResidualPolicy:
    """``rhlf-rh`` plus a learned correction, with the common policy interface.

    Args:
        actor: The deterministic actor (``agents.network.ActorNetwork``).
        head: How its output is added to the base action.
        path: Where it was loaded from, for messages.
    """

    name = KIND

    def __init__(
        self, actor: ActorNetwork, head: RHResidualHead, path: str = ""
    ) -> None:
        self.actor = actor
        self.head = head
        self.path = path
        self.base = receding_horizon_base()

    def act(self, obs: Any) -> FloatArray:
        """Actions ``(..., 2)`` in (22) for observations ``(..., 5)``."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape[-1:] != (5,):
            raise ValueError(f"observations must have shape (..., 5), got {obs.shape}")
        flat = obs.reshape(-1, 5)
        base = self.base.act(flat)
        output = self.actor(self.head.normalize(flat).astype(np.float32))
        return self.head.to_action(output, base).reshape(obs.shape[:-1] + (2,))

    def __call__(self, observations: dict[str, Any]) -> dict[str, FloatArray]:
        """Actions for a PettingZoo dict of observations."""
        agents = list(observations)
        if not agents:
            return {}
        actions = self.act(np.stack([observations[a] for a in agents]))
        return dict(zip(agents, actions, strict=True))

    def reset(self) -> None:
        """No per-episode state."""

    def __repr__(self) -> str:
        return f"RHResidualPolicy({self.path!r})"


def save_rh_residual(
    directory: str | Path, actor: ActorNetwork, head: RHResidualHead
) -> None:
    """Write an agent: ``policy.safetensors`` and ``policy.json``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    actor.save(directory / ACTOR_FILE)
    head.save(directory)


def is_rh_residual(directory: str | Path) -> bool:
    """Whether ``directory/policy.json`` names this kind of agent."""
    return head_kind(directory) == KIND


def load_rh_residual(path: str | Path) -> RHResidualPolicy:
    """Load an agent (a directory, or a shipped name such as ``"ppo-rh-residual"``).

    Raises:
        FileNotFoundError: the directory or one of its two files is missing.
        ValueError: a file is there but not a valid agent of this kind.
    """
    directory = resolve_model_dir(path)
    for name in (POLICY_FILE, ACTOR_FILE):
        if not (directory / name).is_file():
            raise FileNotFoundError(f"{directory} is not a {KIND} agent: no {name}")
    head = RHResidualHead.load(directory / POLICY_FILE)
    return RHResidualPolicy(
        ActorNetwork.load(directory / ACTOR_FILE), head, str(directory)
    )
