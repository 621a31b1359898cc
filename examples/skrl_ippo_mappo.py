"""skrl 2.1 IPPO or MAPPO on the formation env, then J of each follower on paper.

    python examples/skrl_ippo_mappo.py --algorithm mappo            # smoke run
    python examples/skrl_ippo_mappo.py --algorithm ippo --timesteps 200000

Install: ``pip install -e ".[skrl]"`` (skrl 2.1.1 and torch, CPU is enough).

The env is ``formation_env.parallel_env`` as it is, wrapped by skrl's own
``PettingZooWrapper``. One Gaussian policy per follower over its own
observation (5,); the value network sees the follower's observation (IPPO)
or the env's global ``state()`` (MAPPO, a centralised critic). What skrl 2.1
needs that is not in its examples:

* every dict-valued option (``*_kwargs``) must be given per agent,
  ``{uid: {...} for uid in agents}``: skrl reads a dict whose keys are not
  a superset of the agents as a per-agent mapping with missing agents and
  raises ``ValueError`` (the defaults ``{}`` included);
* IPPO needs ``state_spaces`` too (its memory stores the states), though its
  critic never reads them;
* ``headless=True`` in the trainer, or it calls ``env.render()`` each step;
* ``time_limit_bootstrap=True``: skrl's default (False) treats every
  truncation as terminal, and every episode here ends by truncation (the
  SuperSuit example meets the same defect with ``TimeLimitInfo``).
"""

from __future__ import annotations

from typing import Any

import common
import numpy as np
import skrl
import torch
from skrl.envs.wrappers.torch.pettingzoo_envs import PettingZooWrapper
from skrl.memories.torch import RandomMemory
from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
from skrl.multi_agents.torch.ippo import IPPO, IPPO_CFG
from skrl.multi_agents.torch.mappo import MAPPO, MAPPO_CFG
from skrl.trainers.torch import SequentialTrainer
from torch import nn

import formation_env

ROLLOUTS = 256
"""Env steps collected between two updates."""


def mlp(inputs: int, outputs: int) -> nn.Sequential:
    """Two hidden layers of 64 tanh units."""
    return nn.Sequential(
        nn.Linear(inputs, 64),
        nn.Tanh(),
        nn.Linear(64, 64),
        nn.Tanh(),
        nn.Linear(64, outputs),
    )


class Policy(GaussianMixin, Model):
    """A Gaussian policy over a follower's own observation."""

    def __init__(self, observation_space: Any, action_space: Any) -> None:
        Model.__init__(
            self, observation_space=observation_space, action_space=action_space
        )
        GaussianMixin.__init__(self, clip_actions=True)
        self.net = mlp(self.num_observations, self.num_actions)
        self.log_std = nn.Parameter(torch.full((self.num_actions,), -0.5))

    def compute(
        self, inputs: dict[str, Any], role: str = ""
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """The mean action and the (state-independent) log std."""
        return self.net(inputs["observations"]), {"log_std": self.log_std}


class Value(DeterministicMixin, Model):
    """A value over the follower's observation (IPPO) or the global state (MAPPO)."""

    def __init__(
        self, observation_space: Any, state_space: Any, action_space: Any, key: str
    ) -> None:
        Model.__init__(
            self,
            observation_space=observation_space,
            state_space=state_space,
            action_space=action_space,
        )
        DeterministicMixin.__init__(self)
        self.key = key
        size = self.num_states if key == "states" else self.num_observations
        self.net = mlp(size, 1)

    def compute(
        self, inputs: dict[str, Any], role: str = ""
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """The value of the critic's input."""
        return self.net(inputs[self.key]), {}


def per_agent(agents: list[str], value: Any) -> dict[str, Any]:
    """One copy of ``value`` per agent (skrl's form for dict-valued options)."""
    return {uid: value for uid in agents}


def main() -> None:
    """Train, then print J of each follower on paper."""
    args = common.parse_args(__doc__.splitlines()[0], 1024, ("mappo", "ippo"))
    algorithm = args.algorithm
    common.seed_everything(args.seed)
    skrl.config.torch.key = args.seed  # the seed of skrl's first env reset

    env = PettingZooWrapper(
        formation_env.parallel_env(args.scenario, **common.TRAIN_OPTIONS)
    )
    agents = list(env.possible_agents)
    critic_input = "states" if algorithm == "mappo" else "observations"
    models = {
        uid: {
            "policy": Policy(env.observation_spaces[uid], env.action_spaces[uid]),
            "value": Value(
                env.observation_spaces[uid],
                env.state_spaces[uid],
                env.action_spaces[uid],
                critic_input,
            ),
        }
        for uid in agents
    }
    memories = {uid: RandomMemory(memory_size=ROLLOUTS) for uid in agents}
    empty = per_agent(agents, {})  # every *_kwargs option, per agent
    options = {
        "rollouts": ROLLOUTS,
        "learning_epochs": 5,
        "mini_batches": 4,
        "learning_rate": 3e-4,
        "value_loss_scale": 0.5,
        # every episode here ends by truncation (the time limit): bootstrap
        # there, or skrl takes the last step as terminal (its default is False)
        "time_limit_bootstrap": True,
        "learning_rate_scheduler_kwargs": empty,
        "observation_preprocessor_kwargs": empty,
        "state_preprocessor_kwargs": empty,
        "value_preprocessor_kwargs": empty,
    }
    spaces = {
        "observation_spaces": env.observation_spaces,
        "state_spaces": env.state_spaces,  # IPPO needs them too
        "action_spaces": env.action_spaces,
    }
    if algorithm == "mappo":
        agent: Any = MAPPO(
            possible_agents=agents,
            models=models,
            memories=memories,
            cfg=MAPPO_CFG(**options),
            **spaces,
        )
    else:
        agent = IPPO(
            possible_agents=agents,
            models=models,
            memories=memories,
            cfg=IPPO_CFG(**options),
            **spaces,
        )
    trainer = SequentialTrainer(
        env=env,
        agents=agent,
        cfg={
            "timesteps": args.timesteps,
            "headless": True,
            "disable_progressbar": True,
            "close_environment_at_exit": False,
        },
    )
    with common.Stopwatch() as watch:
        trainer.train()

    def actor(observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        actions = {}
        with torch.no_grad():
            for uid, observation in observations.items():
                inputs = {"observations": torch.as_tensor(observation)[None]}
                _, outputs = models[uid]["policy"].act(inputs, role="policy")
                actions[uid] = outputs["mean_actions"][0].clamp(-1, 1).numpy()
        return actions

    costs = common.follower_costs(actor)
    common.report(
        "skrl", skrl.__version__, algorithm.upper(), args, watch.seconds, costs
    )


if __name__ == "__main__":
    main()
