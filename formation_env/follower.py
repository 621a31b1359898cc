"""The formation task as a single-agent Gymnasium env: one follower learns.

``FollowerEnv`` is ``formation_env/Follower-v0``: the formation of
``FormationEnv`` where one follower (the *learner*) is driven by the caller
and every other robot by a policy (the RH-LF law (14)/(23) by default, or
any policy object). Observation, action, reward, episode end and options
are those of the learner in ``FormationEnv``; its info is the learner's
info dict there.

``FollowerVectorEnv`` is its vector form on the batched simulator (the
``vector_entry_point`` of ``formation_env/Follower-v0``): ``N`` formations
stepped at once, with Gymnasium's same-step (the default), next-step or
disabled autoreset (``autoreset_mode``). Copy ``i`` seeded with ``s + i``
runs exactly the episodes of ``FollowerEnv`` reset with ``seed = s + i``,
and the same observations, rewards, ends and infos as ``SyncVectorEnv`` of
``FollowerEnv`` with the same ``autoreset_mode`` (``tests/test_follower.py``
holds them equal).

```python
>>> import gymnasium
>>> import formation_env
>>> env = gymnasium.make("formation_env/Follower-v0", scenario="paper")
>>> observation, info = env.reset(seed=0)
>>> observation.shape
(5,)

```
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from .actions import agent_name
from .batch import BatchedFormationEnv
from .config import split_options
from .env import FormationEnv
from .model.control import rhlf_action
from .model.unicycle import FloatArray
from .sim.layout import INFO_SIZE, info_arrays, info_block

ENV_ID = "formation_env/Follower-v0"
"""The Gymnasium id of ``FollowerEnv`` (and of ``FollowerVectorEnv``)."""

DEFAULT_OTHERS = "rhlf"
"""The policy of the other robots by default: the RH-LF feedback law."""


class OtherRobots:
    """The policy that drives every robot but the learner, on arrays.

    ``"rhlf"`` is the RH-LF feedback law (14) with the gains (23) and the
    env's own law parameters (``formation_env.model.control``); anything else must
    be a policy object with ``act`` (a ``--policy`` spec is resolved by the
    tools first: ``formation_env.evaluation.resolve_policy``).
    """

    def __init__(self, spec: Any, gains: Any) -> None:
        self.spec = spec
        self._gains = gains
        self._policy = None if spec == DEFAULT_OTHERS else _policy_of(spec)

    def reset(self) -> None:
        """Start of an episode (the policy's ``reset``, if it has one)."""
        reset = getattr(self._policy, "reset", None)
        if callable(reset):
            reset()

    def act(self, observation: FloatArray) -> FloatArray:
        """Actions ``(..., 2)`` for observations ``(..., 5)``."""
        if self._policy is None:
            return rhlf_action(observation, self._gains)
        actions = np.asarray(self._policy.act(observation), dtype=np.float64)
        if actions.shape != observation.shape[:-1] + (2,):
            raise ValueError(
                f"the other robots' policy {self.spec!r} returned actions of "
                f"shape {actions.shape} for observations of shape "
                f"{observation.shape}; it must return (..., 2)"
            )
        return actions


def _policy_of(spec: Any) -> Any:
    """The policy object ``spec``, or an error saying what ``others`` takes."""
    if callable(getattr(spec, "act", None)):
        return spec
    hint = ""
    if isinstance(spec, str):
        hint = (
            "; the env resolves no --policy spec: pass the policy, e.g. "
            f"others=formation_env.evaluation.resolve_policy({spec!r})"
        )
    raise ValueError(
        f"others must be {DEFAULT_OTHERS!r} (the RH-LF law) or a policy object "
        f"with act(obs (..., 5)) -> (..., 2), got {spec!r}{hint}"
    )


def _learner_index(possible_agents: Sequence[str], learner: Any) -> int:
    if learner is None:
        return 0 if possible_agents[0] != agent_name(0) else 1
    if learner not in possible_agents:
        raise ValueError(
            f"learner must be one of the agents {list(possible_agents)}, got "
            f"{learner!r}"
        )
    return list(possible_agents).index(learner)


class FollowerEnv(gymnasium.Env[NDArray[np.float32], NDArray[np.float32]]):
    """One follower of the formation task, as a Gymnasium env.

    ## Description

    The formation of ``FormationEnv`` (the paper's leader-follower
    formation tracking, SBOC (4) and SSOC), where the caller drives one
    follower, ``learner``, and ``others`` drives every other robot.

    ## Spaces, reward, episode end

    Those of the learner in ``FormationEnv``: observation ``Box(5,)``
    float32 ``[x_e, y_e, theta_e, v_r, omega_r]``; action ``Box([-0.5,
    -0.5], [0.6, 0.5])`` float32 ``[v, omega]`` (``Box(-1, 1)`` with
    ``normalize_actions=True``), clipped to (22); reward ``-L(e) dt`` (13),
    so an episode's return is ``-J`` of the learner; truncation at the
    scenario's end. The info is the learner's info dict of ``FormationEnv``.

    ## Arguments

    * ``scenario``: a name from ``formation_env.SCENARIOS`` (default ``"paper"``).
    * ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"`` (as for
      ``FormationEnv``).
    * ``learner``: the agent the caller drives (default the first follower,
      ``"robot_2"``).
    * ``others``: the policy of every other robot: ``"rhlf"`` (default, the
      RH-LF feedback law) or a policy object with ``act`` (such as
      ``baselines.KanayamaPolicy()``, or a ``--policy`` spec resolved by
      ``formation_env.evaluation.resolve_policy``).
    * the env options of ``formation_env.config.ENV_OPTIONS`` and the
      scenario's options, as for ``FormationEnv``.

    ## Version history

    * v0: initial version.
    """

    metadata: dict[str, Any] = {
        "render_modes": FormationEnv.metadata["render_modes"],
        "render_fps": FormationEnv.metadata["render_fps"],
    }

    def __init__(
        self,
        scenario: str = "paper",
        render_mode: str | None = None,
        *,
        learner: str | None = None,
        others: Any = DEFAULT_OTHERS,
        **options: Any,
    ) -> None:
        self.formation = FormationEnv(scenario, render_mode, **options)
        agents = self.formation.possible_agents
        self.learner = agents[_learner_index(agents, learner)]
        self.others = OtherRobots(others, self.formation.leader_gains)
        self.render_mode = render_mode
        self.observation_space = self.formation.observation_space(self.learner)
        self.action_space = self.formation.action_space(self.learner)
        self._others = [a for a in agents if a != self.learner]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode; ``seed`` makes it reproducible.

        Bit for bit on one machine with one set of library versions; across
        machines the floats agree to about 1e-6 relative.
        """
        super().reset(seed=seed)
        observations, infos = self.formation.reset(seed=seed, options=options)
        self.others.reset()
        self._observations = observations
        return observations[self.learner], infos[self.learner]

    def step(
        self, action: Any
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Apply the learner's action (and the others') for one ``dt``."""
        actions = {self.learner: action}
        if self._others:
            own = np.stack([self._observations[a] for a in self._others])
            others = self.others.act(own.astype(np.float64))
            actions.update(zip(self._others, others, strict=True))
        observations, rewards, terms, truncs, infos = self.formation.step(actions)
        self._observations = observations
        learner = self.learner
        return (
            observations[learner],
            rewards[learner],
            terms[learner],
            truncs[learner],
            infos[learner],
        )

    def render(self) -> NDArray[np.uint8] | None:
        """The formation's frame (see ``FormationEnv.render``)."""
        return self.formation.render()

    def close(self) -> None:
        """Close the render window, if any."""
        self.formation.close()


DEFAULT_AUTORESET = AutoresetMode.SAME_STEP
"""``FollowerVectorEnv``'s autoreset mode by default (that of its first version)."""


def autoreset_mode_of(value: Any) -> AutoresetMode:
    """``value`` as an ``AutoresetMode`` (the enum or its string value)."""
    if isinstance(value, AutoresetMode):
        return value
    try:
        return AutoresetMode(value)
    except ValueError:
        allowed = ", ".join(repr(mode.value) for mode in AutoresetMode)
        raise ValueError(
            "autoreset_mode must be a gymnasium.vector.AutoresetMode or one of "
            f"{allowed}, got {value!r}"
        ) from None


class FollowerVectorEnv(VectorEnv):
    """``num_envs`` copies of ``FollowerEnv`` on the batched simulator.

    Gymnasium's three autoreset modes (``autoreset_mode``, also in
    ``metadata["autoreset_mode"]``), each as ``SyncVectorEnv`` runs it:

    * ``SAME_STEP`` (the default): where an episode ends, the returned
      observation is the first of the next episode, and ``info["final_obs"]``
      / ``info["final_info"]`` hold the last ones (masks ``info["_final_obs"]``,
      ``info["_final_info"]``).
    * ``NEXT_STEP`` (``SyncVectorEnv``'s default, the one Gymnasium's
      observation wrappers such as ``NormalizeObservation`` take): the step
      that ends an episode returns its last observation and info; the next
      step of that copy ignores its action and returns the first
      observation and info of the next episode, reward 0, not terminated,
      not truncated.
    * ``DISABLED``: an ended copy must be reset by the caller,
      ``reset(options={"reset_mask": mask})``, before the next step.

    ``reset(options={"reset_mask": mask})`` (a boolean array ``(N,)``) resets
    only the copies in ``mask`` in every mode (``seed`` as for all: copy ``i``
    from ``seed + i``); the infos of the others are masked out. Infos are
    dicts of arrays with a mask ``"_" + key`` per key.

    Args:
        num_envs: The number of copies ``N``.
        scenario: As ``FollowerEnv``.
        render_mode: Only ``None`` (render the single env instead).
        learner: As ``FollowerEnv``.
        others: As ``FollowerEnv``.
        autoreset_mode: A ``gymnasium.vector.AutoresetMode`` or its value
            (``"SameStep"``, ``"NextStep"``, ``"Disabled"``).
        **options: As ``FollowerEnv``.
    """

    metadata: dict[str, Any] = {"autoreset_mode": DEFAULT_AUTORESET}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str = "paper",
        render_mode: str | None = None,
        *,
        learner: str | None = None,
        others: Any = DEFAULT_OTHERS,
        autoreset_mode: AutoresetMode | str = DEFAULT_AUTORESET,
        **options: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(
                f"FollowerVectorEnv does not render (render_mode={render_mode!r}); "
                "render a FollowerEnv instead"
            )
        self.autoreset_mode = autoreset_mode_of(autoreset_mode)
        # The class's metadata stays as it is (as SyncVectorEnv copies it).
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        env_options, scenario_options = split_options(options)
        self.batch = BatchedFormationEnv(
            num_envs,
            scenario,
            scenario_options,
            auto_reset=self.autoreset_mode == AutoresetMode.SAME_STEP,
            with_formation=True,
            **env_options,
        )
        batch = self.batch
        single = FollowerEnv(scenario, None, learner=learner, **options)
        self.learner = single.learner
        self._index = batch.possible_agents.index(self.learner)
        self._other = np.array(
            [i for i in range(batch.n_agents) if i != self._index], dtype=np.intp
        )
        self.others = OtherRobots(others, batch.leader_gains)
        self.num_envs = batch.num_formations
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = batch_space(single.observation_space, self.num_envs)
        self.action_space = batch_space(single.action_space, self.num_envs)
        self._extra_keys = single.formation.extra_info_keys
        self._obs: NDArray[np.float32] | None = None
        # Copies whose episode ended on the last step (NEXT_STEP, DISABLED).
        self._ended = np.zeros(self.num_envs, dtype=bool)

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start new episodes in every copy (copy ``i`` from ``seed + i``).

        With ``options={"reset_mask": mask}``, in the copies of ``mask`` only.
        """
        mask = self._reset_mask(options)
        if mask is None:
            obs = self.batch.reset(seed=seed)
            self.others.reset()
            self._ended[:] = False
        else:
            obs = self.batch.reset(seed=seed, slots=mask)
            self._ended[mask] = False
        self._obs = obs
        infos = self._infos(self._reset_rows(None), None)
        if mask is not None:
            infos = _masked(infos, mask)
        return obs[:, self._index].copy(), infos

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Step every copy with the learners' actions ``(N, 2)``."""
        if self._obs is None:
            raise RuntimeError("call reset() first")
        batch = self.batch
        value = np.asarray(actions, dtype=np.float64)
        if value.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions must have shape (num_envs, 2) = ({self.num_envs}, 2), "
                f"got {value.shape}"
            )
        restart = self._restarting()
        full = np.empty((self.num_envs, batch.n_agents, 2))
        full[:, self._index] = value
        if self._other.size:
            own = self._obs[:, self._other].astype(np.float64)
            full[:, self._other] = self.others.act(own)
        rows = np.empty((self.num_envs, batch.n_agents, INFO_SIZE))
        bad = ~np.isfinite(value).all(axis=1)
        if restart is not None:
            bad &= ~restart  # their actions are ignored
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"action of copy {first} must be finite, got {value[first]}; "
                "nothing was stepped"
            )
        out = batch.step_finite(full, rows, restart)
        self._obs = out.observation
        i = self._index
        infos = self._infos(rows[:, i], out)
        ended = out.terminated | out.truncated
        if self.autoreset_mode != AutoresetMode.SAME_STEP:
            self._ended = ended
            if restart is not None:
                self._put_reset_infos(infos, np.flatnonzero(restart))
        elif ended.any():
            where = np.flatnonzero(ended)
            final = self._infos(rows[:, i], out, final=True)
            infos["final_obs"] = np.full(self.num_envs, None, dtype=object)
            for b in where.tolist():
                infos["final_obs"][b] = out.final_observation[b, i]
            infos["_final_obs"] = ended.copy()
            infos["final_info"] = _masked(final, ended)
            infos["_final_info"] = ended.copy()
            self._put_reset_infos(infos, where)
        return (
            out.observation[:, i].copy(),
            out.reward[:, i].copy(),
            out.terminated.copy(),
            out.truncated.copy(),
            infos,
        )

    # ------------------------------------------------------------- helpers

    def _restarting(self) -> NDArray[np.bool_] | None:
        """The copies that restart at this step instead of stepping (NEXT_STEP)."""
        if not self._ended.any():
            return None
        if self.autoreset_mode == AutoresetMode.DISABLED:
            raise RuntimeError(
                f"copies {np.flatnonzero(self._ended).tolist()} have ended "
                "(autoreset_mode=DISABLED): reset them first, "
                "reset(options={'reset_mask': mask}); nothing was stepped"
            )
        return self._ended

    def _reset_mask(self, options: dict[str, Any] | None) -> NDArray[np.bool_] | None:
        """``options["reset_mask"]``, checked as ``SyncVectorEnv`` does, or None."""
        if not options or "reset_mask" not in options:
            return None
        mask = options["reset_mask"]
        n = self.num_envs
        if not isinstance(mask, np.ndarray):
            wrong = f"got a {type(mask).__name__}"
        elif mask.dtype != np.bool_ or mask.shape != (n,):
            wrong = f"got an array of shape {mask.shape} and dtype {mask.dtype}"
        elif not mask.any():
            wrong = "got no True"
        else:
            wrong = ""
        if wrong:
            raise ValueError(
                f"options['reset_mask'] must be a numpy bool array of shape ({n},) "
                f"with at least one True, {wrong}"
            )
        if self._obs is None:
            raise RuntimeError("call reset() without a reset_mask first")
        return mask

    def _put_reset_infos(self, infos: dict[str, Any], where: NDArray[np.intp]) -> None:
        """Write the reset infos of the restarted copies ``where`` into ``infos``."""
        restarted = self._reset_rows(where)
        for key, value in self._infos(restarted, None, where=where).items():
            if not key.startswith("_"):
                infos[key][where] = value[where]

    def _reset_rows(self, where: NDArray[np.intp] | None) -> FloatArray:
        """``(N, INFO_SIZE)`` the learner's info block of the current state."""
        robot = int(self.batch.agent_rows[self._index])
        return info_block(self.batch.sim.state[:, :, robot])

    def _infos(
        self,
        rows: FloatArray,
        out: Any,
        final: bool = False,
        where: NDArray[np.intp] | None = None,
    ) -> dict[str, Any]:
        """The learner's infos as arrays ``(N, ...)`` with their masks."""
        n = self.num_envs
        clipped = (
            np.zeros(n, dtype=bool)
            if out is None or where is not None
            else out.clipped[:, self._index].copy()
        )
        infos: dict[str, Any] = info_arrays(rows)
        infos["clipped"] = clipped
        if self._extra_keys:
            infos.update(self._extra_infos(out, final, where))
        for key in list(infos):
            infos[f"_{key}"] = np.ones(n, dtype=bool)
        return infos

    def _extra_infos(
        self, out: Any, final: bool, where: NDArray[np.intp] | None
    ) -> dict[str, Any]:
        """The realism entries (distances, contacts, avoidance) of the learner."""
        robot = int(self.batch.agent_rows[self._index])
        sim, keys, n = self.batch.sim, self._extra_keys, self.num_envs
        extra: dict[str, Any] = {}
        if "robot_distance" in keys:
            safety = sim.safety
            if out is not None and out.robot_distance is not None and where is None:
                distance, contact = out.robot_distance, out.contact
                obstacle = out.obstacle_distance
            else:
                assert safety is not None
                distance, contact = safety.robot_distance, safety.contact
                obstacle = safety.obstacle_distance
            extra["robot_distance"] = distance[:, robot].copy()
            extra["contact"] = contact[:, robot].copy()
            if "obstacle_distance" in keys:
                extra["obstacle_distance"] = obstacle[:, robot].copy()
        if "avoiding" in keys:
            if out is None or out.avoiding is None or where is not None:
                extra["avoiding"] = np.zeros(n, dtype=bool)
            else:
                extra["avoiding"] = out.avoiding[:, robot].copy()
        return extra


def _masked(infos: dict[str, Any], mask: NDArray[np.bool_]) -> dict[str, Any]:
    """``infos`` with every mask ``"_" + key`` set to ``mask`` (final infos)."""
    result: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_"):
            result[key] = mask.copy()
        else:
            result[key] = np.where(
                mask.reshape((-1,) + (1,) * (np.ndim(value) - 1)), value, 0
            ).astype(value.dtype)
    return result
