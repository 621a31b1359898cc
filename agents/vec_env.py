"""A stable-baselines3 ``VecEnv`` over ``BatchedFormationEnv``: one slot per follower.

``FormationVecEnv(num_formations, ...)`` runs ``B`` formations of ``n``
robots in one process and exposes one VecEnv slot per (formation, agent):
``num_envs = B m`` with ``m = n - 1`` followers (``n`` with
``leader="agent"``), slot ``b m + j`` for agent ``j`` of formation ``b``. One
shared policy thus drives every follower. Unlike SuperSuit's conversion:

- a time-limit end is a truncation: ``dones`` is True, and the slot's info
  has ``TimeLimit.truncated = True`` and ``terminal_observation``, so that
  PPO bootstraps the value of the last state;
- ``seed(s)`` and ``reset()`` work: formation ``b`` draws from
  ``default_rng(s + b)`` (so its slots report the seed ``s + b``), and every
  formation has its own generator, so every slot gets its own episodes;
- the action space is ``Box(-1, 1, (2,))``, mapped affinely onto the input
  limits (22), as PPO's Gaussian policy expects.

Formations reset automatically when their episode ends (every slot of a
formation ends together).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from formation_env.batch import BatchedFormationEnv

OBS_DIM = 5


class FormationVecEnv(VecEnv):
    """``B`` formations as ``B m`` VecEnv slots, one per agent, with auto-reset.

    Args:
        num_formations: ``B``.
        scenario: A scenario name, or one per formation.
        scenario_options: The scenario's options, or one mapping per formation.
        seed: Seeds the formations at the first ``reset`` (as ``seed(seed)``).
        **env_options: ``leader``, ``max_cycles``, ``dt``, ``weights``,
            ``leader_gains``, ``prefetch`` and the realism options of
            ``BatchedFormationEnv`` (actions are always normalized).
            ``prefetch=True`` draws randomized episodes in a worker process;
            ``close()`` stops it.
    """

    render_mode: str | None = None

    def __init__(
        self,
        num_formations: int = 8,
        scenario: str | Sequence[str] = "paper",
        scenario_options: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
        *,
        seed: int | None = None,
        **env_options: Any,
    ) -> None:
        if "normalize_actions" in env_options:
            raise ValueError("FormationVecEnv always normalizes actions to Box(-1, 1)")
        self.batch = BatchedFormationEnv(
            num_formations,
            scenario,
            scenario_options,
            normalize_actions=True,
            auto_reset=True,
            **env_options,
        )
        self.num_formations = self.batch.num_formations
        self.n_agents = self.batch.n_agents
        low, high = self.batch.observation_low, self.batch.observation_high
        super().__init__(
            num_envs=self.num_formations * self.n_agents,
            observation_space=gymnasium.spaces.Box(low, high, dtype=np.float32),
            action_space=gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
        )
        self._actions: np.ndarray | None = None
        self._formation_seeds: list[int | None] | None = None
        self._slot_formation = np.repeat(np.arange(self.num_formations), self.n_agents)
        if seed is not None:
            self.seed(seed)

    # --------------------------------------------------------------- VecEnv

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next ``reset``: formation ``b`` from ``seed + b``.

        Returns:
            The seed of every slot (the seed of its formation).
        """
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._formation_seeds = [int(seed) + b for b in range(self.num_formations)]
        return [self._formation_seeds[b] for b in self._slot_formation]

    def reset(self) -> VecEnvObs:
        """Start new episodes in every formation; returns ``(B m, 5)`` float32."""
        seeds = self._formation_seeds
        self._formation_seeds = None
        self._reset_seeds()
        self._reset_options()
        obs = self.batch.reset(seed=seeds)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._actions = None
        return obs.reshape(self.num_envs, OBS_DIM)

    def step_async(self, actions: np.ndarray) -> None:
        """Store ``(B m, 2)`` actions for ``step_wait``."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """Step every formation; ends are truncations with ``terminal_observation``."""
        if self._actions is None:
            raise RuntimeError("call step_async(actions) before step_wait()")
        actions = np.asarray(self._actions).reshape(
            self.num_formations, self.n_agents, 2
        )
        self._actions = None
        out = self.batch.step(actions)
        obs = out.observation.reshape(self.num_envs, OBS_DIM)
        rewards = out.reward.astype(np.float32).reshape(self.num_envs)
        ended = out.truncated | out.terminated
        dones = ended[self._slot_formation]
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if ended.any():
            final = out.final_observation
            truncated = out.truncated & ~out.terminated
            for b in np.flatnonzero(ended).tolist():
                for j in range(self.n_agents):
                    info = infos[b * self.n_agents + j]
                    info["terminal_observation"] = final[b, j].copy()
                    info["TimeLimit.truncated"] = bool(truncated[b])
        return obs, rewards, dones, infos

    def close(self) -> None:
        """Stop the batched env's prefetch worker, if any."""
        self.batch.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The batched env's attribute ``attr_name``, once per slot in ``indices``."""
        value = getattr(self._target(attr_name), attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(
        self, attr_name: str, value: Any, indices: VecEnvIndices = None
    ) -> None:
        """Set an attribute of the batched env (shared by every slot)."""
        setattr(self._target(attr_name), attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the batched env once; its result for every slot."""
        result = getattr(self._target(method_name), method_name)(
            *method_args, **method_kwargs
        )
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gymnasium.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """No slot is a wrapped gymnasium env."""
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Nothing to draw (use ``FormationEnv`` with a render mode)."""
        return [None for _ in range(self.num_envs)]

    # -------------------------------------------------------------- helpers

    def _target(self, name: str) -> Any:
        if name == "render_mode" or not hasattr(self.batch, name):
            if name == "render_mode":
                return self
            raise AttributeError(f"BatchedFormationEnv has no attribute {name!r}")
        return self.batch

    def _indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices
