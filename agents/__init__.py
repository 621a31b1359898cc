"""Reinforcement-learning agents for the formation task (stable-baselines3).

* ``agents.vec_env.FormationVecEnv``: the vectorized env that trains one
  shared policy for every follower;
* ``agents.training.train``: PPO training with checkpoints and resume
  (``formation train``);
* ``agents.load_policy(path)``: a trained agent with the common policy
  interface (``act`` on arrays, ``__call__`` on PettingZoo dicts); ``path`` is
  a directory from ``formation train`` (any ``--kind``) or a shipped model
  (``"ppo"``, ``"ppo-residual"``, ``"ppo-rh-residual"``, ``"gain-schedule"``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .policy import PolicyHead, TrainedPolicy
from .policy import load_policy as _load_trained

if TYPE_CHECKING:
    from .vec_env import FormationVecEnv

__all__ = ["FormationVecEnv", "PolicyHead", "TrainedPolicy", "load_policy"]


def load_policy(path: str | Path, *, trust_pickles: bool = False) -> Any:
    """Load a trained agent: a directory of ``formation train``, a name, a ``.onnx``.

    A ``gain-schedule`` agent (``formation train --kind gain-schedule``) is
    read by ``agents.gain_schedule.load_gain_schedule``, a ``ppo-rh-residual``
    one (``formation train --kind ppo-rh-residual``) by
    ``agents.rh_residual.load_rh_residual``; every other one by
    ``agents.policy.load_policy`` (which says what is safe to load). A
    policy with torch inference sets torch's threads to one unless
    ``FORMATION_TORCH_THREADS`` says otherwise
    (``agents.network.set_inference_threads``).
    """
    from .gain_schedule import is_gain_schedule, load_gain_schedule
    from .policy import resolve_model_dir
    from .rh_residual import is_rh_residual, load_rh_residual

    if not str(path).endswith(".onnx"):
        try:
            directory = resolve_model_dir(path)
        except FileNotFoundError:
            directory = None
        if directory is not None and is_gain_schedule(directory):
            return load_gain_schedule(directory)
        if directory is not None and is_rh_residual(directory):
            return load_rh_residual(directory)
    return _load_trained(path, trust_pickles=trust_pickles)


def __getattr__(name: str) -> Any:
    # FormationVecEnv needs stable-baselines3 (the rl extra): imported on first
    # use, so that `import agents` (agents.rllib, Ray workers) does without it.
    if name == "FormationVecEnv":
        from .vec_env import FormationVecEnv

        return FormationVecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
