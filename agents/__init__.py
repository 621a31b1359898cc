"""Reinforcement-learning agents for the formation task (stable-baselines3).

``agents.vec_env.FormationVecEnv`` is the vectorized environment to train
one shared policy for every follower.
"""

from __future__ import annotations

from .vec_env import FormationVecEnv

__all__ = ["FormationVecEnv"]
