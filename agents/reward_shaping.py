"""A training reward that keeps a slope at zero error; the evaluation cost stays ``J``.

The env's reward is ``-L(e) dt`` with the quadratic stage cost (13): near
zero error its slope vanishes, so the last centimetres are worth almost
nothing to PPO (an error of 0.01 m costs 1e-5 per second) and a trained
follower settles with a steady offset. ``RootErrorReward`` trains on

    -(L + weight (sqrt(L + eps^2) - eps)) dt,

the paper's cost plus a term that grows like ``sqrt(L)``, about ``|e|``
(a slope that does not vanish at zero error), and is small beside ``L`` at
large errors. Only training sees it: every score (``J``, the learning
curve, ``formation compare``) is the paper's cost.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

ROOT_EPSILON = 1e-4
"""``eps`` of the root term: its slope is finite at ``L = 0``."""


def root_error_reward(reward: Any, dt: float, weight: float) -> Any:
    """``reward - weight dt (sqrt(L + eps^2) - eps)`` with ``L = -reward / dt``.

    ``reward`` is the env's ``-L dt`` (any shape); ``L`` is floored at 0.
    """
    cost = np.maximum(-np.asarray(reward, dtype=np.float64) / dt, 0.0)
    root = np.sqrt(cost + ROOT_EPSILON**2) - ROOT_EPSILON
    return np.asarray(reward, dtype=np.float64) - weight * dt * root


class RootErrorReward(VecEnvWrapper):
    """A ``FormationVecEnv`` (or a wrapper of it) rewarding by ``root_error_reward``."""

    def __init__(self, venv: Any, dt: float, weight: float) -> None:
        super().__init__(venv)
        self.dt = float(dt)
        self.weight = float(weight)

    def reset(self) -> Any:
        """Reset the wrapped env."""
        return self.venv.reset()

    def step_wait(self) -> Any:
        """Step, and shape the rewards."""
        obs, rewards, dones, infos = self.venv.step_wait()
        shaped = root_error_reward(rewards, self.dt, self.weight)
        return obs, shaped.astype(np.float32), dones, infos
