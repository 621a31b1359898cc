"""Multi-agent PPO with Ray RLlib over the formation env, and its trained policies.

* ``agents.rllib.env``: the env creator for RLlib, the policy mappings
  (``policies="shared"`` or ``"per-follower"``) and the env's agent order;
* ``agents.rllib.config``: the PPO hyperparameters and RLlib's ``PPOConfig``;
* ``agents.rllib.training``: ``train_rllib``, locally or on a Ray cluster;
* ``agents.rllib.record``: ``rllib_policy.json``, the description of a
  trained agent beside RLlib's checkpoint;
* ``agents.rllib.loading``: ``load_rllib_policy``, a trained agent with the
  common policy interface;
* ``agents.rllib.arguments``: ``formation train --backend rllib``.

Ray is imported inside the functions only: importing this package needs no
Ray, and every entry point raises an ``ImportError`` naming the ``rllib``
extra when it is absent. The command-line names (``add_rllib_arguments``,
``default_env_options``, ``run_rllib_training``) load on first use, so that
the env and the policies (Ray workers among their users) do without the CLI.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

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
from .training import PROGRESS_FILE, RLlibTrainResult, train_rllib

if TYPE_CHECKING:
    from .arguments import (
        add_rllib_arguments,
        default_env_options,
        run_rllib_training,
    )

_COMMAND_LINE_NAMES = (
    "add_rllib_arguments",
    "default_env_options",
    "run_rllib_training",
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
    "add_rllib_arguments",
    "build_ppo_config",
    "default_env_options",
    "env_order",
    "is_rllib_checkpoint",
    "load_rllib_policy",
    "make_rllib_env",
    "per_agent_policy_mapping",
    "policy_mapping",
    "require_rllib",
    "run_rllib_training",
    "shared_policy_mapping",
    "train_rllib",
]


def __getattr__(name: str) -> Any:
    # The command-line names import formation_env.cli: loaded on first use.
    if name in _COMMAND_LINE_NAMES:
        from . import arguments

        return getattr(arguments, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
