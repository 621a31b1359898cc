"""Residual actions: PPO learns a correction on a base (RH-LF, or the reference)."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from formation_env.actions import ActionMap
from formation_env.model.unicycle import PAPER_LIMITS

from .policy import PolicyHead


class ResidualActions(VecEnvWrapper):
    """A VecEnv whose actions are added to a base: the RH-LF law, or the reference.

    The wrapped env takes normalized actions in ``Box(-1, 1)``. An action
    ``r`` here becomes ``rhlf(obs) + residual_scale * half_range * r``
    (``ppo-residual``), or ``(v_r, omega_r) + half_range * r`` (a ``ppo``
    head with ``feedforward``), on the
    raw observation the slot last returned (``PolicyHead.to_action``),
    clipped to (22) and normalized back for the wrapped env (the inverse of
    the env's map, ``ActionMap.to_normalized`` of ``formation_env.actions``).
    """

    def __init__(self, venv: Any, head: PolicyHead) -> None:
        super().__init__(venv)
        self.head = head
        self._obs: np.ndarray | None = None
        self._action_map = ActionMap.for_limits([PAPER_LIMITS], normalized=True)

    def reset(self) -> Any:
        """Reset and remember the raw observations."""
        self._obs = np.asarray(self.venv.reset(), dtype=np.float64)
        return self._obs.astype(np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        """Turn residuals into the wrapped env's normalized actions."""
        if self._obs is None:
            raise RuntimeError("call reset() first")
        physical = self.head.to_action(np.asarray(actions, dtype=np.float64), self._obs)
        # One agent's map over every slot: its agent axis added, then dropped.
        normalized = self._action_map.to_normalized(physical[..., None, :])
        self.venv.step_async(normalized[..., 0, :].astype(np.float32))

    def step_wait(self) -> Any:
        """Step and remember the raw observations (after any auto-reset)."""
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = np.asarray(obs, dtype=np.float64)
        return obs, rewards, dones, infos
