"""Tianshou 2.1 PPO on formation_env/Follower-v0, then J of each follower on paper.

    make example-tianshou                                  # smoke run, own venv
    make example-tianshou EXAMPLE_ARGS="--timesteps 200000"
    .venv-tianshou/bin/python examples/tianshou_ppo.py --timesteps 200000

Tianshou's multi-agent path, ``tianshou.env.PettingZooEnv`` over an AEC env,
reads ``env.rewards`` after each agent's turn and gives agent ``i`` the
reward the env holds at its own turn. Over ``formation_env.env(...)`` (the
AEC form, ``parallel_to_aec``) the robots move only when the last follower
has acted, so the first follower's reward at its own turn is always 0: with
random actions for 100 turns each, ``robot_2`` received 0.0 every time and
``robot_3`` up to 0.062 (MPE2's parallel envs are hit the same way). The
followers of a formation move at once, so no AEC form can give the first
follower its reward at its turn; and its ``obs_next`` there is the next
follower's observation.

So this example uses the env's single-agent Gymnasium face,
``FollowerEnv`` (``formation_env/Follower-v0``): one follower learns while
the other robots run RH-LF. Half of the training envs make ``robot_2`` the
learner and half ``robot_3``, so one shared policy (parameter sharing, as
in MAPPO) learns both followers' roles. On ``paper`` it then drives both
followers at once through ``formation_env.parallel_env``. The env runs
with ``normalize_actions=True`` (``Box(-1, 1)``, mapped onto the limits
(22)), so the policy needs no scaling: ``action_scaling=False`` and
``action_bound_method="clip"`` (Tianshou warns on ``action_scaling=True``
with an actor whose ``max_action`` is 1).
"""

from __future__ import annotations

from typing import Any

import common
import numpy as np
import tianshou
import torch
from tianshou.algorithm.modelfree.ppo import PPO
from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, VectorReplayBuffer
from tianshou.env import DummyVectorEnv
from tianshou.trainer import OnPolicyTrainerParams
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
from torch import nn
from torch.distributions import Distribution, Independent, Normal

from formation_env.follower import FollowerEnv

TRAIN_ENVS = 4
"""Training envs: learners robot_2, robot_3, robot_2, robot_3."""

COLLECT_STEPS = 1024
"""Env steps (over all training envs) collected between two updates."""


def distribution(loc_scale: tuple[torch.Tensor, torch.Tensor]) -> Distribution:
    """A diagonal Gaussian over (v, omega)."""
    loc, scale = loc_scale
    return Independent(Normal(loc, scale), 1)


def main() -> None:
    """Train, then print J of each follower on paper."""
    args = common.parse_args(__doc__.splitlines()[0], timesteps=2048)
    common.seed_everything(args.seed)  # Tianshou samples its batches with numpy

    def make(learner: str) -> Any:
        return lambda: FollowerEnv(
            args.scenario, learner=learner, **common.TRAIN_OPTIONS
        )

    learners = [("robot_2", "robot_3")[i % 2] for i in range(TRAIN_ENVS)]
    train_envs = DummyVectorEnv([make(learner) for learner in learners])
    train_envs.seed([args.seed + i for i in range(TRAIN_ENVS)])
    probe = FollowerEnv(args.scenario, **common.TRAIN_OPTIONS)
    observation_shape = probe.observation_space.shape
    action_shape = probe.action_space.shape
    assert observation_shape is not None and action_shape is not None

    actor = ContinuousActorProbabilistic(
        preprocess_net=Net(
            state_shape=observation_shape, hidden_sizes=(64, 64), activation=nn.Tanh
        ),
        action_shape=action_shape,
        unbounded=True,
    )
    critic = ContinuousCritic(
        preprocess_net=Net(
            state_shape=observation_shape, hidden_sizes=(64, 64), activation=nn.Tanh
        )
    )
    policy = ProbabilisticActorPolicy(
        actor=actor,
        dist_fn=distribution,
        action_space=probe.action_space,
        deterministic_eval=True,
        action_scaling=False,  # the env's Box(-1, 1) needs no scaling
        action_bound_method="clip",
    )
    algorithm = PPO(
        policy=policy,
        critic=critic,
        optim=AdamOptimizerFactory(lr=3e-4),
        max_grad_norm=0.5,
        ent_coef=0.0,
    )
    collect = min(COLLECT_STEPS, args.timesteps)
    collector = Collector(
        algorithm, train_envs, VectorReplayBuffer(collect, TRAIN_ENVS)
    )
    collector.reset()
    with common.Stopwatch() as watch:
        algorithm.run_training(
            OnPolicyTrainerParams(
                training_collector=collector,
                max_epochs=1,
                epoch_num_steps=args.timesteps,
                collection_step_num_env_steps=collect,
                update_step_num_repetitions=5,
                batch_size=256,
                test_collector=None,
                test_step_num_episodes=0,
                verbose=False,
                show_progress=False,
            )
        )

    def act(observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        with torch.no_grad():
            (loc, _), _ = actor(np.stack(list(observations.values())))
        actions = np.clip(loc.numpy(), -1.0, 1.0)  # the mean, clipped as in training
        return dict(zip(observations, actions, strict=True))

    costs = common.follower_costs(act)
    common.report(
        "Tianshou",
        tianshou.__version__,
        "PPO (shared, Follower-v0)",
        args,
        watch.seconds,
        costs,
    )


if __name__ == "__main__":
    main()
