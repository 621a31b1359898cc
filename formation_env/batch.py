"""``B`` formation episodes stepped at once, with per-formation seeds and auto-reset.

``BatchedFormationEnv`` is the array form of ``FormationEnv``: actions
``(B, m, 2)`` for the ``m`` agents of each of ``B`` formations in, and
observations ``(B, m, 5)``, rewards ``(B, m)`` and end flags ``(B,)`` out,
all from one ``FormationSimulator``. Every formation has its own scenario
(one name for all, or one per formation), its own ``np.random.Generator``
and its own episode clock; a formation whose episode ends starts the next
one at once (auto-reset), drawing it from its own generator exactly as
``FormationEnv.reset()`` would. So formation ``b`` seeded with ``s`` runs the
same episodes as a ``FormationEnv`` reset with ``seed=s``, bit for bit.

numpy and the compiled kernels (``formation_env.kernels``), no torch;
``agents.vec_env`` puts a stable-baselines3 ``VecEnv`` over it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kernels
from .control import RHLFGains
from .prefetch import EpisodePrefetcher, PrefetchError
from .realism import RealismOptions, episode_realism, realism_options, sim_realism
from .reference import ReferenceTable
from .scenarios import Scenario
from .simulator import EpisodeSource, FormationSimulator, check_env_options
from .tracking import CostWeights
from .unicycle import FloatArray, InputLimits

COLLECT_EVERY = 16
"""With ``prefetch``: steps between receiving the worker's episodes."""

SeedLike = int | Sequence[int | None] | None
"""A base seed (formation ``b`` gets ``seed + b``), one seed per formation, or None."""


class BatchStep(NamedTuple):
    """What ``BatchedFormationEnv.step`` returns (``m`` agents per formation).

    ``final_observation`` is the observation at the end of the step, before
    any auto-reset: for the formations whose episode just ended it is their
    last observation, and ``observation`` is already the first one of their
    next episode. Where no episode ended it is ``observation`` itself.
    """

    observation: NDArray[np.float32]  # (B, m, 5)
    reward: FloatArray  # (B, m) -L dt (and the contact penalty)
    terminated: NDArray[np.bool_]  # (B,) a contact ended it (terminate_on_contact)
    truncated: NDArray[np.bool_]  # (B,) the episode reached its time limit
    final_observation: NDArray[np.float32]  # (B, m, 5) before auto-reset
    clipped: NDArray[np.bool_]  # (B, m) the agent's action was clipped
    # With safety_radius (else None), of the step's end, before auto-reset:
    robot_distance: FloatArray | None = None  # (B, n) to the nearest robot, m
    obstacle_distance: FloatArray | None = None  # (B, n) signed (1e6: none), m
    contact: NDArray[np.bool_] | None = None  # (B, n) touching a robot or obstacle
    avoiding: NDArray[np.bool_] | None = None  # (B, n) the A3 layer overrode it


class BatchedFormationEnv:
    """``B`` formations of the formation task, on arrays, with auto-reset.

    Agents, observations, actions and rewards are those of ``FormationEnv``
    (one row per agent ``robot_2 .. robot_n``, or ``robot_1 ..`` with
    ``leader="agent"``), in float32 for observations and float64 for rewards.

    Args:
        num_formations: ``B``.
        scenario: A scenario name for every formation, or one per formation
            (all with the same number of robots).
        scenario_options: The scenario's options, or one mapping per formation.
        leader: ``"rhlf"`` (default), ``"ideal"`` or ``"agent"``.
        normalize_actions: Actions in ``[-1, 1]``, mapped affinely onto (22).
        max_cycles: An upper bound on the episode's steps (default None).
        dt: The control period in s.
        weights: ``(q1, q2, q3)`` of the stage cost (13).
        leader_gains: ``RHLFGains`` of the leader's RH-LF law.
        auto_reset: Start a formation's next episode as soon as one ends.
        prefetch: Draw the next episodes of randomized scenarios ahead, in a
            worker process (``formation_env.prefetch``): the same episodes,
            bit for bit, off the stepping process (not with pose or actuator
            noise, which also draw from the formations' generators). Call
            ``close()`` to stop the worker.
        **realism: The realism options of ``FormationEnv`` (``pose_noise``,
            ``actuator_noise``, ``delay``, ``robot_limits``,
            ``safety_radius``, ``terminate_on_contact``, ``contact_penalty``,
            ``avoidance``, ``avoidance_distance``), the same for every
            formation; all off by default.
    """

    def __init__(
        self,
        num_formations: int,
        scenario: str | Sequence[str] = "paper",
        scenario_options: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
        *,
        leader: str = "rhlf",
        normalize_actions: bool = False,
        max_cycles: int | None = None,
        dt: float = 0.1,
        weights: tuple[float, float, float] | CostWeights = (0.1, 0.1, 0.05),
        leader_gains: RHLFGains | None = None,
        auto_reset: bool = True,
        prefetch: bool = False,
        **realism: Any,
    ) -> None:
        if not (isinstance(num_formations, (int, np.integer)) and num_formations > 0):
            raise ValueError(
                f"num_formations must be a positive integer, got {num_formations!r}"
            )
        batch = int(num_formations)
        names = [scenario] * batch if isinstance(scenario, str) else list(scenario)
        if len(names) != batch:
            raise ValueError(f"need {batch} scenario names, got {len(names)}")
        if scenario_options is None or isinstance(scenario_options, Mapping):
            options = [dict(scenario_options or {})] * batch
        else:
            options = [dict(o) for o in scenario_options]
        if len(options) != batch:
            raise ValueError(
                f"need {batch} scenario option mappings, got {len(options)}"
            )
        weights = check_env_options(
            leader, dt, max_cycles, weights, leader_gains, normalize_actions
        )
        self.num_formations = batch
        self.leader = leader
        self.normalize_actions = bool(normalize_actions)
        self.max_cycles = max_cycles
        self.dt = float(dt)
        self.weights = weights
        self.leader_gains = leader_gains or RHLFGains(weights=self.weights)
        self.limits: InputLimits = self.leader_gains.limits
        self.auto_reset = bool(auto_reset)

        # One source per distinct (scenario, options); formations share them.
        sources: dict[str, EpisodeSource] = {}
        self._sources: list[EpisodeSource] = []
        for name, opts in zip(names, options, strict=True):
            key = f"{name}|{sorted(opts.items())!r}"
            if key not in sources:
                sources[key] = EpisodeSource(name, opts, self.dt, self.limits)
            self._sources.append(sources[key])
        counts = {s.n_robots for s in self._sources}
        if len(counts) != 1:
            raise ValueError(
                f"every formation needs the same number of robots, got {sorted(counts)}"
            )
        n = counts.pop()
        self.n_robots = n
        self.agent_rows = np.arange(0 if leader == "agent" else 1, n, dtype=np.intp)
        self.possible_agents = [f"robot_{j + 1}" for j in self.agent_rows]
        self.n_agents = len(self.possible_agents)
        self.realism: RealismOptions = realism_options(n, **realism)
        distinct = list(dict.fromkeys(self._sources))
        self._sim_realism = sim_realism(
            self.realism, [s.first for s in distinct], [s.max_delay for s in distinct]
        )
        self._report_safety = self.realism.safety_radius is not None
        self._contact_end = self.realism.terminate_on_contact

        # Fixed scenarios share one table each; a randomized one has a table
        # per formation, replaced at every reset.
        shared = list(dict.fromkeys(s for s in self._sources if not s.randomized))
        tables: list[ReferenceTable] = []
        graphs = []
        obstacles = []
        for source in shared:
            assert source.fixed is not None
            scen, table = source.fixed
            tables.append(table)
            graphs.append(scen.graph)
            obstacles.append(scen.obstacles)
        first_table = {id(s): i for i, s in enumerate(shared)}
        self._table_of = np.empty(batch, dtype=np.intp)
        for b, source in enumerate(self._sources):
            if source.randomized:
                self._table_of[b] = len(tables)
                scen = source.first
                tables.append(scen.reference(self.dt, self.limits))
                graphs.append(scen.graph)
                obstacles.append(scen.obstacles)
            else:
                self._table_of[b] = first_table[id(source)]
        self.sim = FormationSimulator(
            tables,
            graphs,
            dt=self.dt,
            limits=self.limits,
            weights=self.weights,
            leader=leader,
            leader_gains=self.leader_gains,
            realism=self._sim_realism,
            obstacles=obstacles,
        )
        self.scenarios: list[Scenario] = [s.first for s in self._sources]
        self._rngs = [np.random.default_rng() for _ in range(batch)]
        self._scale = 0.5 * (self.limits.high - self.limits.low)
        self._centre = 0.5 * (self.limits.high + self.limits.low)
        if self.realism.robot_limits is not None:  # each agent onto its robot's
            agent_limits = [self.realism.robot_limits[j] for j in self.agent_rows]
            self._scale = np.array([0.5 * (m.high - m.low) for m in agent_limits])
            self._centre = np.array([0.5 * (m.high + m.low) for m in agent_limits])
        # (m, 2): agent a's action a_n is centre[a] + scale[a] * a_n.
        self._scale = np.broadcast_to(self._scale, (self.n_agents, 2)).copy()
        self._centre = np.broadcast_to(self._centre, (self.n_agents, 2)).copy()
        self._episodes: list[Any] = [None] * batch
        self.episode_steps = np.zeros(batch, dtype=np.intp)
        self.step_count = np.zeros(batch, dtype=np.intp)
        self.episode_count = np.zeros(batch, dtype=np.intp)
        self._needs_reset = np.ones(batch, dtype=bool)
        self._waiting = True  # some formation needs reset() (_needs_reset.any())
        self._since_collect = 0
        self._command = np.zeros((2, batch, n))  # (v, omega) components
        self._prefetch = self._prefetcher(prefetch)

    # ------------------------------------------------------------------ API

    def seed(self, seed: SeedLike = None) -> list[int | None]:
        """Make new generators now: formation ``b`` from ``seed + b`` (or ``seed[b]``).

        Returns:
            The seed of each formation.
        """
        seeds = self._seeds(seed)
        self._rngs = [np.random.default_rng(s) for s in seeds]
        return seeds

    def reset(
        self, seed: SeedLike = None, slots: ArrayLike | None = None
    ) -> NDArray[np.float32]:
        """Start new episodes in every formation (or in ``slots``).

        Args:
            seed: None keeps each formation's generator (as
                ``FormationEnv.reset()``); an int gives formation ``b`` the
                generator ``default_rng(seed + b)``; a sequence gives one seed
                per formation (None entries keep theirs). Only the formations
                reset are reseeded.
            slots: Formations to reset (default all).

        Returns:
            ``(B, m, 5)`` float32 observations.
        """
        index = (
            np.arange(self.num_formations)
            if slots is None
            else np.unique(np.asarray(slots, dtype=np.intp))
        )
        if seed is not None:
            seeds = self._seeds(seed)
            for b in index.tolist():
                if seeds[b] is not None:
                    self._rngs[b] = np.random.default_rng(seeds[b])
        if slots is None:
            poses = self._start(index)
            if self._sim_realism is None:
                self.sim.reset(poses, self._table_of)
            else:
                self.sim.reset(
                    poses,
                    self._table_of,
                    episodes=self._episodes,
                    rngs=self._rngs,
                )
        else:
            self._restart(index)
        return self.observation()

    def step(self, actions: ArrayLike) -> BatchStep:
        """Apply ``(B, m, 2)`` actions for one ``dt`` in every formation.

        Raises:
            ValueError: for a wrong shape or a non-finite action (naming the
                formation and agent); the state is then unchanged.
            RuntimeError: when a formation's episode has ended and
                ``auto_reset`` is off (call ``reset``).
        """
        if self._waiting and self._needs_reset.any():
            raise RuntimeError(
                "formations "
                f"{np.flatnonzero(self._needs_reset).tolist()} need reset() first"
            )
        command = self._validate(actions)
        if self._prefetch is not None:
            self._since_collect += 1
            if self._since_collect >= COLLECT_EVERY:
                self._since_collect = 0
                self._prefetch.collect()
        tracking, _, clipped = self.sim.step(command)
        self.step_count += 1
        done = self.step_count >= self.episode_steps
        rows = self.agent_rows
        obs = np.empty((self.num_formations, self.n_agents, 5), dtype=np.float32)
        reward = np.empty((self.num_formations, self.n_agents))
        agent_clipped = np.empty((self.num_formations, self.n_agents), dtype=bool)
        kernels.agent_outputs(
            self.sim.observation_soa,
            tracking.cost,
            clipped,
            self._normalized_clipped,
            rows,
            self.dt,
            obs,
            reward,
            agent_clipped,
        )
        if self._sim_realism is not None:
            return self._finish_real(obs, reward, done, agent_clipped)
        final = obs
        if done.any():
            ended = np.flatnonzero(done)
            if self.auto_reset:
                final = obs.copy()
                self._restart(ended)
                obs[ended] = self.sim.tracking.observation[ended][:, rows]
            else:
                self._needs_reset[ended] = True
                self._waiting = True
        return BatchStep(
            observation=obs,
            reward=reward,
            terminated=np.zeros(self.num_formations, dtype=bool),
            truncated=done,
            final_observation=final,
            clipped=agent_clipped,
        )

    def _finish_real(
        self,
        obs: NDArray[np.float32],
        reward: FloatArray,
        done: NDArray[np.bool_],
        clipped: NDArray[np.bool_],
    ) -> BatchStep:
        """The end of ``step`` with realism: contacts, penalty, then auto-reset."""
        sim = self.sim
        safety = sim.safety
        terminated = np.zeros(self.num_formations, dtype=bool)
        extras: dict[str, Any] = {}
        if safety is not None:
            extras = {
                "robot_distance": safety.robot_distance.copy(),
                "obstacle_distance": safety.obstacle_distance.copy(),
                "contact": safety.contact.copy(),
            }
            if self._contact_end:
                terminated = np.asarray(safety.contact.any(axis=1))
                if terminated.any():
                    # The cost to the end at the current error, plus a constant.
                    left = (self.episode_steps - self.step_count) * self.dt
                    cost = sim.tracking.cost[:, self.agent_rows]
                    penalty = cost * left[:, None] + self.realism.contact_penalty
                    reward = np.where(terminated[:, None], reward - penalty, reward)
        if sim.avoiding is not None:
            extras["avoiding"] = sim.avoiding.copy()
        ended = done | terminated
        final = obs
        if ended.any():
            index = np.flatnonzero(ended)
            if self.auto_reset:
                final = obs.copy()
                self._restart(index)
                obs[index] = self.sim.tracking.observation[index][:, self.agent_rows]
            else:
                self._needs_reset[index] = True
                self._waiting = True
        return BatchStep(
            observation=obs,
            reward=reward,
            terminated=terminated,
            truncated=done & ~terminated,
            final_observation=final,
            clipped=clipped,
            **extras,
        )

    def observation(self) -> NDArray[np.float32]:
        """``(B, m, 5)`` float32 observations of the current step."""
        if self.sim.batch_size == 0:
            raise RuntimeError("call reset() first")
        return self.sim.tracking.observation[:, self.agent_rows].astype(np.float32)

    @property
    def poses(self) -> FloatArray:
        """``(B, n, 3)`` actual poses of every robot."""
        return self.sim.poses

    def close(self) -> None:
        """Stop the prefetch worker, if any (the env stays usable, drawing in place)."""
        if self._prefetch is not None:
            self._prefetch.close()
            self._prefetch = None

    # ------------------------------------------------------------- helpers

    def _prefetcher(self, prefetch: Any) -> EpisodePrefetcher | None:
        """The worker that draws randomized episodes ahead, if asked for and useful."""
        if not isinstance(prefetch, (bool, np.bool_)):
            raise ValueError(f"prefetch must be True or False, got {prefetch!r}")
        if not prefetch or not any(s.randomized for s in self._sources):
            return None
        if self._sim_realism is not None and self._sim_realism.noise:
            raise PrefetchError(
                "prefetch=True needs the formations' generators for the draws "
                "alone; pose or actuator noise also draws from them during an "
                "episode: use prefetch=False with noise"
            )
        return EpisodePrefetcher(self._sources)

    def _seeds(self, seed: SeedLike) -> list[int | None]:
        if seed is None:
            return [None] * self.num_formations
        if isinstance(seed, (int, np.integer)):
            return [int(seed) + b for b in range(self.num_formations)]
        seeds = [None if s is None else int(s) for s in seed]
        if len(seeds) != self.num_formations:
            raise ValueError(
                f"need {self.num_formations} seeds (one per formation), got "
                f"{len(seeds)}"
            )
        return seeds

    def _start(self, slots: NDArray[np.intp]) -> FloatArray:
        """Draw the next episode of ``slots``; returns their ``(k, n, 3)`` poses."""
        poses = np.empty((slots.size, self.n_robots, 3))
        for i, b in enumerate(slots.tolist()):
            source = self._sources[b]
            if self._prefetch is not None and source.randomized:
                scenario, table, poses[i] = self._prefetch.take(b, self._rngs[b])
            else:
                scenario, table, poses[i] = source.draw(self._rngs[b])
            if source.randomized:
                self.sim.set_table(int(self._table_of[b]), table, scenario.graph)
            if self._sim_realism is not None:
                self._episodes[b] = episode_realism(
                    self.realism, scenario, self.limits, self.n_robots
                )
            self.scenarios[b] = scenario
            steps = table.time.shape[0] - 1
            if self.max_cycles is not None:
                steps = min(steps, int(self.max_cycles))
            self.episode_steps[b] = steps
        self.step_count[slots] = 0
        self.episode_count[slots] += 1
        self._needs_reset[slots] = False
        self._waiting = bool(self._needs_reset.any())
        return poses

    def _restart(self, slots: NDArray[np.intp]) -> None:
        poses = self._start(slots)
        if self._sim_realism is None:
            self.sim.reset_slots(slots, poses, self._table_of[slots])
        else:
            self.sim.reset_slots(
                slots,
                poses,
                self._table_of[slots],
                episodes=[self._episodes[b] for b in slots.tolist()],
                rngs=[self._rngs[b] for b in slots.tolist()],
            )

    def _validate(self, actions: ArrayLike) -> FloatArray:
        """Check ``(B, m, 2)`` actions and build the ``(B, n, 2)`` physical command."""
        shape = (self.num_formations, self.n_agents, 2)
        try:
            value = np.asarray(actions)
            if value.dtype not in (np.float32, np.float64):
                value = value.astype(np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions are not numeric: {actions!r}") from None
        if value.shape != shape:
            raise ValueError(
                f"actions must have shape (B, m, 2) = {shape}, got {value.shape}"
            )
        normalized_clipped = np.empty(shape[:2], dtype=bool)
        bad = kernels.agent_command(
            value,
            self.agent_rows,
            self.normalize_actions,
            self._centre,
            self._scale,
            self._command,
            normalized_clipped,
        )
        if bad >= 0:
            b, j = divmod(bad, self.n_agents)
            raise ValueError(
                f"action of formation {b}, agent {self.possible_agents[j]} must be "
                f"finite, got {value[b, j]}"
            )
        self._normalized_clipped = normalized_clipped
        return self._command.transpose(1, 2, 0)
