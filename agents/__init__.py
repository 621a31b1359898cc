"""Reinforcement-learning agents for the formation task (stable-baselines3).

* ``formation_env.agents.kinds``: the kinds of trained agent (``ppo``, ``ppo-residual``,
  ``gain-schedule``), one table of how each is trained, loaded and exported
  and what it needs;
* ``agents.vec_env.FormationVecEnv``: the vectorized env that trains one
  shared policy for every follower;
* ``formation_env.agents.training.train``: PPO training with checkpoints and resume
  (``formation train``);
* ``formation_env.agents.load_policy(path)``: a trained agent with the common policy
  interface (``act`` on arrays, ``__call__`` on PettingZoo dicts); ``path`` is
  a directory from ``formation train`` (any ``--kind``), a shipped model
  (the name of its kind: ``"ppo"``, ``"ppo-residual"``, ``"gain-schedule"``)
  or an exported ``.onnx``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .kinds import load_agent
from .policy import PolicyHead, TrainedPolicy

if TYPE_CHECKING:
    from .vec_env import FormationVecEnv

__all__ = ["FormationVecEnv", "PolicyHead", "TrainedPolicy", "load_policy"]


def load_policy(path: str | Path, *, trust_pickles: bool = False) -> Any:
    """Load a trained agent: a directory of ``formation train``, a name, a ``.onnx``.

    The agent's kind (its ``policy.json``) picks the loader of
    ``agents.kinds.KINDS``; ``formation_env.agents.kinds.load_agent`` says what is safe
    to
    load. A policy with torch inference sets torch's threads to one unless
    ``FORMATION_TORCH_THREADS`` says otherwise
    (``formation_env.agents.network.set_inference_threads``).

    Raises:
        FileNotFoundError: no such agent, or a file of it is missing.
        ValueError: its files are not a valid agent, its kind is unknown, an
            RLlib agent without ``trust_pickles``, or what it needs is not
            installed (naming the extra).
    """
    return load_agent(path, trust_pickles=trust_pickles)


def __getattr__(name: str) -> Any:
    # FormationVecEnv needs stable-baselines3 (the rl extra): imported on first
    # use, so that `import agents` (formation_env.agents.rllib, Ray workers) does
    # without it.
    if name == "FormationVecEnv":
        from .vec_env import FormationVecEnv

        return FormationVecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
