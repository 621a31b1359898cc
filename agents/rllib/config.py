"""PPO's hyperparameters and RLlib's ``PPOConfig`` for the formation env.

Needs no Ray to import; ``build_ppo_config`` needs Ray RLlib.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .env import (
    ENV_NAME,
    per_agent_policy_mapping,
    policy_mapping,
    require_rllib,
    shared_policy_mapping,
)


@dataclass(frozen=True)
class RLlibPPOConfig:
    """PPO hyperparameters of ``train_rllib`` (RLlib's names in brackets).

    Attributes:
        train_batch_size: Env steps per iteration (``train_batch_size_per_learner``).
        minibatch_size: SGD minibatch, in agent steps (``minibatch_size``).
        num_epochs: Passes over each batch (``num_epochs``).
        lr: Adam learning rate (``lr``).
        gamma: Discount (``gamma``).
        lambda_: GAE lambda (``lambda_``).
        clip_param: PPO ratio clip (``clip_param``).
        vf_clip_param: Value-loss clip (``vf_clip_param``).
        entropy_coeff: Entropy bonus (``entropy_coeff``).
        hidden: Hidden layer sizes of the policy and value MLPs (``fcnet_hiddens``).
        activation: Their activation (``fcnet_activation``).
    """

    train_batch_size: int = 4000
    minibatch_size: int = 500
    num_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.99
    lambda_: float = 0.95
    clip_param: float = 0.2
    vf_clip_param: float = 10.0
    entropy_coeff: float = 0.0
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"

    def __post_init__(self) -> None:
        for name in ("train_batch_size", "minibatch_size", "num_epochs"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not self.hidden or any(int(h) <= 0 for h in self.hidden):
            raise ValueError(f"hidden must be positive layer sizes, got {self.hidden}")

    def as_dict(self) -> dict[str, Any]:
        """The fields, JSON-ready."""
        return {
            "train_batch_size": self.train_batch_size,
            "minibatch_size": self.minibatch_size,
            "num_epochs": self.num_epochs,
            "lr": self.lr,
            "gamma": self.gamma,
            "lambda_": self.lambda_,
            "clip_param": self.clip_param,
            "vf_clip_param": self.vf_clip_param,
            "entropy_coeff": self.entropy_coeff,
            "hidden": list(self.hidden),
            "activation": self.activation,
        }


def build_ppo_config(
    env_config: Mapping[str, Any],
    agents: Sequence[str],
    *,
    policies: str = "shared",
    num_env_runners: int = 0,
    seed: int = 0,
    ppo: RLlibPPOConfig | None = None,
) -> Any:
    """RLlib's ``PPOConfig`` for the formation env (new API stack).

    Args:
        env_config: Keyword arguments of ``formation_env.parallel_env``.
        agents: The env's agents (``possible_agents``).
        policies: ``"shared"`` or ``"per-follower"``.
        num_env_runners: Ray actors that sample (0: the driver samples).
        seed: Seeds the env runners (their envs' ``reset``) and torch.
        ppo: The hyperparameters (default ``RLlibPPOConfig()``).
    """
    require_rllib()
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    ppo = ppo or RLlibPPOConfig()
    mapping = policy_mapping(policies, agents)
    modules = sorted(set(mapping.values()))
    mapping_fn: Callable[..., str] = (
        shared_policy_mapping if policies == "shared" else per_agent_policy_mapping
    )
    return (
        PPOConfig()
        .environment(
            ENV_NAME,
            env_config=dict(env_config),
            # RLlib's defaults, written out: the module's output is read as
            # [-1, 1] and mapped onto the action space's bounds
            # (load_rllib_policy does the same).
            normalize_actions=True,
            clip_actions=False,
        )
        .framework("torch")
        .env_runners(
            num_env_runners=num_env_runners,
            num_envs_per_env_runner=1,
            rollout_fragment_length="auto",
        )
        .multi_agent(policies=set(modules), policy_mapping_fn=mapping_fn)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={m: RLModuleSpec() for m in modules}
            ),
            model_config=DefaultModelConfig(
                fcnet_hiddens=[int(h) for h in ppo.hidden],
                fcnet_activation=ppo.activation,
                vf_share_layers=False,
            ),
        )
        .training(
            train_batch_size_per_learner=ppo.train_batch_size,
            minibatch_size=ppo.minibatch_size,
            num_epochs=ppo.num_epochs,
            lr=ppo.lr,
            gamma=ppo.gamma,
            lambda_=ppo.lambda_,
            clip_param=ppo.clip_param,
            vf_clip_param=ppo.vf_clip_param,
            entropy_coeff=ppo.entropy_coeff,
        )
        .debugging(seed=seed, log_level="WARN")
    )
