"""The training side of ``history: K``: a VecEnv whose observations are the features.

``HistoryFeatures`` wraps the training VecEnv (``FormationVecEnv``, under
``ResidualActions`` when the reference is fed forward) and returns, per slot,
``formation_env.agents.history``'s features ``(5 + 7 K,)`` instead of the
5-d observation. The network's output a slot is given is turned into the
command the follower sent by the agent's head (``PolicyHead.to_action``,
as the deployed policy does) and pushed into the slot's history with the
observation it answered. A slot whose episode ended (the env auto-resets)
starts its history again from the new episode's first observation; its
``terminal_observation`` becomes the features of the last state, with the
history of the episode that ended, for PPO's bootstrap.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from .history import ACTION_DIM, OBS_DIM, History, feature_dim
from .policy import PolicyHead


class HistoryFeatures(VecEnvWrapper):
    """Observations ``(N, 5)`` become features ``(N, 5 + 7 K)``; actions pass on.

    Args:
        venv: The VecEnv of 5-d observations, taking the network's output.
        head: The agent's head: ``history`` is ``K``, ``to_action`` maps an
            output onto the command the follower sends.
    """

    def __init__(self, venv: Any, head: PolicyHead) -> None:
        if head.history < 1:
            raise ValueError("HistoryFeatures needs a head with history >= 1")
        base = venv.observation_space
        if base.shape != (OBS_DIM,):
            raise ValueError(
                f"HistoryFeatures wraps 5-d observations, got {base.shape}"
            )
        k = head.history
        low = np.concatenate(
            (np.tile(base.low, k + 1), np.full(k * ACTION_DIM, -np.inf))
        ).astype(np.float32)
        high = np.concatenate(
            (np.tile(base.high, k + 1), np.full(k * ACTION_DIM, np.inf))
        ).astype(np.float32)
        space = gymnasium.spaces.Box(low, high, dtype=np.float32)
        assert space.shape == (feature_dim(k),)
        super().__init__(venv, observation_space=space)
        self.head = head
        self.memory = History(k)
        self._obs: np.ndarray | None = None
        self._command: np.ndarray | None = None

    def reset(self) -> Any:
        """Reset every slot; each history starts from its first observation."""
        obs = np.asarray(self.venv.reset(), dtype=np.float64)
        self._obs, self._command = obs, None
        self.memory.start(obs)
        return self.memory.features(obs)

    def step_async(self, actions: np.ndarray) -> None:
        """Remember the commands the outputs mean; pass the outputs on."""
        if self._obs is None:
            raise RuntimeError("call reset() first")
        self._command = self.head.to_action(
            np.asarray(actions, dtype=np.float64), self._obs
        )
        self.venv.step_async(actions)

    def step_wait(self) -> Any:
        """Step; push the step into the histories, restart those that ended."""
        obs, rewards, dones, infos = self.venv.step_wait()
        if self._obs is None or self._command is None:
            raise RuntimeError("call step_async(actions) before step_wait()")
        self.memory.push(self._obs, self._command)
        self._command = None
        obs = np.asarray(obs, dtype=np.float64)
        ended = np.flatnonzero(np.asarray(dones))
        if len(ended):
            terminal = obs.copy()
            for i in ended.tolist():
                final = infos[i].get("terminal_observation")
                if final is not None:
                    terminal[i] = final
            features = self.memory.features(terminal)
            for i in ended.tolist():
                if infos[i].get("terminal_observation") is not None:
                    infos[i]["terminal_observation"] = features[i].copy()
            self.memory.start(obs, ended)
        self._obs = obs
        return self.memory.features(obs), rewards, dones, infos

    def state(self) -> dict[str, Any]:
        """What the next steps depend on (for a checkpoint)."""
        return {"obs": self._obs, "memory": self.memory.state()}

    def restore(self, state: dict[str, Any]) -> None:
        """Put ``state()`` back."""
        self._obs = state["obs"]
        self.memory.restore(state["memory"])
