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

from typing import TYPE_CHECKING, Any

from .policy import PolicyHead, TrainedPolicy, load_policy

if TYPE_CHECKING:
    from .vec_env import FormationVecEnv

__all__ = ["FormationVecEnv", "PolicyHead", "TrainedPolicy", "load_policy"]


def __getattr__(name: str) -> Any:
    # FormationVecEnv needs stable-baselines3 (the rl extra): imported on first
    # use, so that `import agents` (agents.rllib, Ray workers) does without it.
    if name == "FormationVecEnv":
        from .vec_env import FormationVecEnv

        return FormationVecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
