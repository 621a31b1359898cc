"""AgileRL 2.58 MATD3 or MADDPG on the formation env, then J of each follower on paper.

    make example-agilerl                                    # smoke run, own venv
    make example-agilerl EXAMPLE_ARGS="--timesteps 200000 --algorithm maddpg"
    .venv-agilerl/bin/python examples/agilerl_matd3.py --timesteps 200000

``make example-agilerl`` builds ``.venv-agilerl`` with ``torch==2.13.0``,
``agilerl==2.58.0`` and ``peft==0.22.0`` on one pip line: AgileRL 2.58
imports ``peft`` at ``import agilerl.algorithms`` though only its ``llm``
extras declare it (``ModuleNotFoundError: No module named 'peft'``). It
pins ``pettingzoo<1.27`` and ``tensordict==0.13.0``, so this venv runs the
env under PettingZoo 1.26.

The env is ``formation_env.parallel_env`` as it is, vectorized by AgileRL's
own ``AsyncPettingZooVecEnv`` (``NUM_ENVS`` worker processes, automatic
resets), with ``normalize_actions=True`` (AgileRL's continuous actors squash
to ``[-1, 1]``) and a finite observation Box (``observation_bound``).
AgileRL's exploration noise has one row per env: the algorithm must be made
with ``vect_noise_dim=NUM_ENVS`` (its default is 1), or resetting the noise
of env 1 at its first episode end fails with ``IndexError: index 1 is out
of bounds for dimension 0 with size 1``. Training is AgileRL's own
``train_multi_agent_off_policy`` loop on a population of one agent (no
evolution); after it the actors run deterministically
(``set_training_mode(False)``: no noise). That loop resets the envs
without a seed, so each env is seeded when it is made (``reset(seed=s +
i)``); its later resets go on from that generator.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from importlib.metadata import version

import common
import numpy as np
from agilerl.algorithms import MADDPG, MATD3
from agilerl.components.replay_buffer import ReplayBuffer
from agilerl.training.train_multi_agent_off_policy import (
    train_multi_agent_off_policy,
)
from agilerl.vector.pz_async_vec_env import AsyncPettingZooVecEnv

import formation_env

NUM_ENVS = 2
"""AgileRL env workers (one per core here)."""

ALGORITHMS = {"matd3": MATD3, "maddpg": MADDPG}


def main() -> None:
    """Train, then print J of each follower on paper."""
    args = common.parse_args(__doc__.splitlines()[0], 2000, tuple(ALGORITHMS))
    common.seed_everything(args.seed)

    def make(index: int) -> Callable[[], formation_env.FormationEnv]:
        def seeded() -> formation_env.FormationEnv:
            env = formation_env.parallel_env(args.scenario, **common.TRAIN_OPTIONS)
            # AgileRL's loop resets without a seed: seed each env's generator
            # here (env i gets seed + i), and its later resets go on from it
            env.reset(seed=args.seed + index)
            return env

        return seeded

    env = AsyncPettingZooVecEnv([make(i) for i in range(NUM_ENVS)])
    probe = formation_env.parallel_env(args.scenario, **common.TRAIN_OPTIONS)
    agents = list(probe.possible_agents)
    algorithm = ALGORITHMS[args.algorithm](
        observation_spaces=[probe.observation_space(a) for a in agents],
        action_spaces=[probe.action_space(a) for a in agents],
        agent_ids=agents,
        vect_noise_dim=NUM_ENVS,  # one noise row per env
        batch_size=256,
        lr_actor=1e-3,
        lr_critic=1e-3,
        learn_step=NUM_ENVS * 5,
        gamma=0.99,
        net_config={"latent_dim": 64, "encoder_config": {"hidden_size": [64]}},
    )
    memory = ReplayBuffer(max_size=max(args.timesteps, 1000))
    with common.Stopwatch() as watch, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # AgileRL warns on every unused option
        population, _ = train_multi_agent_off_policy(
            env,
            "formation_env",
            args.algorithm.upper(),
            [algorithm],
            memory,
            max_steps=args.timesteps,
            evo_steps=min(args.timesteps, 10_000),
            eval_loop=1,
            learning_delay=0,
            verbose=False,
        )
    env.close()
    trained = population[0]
    trained.set_training_mode(False)

    def act(observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        batch = {a: np.asarray(o)[None] for a, o in observations.items()}
        actions, _ = trained.get_action(obs=batch)
        return {a: np.asarray(actions[a])[0] for a in observations}

    costs = common.follower_costs(act)
    common.report(
        "AgileRL",
        version("agilerl"),  # agilerl has no __version__
        args.algorithm.upper(),
        args,
        watch.seconds,
        costs,
    )


if __name__ == "__main__":
    main()
