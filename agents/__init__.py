"""Reinforcement-learning agents for the formation task (stable-baselines3).

* ``agents.vec_env.FormationVecEnv``: the vectorized env that trains one
  shared policy for every follower;
* ``agents.training.train``: PPO training with checkpoints and resume
  (``formation train``);
* ``agents.load_policy(path)``: a trained agent with the common policy
  interface (``act`` on arrays, ``__call__`` on PettingZoo dicts); ``path`` is
  a directory from ``formation train`` or a shipped model (``"ppo"``,
  ``"ppo-residual"``).
"""

from __future__ import annotations

from .policy import PolicyHead, TrainedPolicy, load_policy
from .vec_env import FormationVecEnv

__all__ = ["FormationVecEnv", "PolicyHead", "TrainedPolicy", "load_policy"]
