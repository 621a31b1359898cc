"""SuperSuit 3.11 + Stable-Baselines3 PPO (one policy shared by every follower).

    python examples/supersuit_sb3.py                        # smoke run
    python examples/supersuit_sb3.py --timesteps 500000

Install: ``pip install -e ".[supersuit]"`` (SuperSuit, SB3 and torch).

SuperSuit turns the parallel env into an SB3 ``VecEnv`` with one slot per
follower (``pettingzoo_env_to_vec_env_v1``) and concatenates copies of it
(``concat_vec_envs_v1``, which cloudpickles the env: each copy draws its own
episodes, the env's generator being made on first use). What it does not
do, and this example does:

* **time limits**: its SB3 wrapper folds truncations into ``dones`` without
  ``info["TimeLimit.truncated"]``, so PPO would take the last step of every
  episode as terminal (every episode here ends by truncation). The env is
  wrapped in ``formation_env.time_limit_info.TimeLimitInfo``, which puts the
  flag in the infos; SuperSuit passes it through and SB3 bootstraps.
* **seeding**: SuperSuit's SB3 ``VecEnv`` has no working ``seed``: both
  ``venv.seed(s)`` and ``venv.reset(seed=s)`` raise ``AttributeError:
  'ConcatVecEnv' object has no attribute 'seed'``, and so does
  ``PPO(..., seed=s)``, which calls it. The copies are seeded through the
  ``ConcatVecEnv`` inside, ``vec.venv.reset(seed=s)`` (copy ``i`` gets
  ``s + i``; SB3's later unseeded resets go on from there), and torch and
  numpy by SB3's ``set_random_seed(s)``.
* **actions**: ``normalize_actions=True`` gives PPO the symmetric
  ``Box(-1, 1)`` its Gaussian policy and clipping assume.

``agents.FormationVecEnv`` (docs/batched.md) does all of this natively on
the batched simulator, and faster.
"""

from __future__ import annotations

import common
import numpy as np
import stable_baselines3
import supersuit
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecMonitor

import formation_env
from formation_env.time_limit_info import TimeLimitInfo

COPIES = 4
"""Copies of the formation: ``COPIES * 2`` SB3 slots on a 3-robot formation."""


def make_venv(scenario: str, seed: int) -> VecMonitor:
    """The SB3 ``VecEnv`` of ``COPIES`` formations, one slot per follower."""
    env = TimeLimitInfo(formation_env.parallel_env(scenario, **common.TRAIN_OPTIONS))
    vec = supersuit.pettingzoo_env_to_vec_env_v1(env)
    vec = supersuit.concat_vec_envs_v1(
        vec, COPIES, num_cpus=0, base_class="stable_baselines3"
    )
    vec.venv.reset(seed=seed)  # SuperSuit's ConcatVecEnv: copy i gets seed + i
    return VecMonitor(vec)


def main() -> None:
    """Train, then print J of each follower on paper."""
    args = common.parse_args(__doc__.splitlines()[0], timesteps=2048)
    common.seed_everything(args.seed)
    venv = make_venv(args.scenario, args.seed)
    set_random_seed(args.seed)  # not PPO(seed=...): it calls venv.seed, see above
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, verbose=0)
    with common.Stopwatch() as watch:
        model.learn(args.timesteps)

    def act(observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        stacked = np.stack(list(observations.values()))
        actions, _ = model.predict(stacked, deterministic=True)
        return dict(zip(observations, actions, strict=True))

    costs = common.follower_costs(act)
    version = f"{supersuit.__version__} + SB3 {stable_baselines3.__version__}"
    common.report("SuperSuit", version, "PPO (shared)", args, watch.seconds, costs)


if __name__ == "__main__":
    main()
