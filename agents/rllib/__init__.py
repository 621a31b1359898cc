"""Multi-agent PPO with Ray RLlib over the formation env, and its trained policies.

* ``formation_env.agents.rllib.env``: the env creator for RLlib, the policy mappings
  (``policies="shared"`` or ``"per-follower"``) and the env's agent order;
* ``formation_env.agents.rllib.config``: the PPO hyperparameters and RLlib's
``PPOConfig``;
* ``formation_env.agents.rllib.training``: ``train_rllib``, locally or on a Ray cluster;
* ``formation_env.agents.rllib.cluster``: joining the cluster or starting a local Ray,
  its CPUs against the env runners asked for, and the lines that say what the
  cluster does to the run (runners waiting for CPUs, runners lost and restarted);
* ``formation_env.agents.rllib.record``: ``rllib_policy.json``, the description of a
  trained agent beside RLlib's checkpoint;
* ``formation_env.agents.rllib.loading``: ``load_rllib_policy``, a trained agent with
the
  common policy interface.

Ray is imported inside the functions only: importing this package needs no
Ray, and every entry point raises an ``ImportError`` naming the ``rllib``
extra when it is absent. ``formation train --backend rllib`` (its options and
the call of ``train_rllib``) is the CLI's, ``formation_env.cli.rllib``.
"""

from __future__ import annotations

from .config import RLlibPPOConfig, build_ppo_config
from .env import (
    ENV_NAME,
    POLICY_LAYOUTS,
    RLLIB_EXTRA_HINT,
    SHARED_MODULE,
    env_order,
    make_rllib_env,
    per_agent_policy_mapping,
    policy_mapping,
    require_rllib,
    shared_policy_mapping,
)
from .loading import ActionMap, RLlibPolicy, load_rllib_policy
from .record import (
    FORMAT,
    FORMAT_VERSION,
    RLLIB_CHECKPOINT_FILE,
    RLLIB_POLICY_FILE,
    is_rllib_checkpoint,
)
from .training import (
    PROGRESS_FILE,
    RLlibTrainingInterrupted,
    RLlibTrainResult,
    train_rllib,
)

__all__ = [
    "ENV_NAME",
    "FORMAT",
    "FORMAT_VERSION",
    "POLICY_LAYOUTS",
    "PROGRESS_FILE",
    "RLLIB_CHECKPOINT_FILE",
    "RLLIB_EXTRA_HINT",
    "RLLIB_POLICY_FILE",
    "SHARED_MODULE",
    "ActionMap",
    "RLlibPPOConfig",
    "RLlibPolicy",
    "RLlibTrainResult",
    "RLlibTrainingInterrupted",
    "build_ppo_config",
    "env_order",
    "is_rllib_checkpoint",
    "load_rllib_policy",
    "make_rllib_env",
    "per_agent_policy_mapping",
    "policy_mapping",
    "require_rllib",
    "shared_policy_mapping",
    "train_rllib",
]
