"""BenchMARL 1.5 MAPPO, IPPO or MADDPG on the formation env as a custom task.

    make example-benchmarl                                  # smoke run, own venv
    make example-benchmarl EXAMPLE_ARGS="--timesteps 300000 --algorithm ippo"
    .venv-benchmarl/bin/python examples/benchmarl_mappo.py --algorithm maddpg

BenchMARL 1.5.2 pins ``torchrl < 0.12`` (it runs on torchrl 0.11.1 and
tensordict 0.11.0), older than the main venv's torchrl 0.15, and a plain
``pip install benchmarl`` upgrades torch to a CUDA build: ``make
example-benchmarl`` builds ``.venv-benchmarl`` with ``torch==2.13.0`` on the
same pip line.

BenchMARL takes a task as a ``TaskClass``: ``FormationTask`` below builds
TorchRL's ``PettingZooWrapper`` over ``formation_env.parallel_env`` as it is
(one group ``robot``, no action mask, the env's ``state()`` for the
centralised critics of MAPPO and MADDPG) and tells BenchMARL its specs and
its episode length. Actions are continuous in ``Box(-1, 1)``
(``normalize_actions=True``); the observation Box is finite
(``observation_bound``). Loggers are off (BenchMARL's default,
``[csv, wandb]``, fails with ``ImportError: wandb could not be imported``:
wandb is not among its dependencies, and it logs to the network) and so
are its evaluation runs; the J here
is measured on ``paper`` through the env after training.
"""

from __future__ import annotations

import copy
import tempfile
from collections.abc import Callable
from typing import Any

import benchmarl
import common
import numpy as np
import torch
from benchmarl.algorithms import IppoConfig, MaddpgConfig, MappoConfig
from benchmarl.environments.pettingzoo.common import PettingZooClass
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from tensordict import TensorDict
from torchrl.envs import EnvBase
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import ExplorationType, set_exploration_type

import formation_env

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig, "maddpg": MaddpgConfig}


class FormationTask(PettingZooClass):
    """The formation env as a BenchMARL task (config: scenario and env options)."""

    def get_env_fun(
        self,
        num_envs: int,
        continuous_actions: bool,
        seed: int | None,
        device: Any,
    ) -> Callable[[], EnvBase]:
        """A factory of TorchRL envs over ``formation_env.parallel_env``."""
        config = copy.deepcopy(self.config)
        return lambda: PettingZooWrapper(
            formation_env.parallel_env(**config),
            use_mask=False,  # every follower acts at every step
            categorical_actions=False,
            return_state=True,
            done_on_any=False,
            seed=seed,
            device=device,
        )

    def supports_continuous_actions(self) -> bool:
        """Actions are (v, omega)."""
        return True

    def supports_discrete_actions(self) -> bool:
        """No discrete actions."""
        return False

    def has_state(self) -> bool:
        """``state()``: poses, errors and reference velocities of every robot."""
        return True

    def max_steps(self, env: EnvBase) -> int:
        """The episode's length in steps (of a probe episode of the scenario)."""
        probe = formation_env.parallel_env(**self.config)
        probe.reset(seed=0)
        assert probe.sim is not None
        return int(probe.sim.num_steps[0])

    @staticmethod
    def env_name() -> str:
        """The name BenchMARL logs the task under."""
        return "formation_env"


def main() -> None:
    """Train, then print J of each follower on paper."""
    args = common.parse_args(__doc__.splitlines()[0], 6000, tuple(ALGORITHMS))
    common.seed_everything(args.seed)  # Experiment(seed=) seeds them again
    task = FormationTask(
        "FORMATION", {"scenario": args.scenario, **common.TRAIN_OPTIONS}
    )
    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = config.buffer_device = "cpu"
    config.loggers = []
    config.create_json = False
    config.evaluation = False
    config.render = False
    config.checkpoint_at_end = False
    config.save_folder = tempfile.mkdtemp(prefix="benchmarl-")
    config.lr = 3e-4
    config.max_n_frames = args.timesteps
    batch = min(3000, args.timesteps)
    config.on_policy_collected_frames_per_batch = batch
    config.on_policy_n_envs_per_worker = 2
    config.on_policy_n_minibatch_iters = 10
    config.on_policy_minibatch_size = 400
    config.off_policy_collected_frames_per_batch = batch
    config.off_policy_n_envs_per_worker = 2
    config.off_policy_n_optimizer_steps = 100
    config.off_policy_init_random_frames = 0
    config.off_policy_memory_size = max(args.timesteps, batch)
    experiment = Experiment(
        task=task,
        algorithm_config=ALGORITHMS[args.algorithm].get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=args.seed,
        config=config,
    )
    with common.Stopwatch() as watch:
        experiment.run()
    policy = experiment.policy

    def act(observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = list(observations)
        stacked = torch.as_tensor(np.stack([observations[a] for a in agents]))
        inputs = TensorDict({("robot", "observation"): stacked[None]}, batch_size=[1])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            actions = policy(inputs)["robot", "action"][0].numpy()
        return dict(zip(agents, actions, strict=True))

    costs = common.follower_costs(act)
    common.report(
        "BenchMARL",
        benchmarl.__version__,
        args.algorithm.upper(),
        args,
        watch.seconds,
        costs,
    )


if __name__ == "__main__":
    main()
