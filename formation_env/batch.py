"""``B`` formation episodes stepped at once, with per-formation seeds and auto-reset.

``BatchedFormationEnv`` is the one adapter between agents and the
simulator: actions ``(B, m, 2)`` for the ``m`` agents of each of ``B``
formations in (through the one action map, ``formation_env.actions``), and
observations ``(B, m, 5)``, rewards ``(B, m)`` and end flags ``(B,)`` out,
with the one episode end and contact penalty. ``FormationEnv`` (the
PettingZoo env) is its view at ``B = 1``; ``agents.FormationVecEnv`` puts a
stable-baselines3 ``VecEnv`` over it.

Every formation has its own scenario (one name for all, or one per
formation), its own ``np.random.Generator`` and its own episode clock; a
formation whose episode ends starts the next one at once (auto-reset),
drawing it from its own generator exactly as ``FormationEnv.reset()``
would. So formation ``b`` seeded with ``s`` runs the same episodes as a
``FormationEnv`` reset with ``seed=s``, bit for bit.

numpy and the compiled kernels (``formation_env.sim.kernels``), no torch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any, NamedTuple, NoReturn

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .actions import ActionMap, agent_name, agent_rows
from .config import EnvConfig, OptionsView
from .model.unicycle import FloatArray
from .scenarios.reference import ReferenceTable
from .scenarios.scenario import Scenario
from .sim import kernels
from .sim.episodes import EpisodeSource
from .sim.layout import OBS_POSITION, OBS_SIZE
from .sim.prefetch import EpisodePrefetcher, PrefetchError
from .sim.realism import EpisodeRealism, RealismDraw, episode_realism, sim_realism
from .sim.simulator import FormationSimulator

COLLECT_EVERY = 16
"""With ``prefetch``: steps between receiving the worker's episodes."""

MAX_FORMATIONS = 1 << 20
"""The most formations one batched env may hold."""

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


def _count(value: Any, name: str, low: int, high: int) -> int:
    if not (
        isinstance(value, (int, np.integer))
        and not isinstance(value, (bool, np.bool_))
        and low <= value <= high
    ):
        raise ValueError(
            f"{name} must be an integer in [{low}, {high:,}], got {value!r}"
        )
    return int(value)


class BatchedFormationEnv(OptionsView):
    """``B`` formations of the formation task, on arrays, with auto-reset.

    Agents, observations, actions and rewards are those of ``FormationEnv``
    (one row per agent ``robot_2 .. robot_n``, or ``robot_1 ..`` with
    ``leader="agent"``), in float32 for observations and float64 for rewards.

    Args:
        num_formations: ``B``.
        scenario: A scenario name for every formation, or one per formation
            (all with the same number of robots).
        scenario_options: The scenario's options, or one mapping per formation.
        auto_reset: Start a formation's next episode as soon as one ends.
        prefetch: Draw the next episodes of randomized scenarios ahead, in a
            worker process (``formation_env.sim.prefetch``): the same episodes,
            bit for bit, off the stepping process (not with pose or actuator
            noise, which also draw from the formations' generators). Call
            ``close()`` to stop the worker.
        with_formation: Compute the actual formation parameters at every
            step (``sim.formation()``; ``FormationEnv``'s infos use them).
        **env_options: The env options of ``formation_env.config.ENV_OPTIONS``
            (``leader``, ``normalize_actions``, ``max_cycles``, ``dt``,
            ``weights``, ``leader_gains`` and the realism options), the same
            for every formation.
    """

    def __init__(
        self,
        num_formations: int,
        scenario: str | Sequence[str] = "paper",
        scenario_options: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
        *,
        auto_reset: bool = True,
        prefetch: bool = False,
        with_formation: bool = False,
        **env_options: Any,
    ) -> None:
        batch = _count(num_formations, "num_formations", 1, MAX_FORMATIONS)
        names = [scenario] * batch if isinstance(scenario, str) else list(scenario)
        if len(names) != batch:
            raise ValueError(f"need {batch} scenario names, got {len(names)}")
        if not all(isinstance(name, str) for name in names):
            raise ValueError(
                f"scenario must be a name (str) or names, got {scenario!r}"
            )
        if scenario_options is None or isinstance(scenario_options, Mapping):
            options = [dict(scenario_options or {})] * batch
        else:
            options = [dict(o) for o in scenario_options]
        if len(options) != batch:
            raise ValueError(
                f"need {batch} scenario option mappings, got {len(options)}"
            )
        config = EnvConfig.from_options(**env_options)
        self.num_formations = batch
        self.auto_reset = bool(auto_reset)

        # One source per distinct (scenario, options); formations share them.
        sources: dict[str, EpisodeSource] = {}
        self._sources: list[EpisodeSource] = []
        for name, opts in zip(names, options, strict=True):
            key = f"{name}|{sorted(opts.items())!r}"
            if key not in sources:
                sources[key] = EpisodeSource(name, opts, config.dt, config.limits)
            self._sources.append(sources[key])
        counts = {s.n_robots for s in self._sources}
        if len(counts) != 1:
            raise ValueError(
                f"every formation needs the same number of robots, got {sorted(counts)}"
            )
        n = counts.pop()
        self._config = config = config.for_robots(n)
        self.n_robots = n
        self.agent_rows = agent_rows(n, config.leader == "agent")
        self.possible_agents = [agent_name(j) for j in self.agent_rows]
        self.n_agents = len(self.possible_agents)
        distinct = list(dict.fromkeys(self._sources))
        self._sim_realism = sim_realism(
            config.realism,
            [s.first for s in distinct],
            [s.max_delay for s in distinct],
        )
        self._report_safety = config.realism.safety_radius is not None
        self._contact_end = config.realism.terminate_on_contact
        robot_limits = config.realism.robot_limits or (config.limits,) * n
        self.action_map = ActionMap.for_limits(
            [robot_limits[j] for j in self.agent_rows], config.normalize_actions
        )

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
                tables.append(scen.reference(config.dt, config.limits))
                graphs.append(scen.graph)
                obstacles.append(scen.obstacles)
            else:
                self._table_of[b] = first_table[id(source)]
        self.sim = FormationSimulator(
            tables,
            graphs,
            dt=config.dt,
            limits=config.limits,
            weights=config.weights,
            leader=config.leader,
            leader_gains=config.leader_gains,
            realism=self._sim_realism,
            obstacles=obstacles,
            with_formation=with_formation,
        )
        self.scenarios: list[Scenario] = [s.first for s in self._sources]
        # Made on first use (reset), so that copies of an env draw their own.
        self._rngs: list[np.random.Generator | None] = [None] * batch
        self._episodes: list[EpisodeRealism | None] = [None] * batch
        self.realism_draws: list[RealismDraw | None] = [None] * batch
        """Each formation's realism draws of its current episode (domain
        randomization of a randomized scenario), or None."""
        self.episode_steps = np.zeros(batch, dtype=np.intp)
        self.step_count = np.zeros(batch, dtype=np.intp)
        self.episode_count = np.zeros(batch, dtype=np.intp)
        self._needs_reset = np.ones(batch, dtype=bool)
        self._waiting = True  # some formation needs reset() (_needs_reset.any())
        self._since_collect = 0
        self._command = np.zeros((2, batch, n))  # (v, omega) components
        self._normalized_clipped = np.zeros((batch, self.n_agents), dtype=bool)
        self._no_info = np.zeros((0, 0, 0))
        # step_single's outputs that it hands on as lists (so reused), B = 1
        self._single_reward = np.zeros((1, self.n_agents))
        self._single_clipped = np.zeros((1, self.n_agents), dtype=bool)
        self._single_done = np.zeros(1, dtype=bool)
        self._single_robot_clipped = np.zeros((1, n), dtype=bool)
        bound = config.observation_bound
        self._bound = np.inf if bound is None else bound
        limits = config.limits
        reach = np.float32(self._bound)
        self.observation_low = np.array(
            [-reach, -reach, -np.pi, 0.0, limits.omega_min], dtype=np.float32
        )
        """The lower bounds of an agent's observation (``x_e, y_e`` by the bound)."""
        self.observation_high = np.array(
            [reach, reach, np.pi, limits.v_max, limits.omega_max], dtype=np.float32
        )
        """The upper bounds of an agent's observation."""
        self._prefetch = self._prefetcher(prefetch)
        self._single_fused = batch == 1 and self.sim.fused  # step_single's own path

    @property
    def max_cycles(self) -> int | None:
        """An upper bound on the episode's steps (None: the scenario's end).

        Settable; it applies from each formation's next episode.
        """
        return self.config.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int | None) -> None:
        checked = EnvConfig.from_options(max_cycles=value).max_cycles
        self._config = replace(self.config, max_cycles=checked)

    # ------------------------------------------------------------------ API

    def seed(self, seed: SeedLike = None) -> list[int | None]:
        """Make new generators now: formation ``b`` from ``seed + b`` (or ``seed[b]``).

        Returns:
            The seed of each formation.
        """
        seeds = self._seeds(seed)
        self._rngs = [np.random.default_rng(s) for s in seeds]
        return seeds

    def rng(self, formation: int) -> np.random.Generator:
        """Formation ``formation``'s generator (made on first use)."""
        rng = self._rngs[formation]
        if rng is None:
            rng = self._rngs[formation] = np.random.default_rng()
        return rng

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
            slots: Formations to reset (default all): integer indices in
                ``[0, B)`` or a boolean mask of length ``B``.

        Returns:
            ``(B, m, 5)`` float32 observations.
        """
        index = self._slots(slots)
        seeds = self._seeds(seed) if seed is not None else None
        if seeds is not None:
            for b in index.tolist():
                if seeds[b] is not None:
                    self._rngs[b] = np.random.default_rng(seeds[b])
        if slots is None:
            poses = self._start(index)
            episodes = self._episodes if self._sim_realism is not None else None
            rngs = [self.rng(b) for b in range(self.num_formations)]
            self.sim.reset(poses, self._table_of, episodes=episodes, rngs=rngs)  # type: ignore[arg-type]
            self._normalized_clipped[:] = False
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
        return self._advance(self._validate(actions), None)

    def step_finite(
        self,
        actions: FloatArray,
        info: FloatArray | None,
        restart: NDArray[np.bool_] | None = None,
    ) -> BatchStep:
        """``step`` for float64 actions ``(B, m, 2)`` of the right shape.

        The checks of a wrong shape are skipped (``FormationEnv`` made the
        array); a non-finite action still raises, with the state unchanged.
        With ``info`` ``(B, m, layout.INFO_SIZE)``, each agent's info block of
        the step (``layout.INFO_FIELDS``) is written into it.

        ``restart`` ``(B,)`` (Gymnasium's next-step autoreset): these
        formations start their next episode instead of stepping (typically
        those whose episode ended on the previous step, with ``auto_reset``
        off); their actions are ignored, and their outputs are the first
        observation of the new episode, reward 0, no end, nothing clipped.
        They draw the episode from their generators exactly as ``reset``
        would.
        """
        held = None
        waiting = self._needs_reset
        if restart is not None and restart.any():
            held = np.flatnonzero(restart)
            actions = actions.copy()
            actions[held] = 0.0  # ignored: any value, even a non-finite one
            waiting = waiting & ~restart
        if self._waiting and waiting.any():
            raise RuntimeError(
                f"formations {np.flatnonzero(waiting).tolist()} need reset() first"
            )
        return self._advance(actions, info, held)

    def step_single(
        self, actions: FloatArray, info: FloatArray
    ) -> tuple[NDArray[np.float32], list[float], list[bool], bool, bool]:
        """``step_finite`` of an env of one formation (``B = 1``), for ``FormationEnv``.

        Takes float64 actions ``(1, m, 2)`` (the shape unchecked, as
        ``step_finite``); ``info`` ``(1, m, layout.INFO_SIZE)`` receives the
        info block. Returns the ``(m, 5)`` float32 observations (a new
        array), the rewards and the clipped flags (lists, one per agent), and
        whether the episode was terminated and whether it was truncated.

        With ``auto_reset`` off and no realism stage (the simulator's step is
        fused, ``sim.fused``) the step is the one kernel ``kernels.agent_step``
        and nothing else: no ``BatchStep``, and only the outputs that are
        handed on as arrays (the observations, the info block and the state
        block) are new arrays. Otherwise it is ``step_finite``.

        Raises:
            ValueError: a non-finite action (the state is then unchanged), or
                an env of more than one formation.
            RuntimeError: the episode has ended (call ``reset``).
        """
        sim = self.sim
        if not self._single_fused or self.auto_reset or self._prefetch is not None:
            if self.num_formations != 1:
                raise ValueError(
                    "step_single steps an env of one formation; this one has "
                    f"{self.num_formations}: use step or step_finite"
                )
            out = self.step_finite(actions, info)
            return (
                out.observation[0],
                out.reward[0].tolist(),
                out.clipped[0].tolist(),
                bool(out.terminated[0]),
                bool(out.truncated[0]),
            )
        if self._waiting:
            raise RuntimeError("formations [0] need reset() first")
        current, params, leader, with_formation, store, graph, clock = (
            sim.step_arguments()
        )
        state = np.empty(current.shape)
        obs = np.empty((1, self.n_agents, OBS_SIZE), dtype=np.float32)
        action_map = self.action_map
        bad, ended = kernels.agent_step(
            actions,
            self.agent_rows,
            action_map.normalized,
            action_map.centre,
            action_map.half_range,
            self._command,
            self._normalized_clipped,  # written in place (nothing if bad)
            current,
            params,
            leader,
            with_formation,
            store,
            graph,
            clock,
            state,
            self._single_robot_clipped,
            self._bound,
            self.step_count,
            self.episode_steps,
            obs,
            self._single_reward,
            self._single_clipped,
            self._single_done,
            info,
        )
        if bad >= 0:
            self._not_finite(actions, bad)
        sim.take_state(state)
        if ended:
            self._needs_reset[0] = True
            self._waiting = True
        return (
            obs[0],
            self._single_reward.tolist()[0],
            self._single_clipped.tolist()[0],
            False,
            bool(ended),
        )

    def _advance(
        self,
        actions: Any,
        info: FloatArray | None,
        held: NDArray[np.intp] | None = None,
    ) -> BatchStep:
        """The step from ``(B, m, 2)`` actions (finite: checked here): outputs, resets.

        Without realism, one kernel (``kernels.agent_step``): the command,
        the simulator's step and the agents' outputs; with it, the command,
        the simulator's stages and the outputs one by one.

        ``held``: formations restarted after the step instead of stepped (their
        clocks held, so that the discarded step draws no noise).
        """
        if self._prefetch is not None:
            self._since_collect += 1
            if self._since_collect >= COLLECT_EVERY:
                self._since_collect = 0
                self._prefetch.collect()
        sim = self.sim
        if held is not None:
            sim.hold(held)
        batch, agents = self.num_formations, self.n_agents
        obs = np.empty((batch, agents, OBS_SIZE), dtype=np.float32)
        reward = np.empty((batch, agents))
        agent_clipped = np.empty((batch, agents), dtype=bool)
        done = np.empty(batch, dtype=bool)
        info_block = self._no_info if info is None else info
        if not sim.fused:
            command = self._command_of(actions)
            clipped = sim.advance(command)
            ended = kernels.agent_outputs(
                sim.state,
                clipped,
                self._normalized_clipped,
                self.agent_rows,
                self.config.dt,
                self._bound,
                self.step_count,
                self.episode_steps,
                obs,
                reward,
                agent_clipped,
                done,
                info_block,
            )
        else:
            normalized_clipped = np.empty((batch, agents), dtype=bool)
            current, params, leader, with_formation, store, graph, clock = (
                sim.step_arguments()
            )
            state = np.empty(current.shape)
            clipped = np.empty((batch, self.n_robots), dtype=bool)
            action_map = self.action_map
            bad, ended = kernels.agent_step(
                actions,
                self.agent_rows,
                action_map.normalized,
                action_map.centre,
                action_map.half_range,
                self._command,
                normalized_clipped,
                current,
                params,
                leader,
                with_formation,
                store,
                graph,
                clock,
                state,
                clipped,
                self._bound,
                self.step_count,
                self.episode_steps,
                obs,
                reward,
                agent_clipped,
                done,
                info_block,
            )
            if bad >= 0:
                self._not_finite(actions, bad)
            sim.take_state(state)
            self._normalized_clipped = normalized_clipped
        terminated = np.zeros(batch, dtype=bool)
        extras: dict[str, Any] = {}
        if self._sim_realism is not None:
            reward, terminated, extras = self._realism_outputs(reward)
            if self._contact_end:
                done &= ~terminated
                ended = int(np.count_nonzero(done | terminated))
        if held is not None:
            reward[held] = 0.0
            done[held] = terminated[held] = agent_clipped[held] = False
            ended = int(np.count_nonzero(done | terminated))
        final = obs
        if ended:
            index = np.flatnonzero(done | terminated)
            if self.auto_reset:
                final = obs.copy()
                self._restart(index)
                restarted = self.sim.tracking.observation[index][:, self.agent_rows]
                obs[index] = self._bounded(restarted.astype(np.float32))
            else:
                self._needs_reset[index] = True
                self._waiting = True
        if held is not None:
            self._restart(held)
            restarted = self.sim.tracking.observation[held][:, self.agent_rows]
            obs[held] = self._bounded(restarted.astype(np.float32))
            if final is not obs:
                final[held] = obs[held]
            self._restarted_extras(extras, held)
        return BatchStep(obs, reward, terminated, done, final, agent_clipped, **extras)

    def _restarted_extras(self, extras: dict[str, Any], held: NDArray[np.intp]) -> None:
        """The realism entries of the ``held`` formations: their first step's."""
        safety = self.sim.safety
        if "robot_distance" in extras and safety is not None:
            extras["robot_distance"][held] = safety.robot_distance[held]
            extras["obstacle_distance"][held] = safety.obstacle_distance[held]
            extras["contact"][held] = safety.contact[held]
        if "avoiding" in extras:
            extras["avoiding"][held] = False

    def observation(self) -> NDArray[np.float32]:
        """``(B, m, 5)`` float32 observations of the current step."""
        if self.sim.batch_size == 0:
            raise RuntimeError("call reset() first")
        rows = self.agent_rows  # contiguous: a view, then one cast
        observation = self.sim.tracking.observation[:, rows[0] : rows[-1] + 1]
        return self._bounded(observation.astype(np.float32))

    def _bounded(self, observation: NDArray[np.float32]) -> NDArray[np.float32]:
        """``observation (..., 5)``, ``x_e, y_e`` clipped to the bound (in place)."""
        if self._bound != np.inf:
            bound = np.float32(self._bound)
            position = observation[..., OBS_POSITION]
            np.clip(position, -bound, bound, out=position)
        return observation

    @property
    def poses(self) -> FloatArray:
        """``(B, n, 3)`` actual poses of every robot."""
        return self.sim.poses

    @property
    def seeded(self) -> bool:
        """Whether an episode depends on the seed (a draw or noise uses it).

        False for a fixed scenario with no start noise, no realism draws and
        no noise: every seed gives the same episode (of a deterministic
        policy).
        """
        return self.realism.noisy or any(
            source.randomized
            or any(source.first.initial_noise)
            or source.first.realism_ranges is not None
            for source in self._sources
        )

    def snapshot(self) -> dict[str, Any]:
        """The env's whole state (poses, clocks, tables, generators), to pickle.

        ``restore(snapshot)`` on an env made with the same arguments puts it
        back, so that its next steps are those this env would take (resuming
        a training run). The prefetch worker is not part of it: its episodes
        are those drawn in place from the generators' states.
        """
        return {k: v for k, v in self.__dict__.items() if k != "_prefetch"}

    def restore(self, snapshot: dict[str, Any]) -> None:
        """Take the state of ``snapshot()`` (of an env made with the same arguments)."""
        if (
            snapshot.get("num_formations") != self.num_formations
            or snapshot.get("n_robots") != self.n_robots
        ):
            raise ValueError(
                "the snapshot is of another env: "
                f"{snapshot.get('num_formations')} formations of "
                f"{snapshot.get('n_robots')} robots, this one has "
                f"{self.num_formations} of {self.n_robots}"
            )
        prefetch = self._prefetch
        self.__dict__.update(snapshot)
        self._prefetch = prefetch

    def close(self) -> None:
        """Stop the prefetch worker, if any (the env stays usable, drawing in place)."""
        if self._prefetch is not None:
            self._prefetch.close()
            self._prefetch = None

    # ------------------------------------------------------------- helpers

    def _realism_outputs(
        self, reward: FloatArray
    ) -> tuple[FloatArray, NDArray[np.bool_], dict[str, Any]]:
        """Contacts and their penalty; the realism entries of ``BatchStep``.

        On a contact with ``terminate_on_contact`` the episode ends for every
        agent (termination), and each agent's reward also pays ``L(e) dt
        K_left + contact_penalty``: the cost to the end of the episode at its
        current (true) error (``K_left`` steps left), plus a constant, so
        ending early never pays.
        """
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
                    left = (self.episode_steps - self.step_count) * self.dt
                    cost = sim.cost[:, self.agent_rows]
                    penalty = cost * left[:, None] + self.realism.contact_penalty
                    reward = np.where(terminated[:, None], reward - penalty, reward)
        if sim.avoiding is not None:
            extras["avoiding"] = sim.avoiding.copy()
        return reward, terminated, extras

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

    def _slots(self, slots: ArrayLike | None) -> NDArray[np.intp]:
        """Formations to reset: all, integer indices in ``[0, B)``, or a mask."""
        batch = self.num_formations
        if slots is None:
            return np.arange(batch, dtype=np.intp)
        allowed = (
            f"slots must be None, integer indices in [0, {batch}) or a boolean "
            f"mask of length {batch}"
        )
        array = np.asarray(slots)
        if array.dtype == np.bool_:
            if array.shape != (batch,):
                raise ValueError(f"{allowed}; got a mask of shape {array.shape}")
            return np.flatnonzero(array).astype(np.intp)
        if array.ndim > 1 or not np.issubdtype(array.dtype, np.integer):
            raise ValueError(f"{allowed}; got {slots!r}")
        index = array.reshape(-1).astype(np.intp)
        if np.any((index < 0) | (index >= batch)):
            raise ValueError(f"{allowed}; got {index.tolist()}")
        return np.unique(index)

    def _seeds(self, seed: SeedLike) -> list[int | None]:
        if seed is None:
            return [None] * self.num_formations
        if isinstance(seed, (bool, np.bool_)):
            raise ValueError(
                f"seed must be an integer, a sequence or None, got {seed!r}"
            )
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
        config = self.config
        for i, b in enumerate(slots.tolist()):
            source = self._sources[b]
            rng = self.rng(b)
            if self._prefetch is not None and source.randomized:
                episode = self._prefetch.take(b, rng)
            else:
                episode = source.draw(rng)
            scenario, table = episode.scenario, episode.table
            poses[i] = episode.poses
            if source.randomized:
                self.sim.set_table(int(self._table_of[b]), table, scenario.graph)
            self.realism_draws[b] = episode.realism
            if self._sim_realism is not None:
                self._episodes[b] = episode_realism(
                    config.realism, episode.realism, config.limits, self.n_robots
                )
            self.scenarios[b] = scenario
            steps = table.time.shape[0] - 1
            if config.max_cycles is not None:
                steps = min(steps, config.max_cycles)
            self.episode_steps[b] = steps
        self.step_count[slots] = 0
        self.episode_count[slots] += 1
        self._needs_reset[slots] = False
        self._waiting = bool(self._needs_reset.any())
        return poses

    def _restart(self, slots: NDArray[np.intp]) -> None:
        poses = self._start(slots)
        self._normalized_clipped[slots] = False
        if self._sim_realism is None:
            self.sim.reset_slots(slots, poses, self._table_of[slots])
        else:
            self.sim.reset_slots(
                slots,
                poses,
                self._table_of[slots],
                episodes=[self._episodes[b] for b in slots.tolist()],
                rngs=[self.rng(b) for b in slots.tolist()],
            )

    def _validate(self, actions: ArrayLike) -> Any:
        """``(B, m, 2)`` actions as a float array of that shape (checked)."""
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
        return value

    def _command_of(self, value: Any) -> FloatArray:
        """The ``(2, B, n)`` physical command of ``(B, m, 2)`` actions (finite)."""
        normalized_clipped: NDArray[np.bool_] = np.empty(value.shape[:2], dtype=bool)
        action_map = self.action_map
        bad = kernels.agent_command(
            value,
            self.agent_rows,
            action_map.normalized,
            action_map.centre,
            action_map.half_range,
            self._command,
            normalized_clipped,
        )
        if bad >= 0:
            self._not_finite(value, bad)
        self._normalized_clipped = normalized_clipped
        return self._command

    def _not_finite(self, value: Any, bad: int) -> NoReturn:
        """Raise the error of the non-finite action at flat index ``bad``."""
        b, j = divmod(bad, self.n_agents)
        raise ValueError(
            f"action of formation {b}, agent {self.possible_agents[j]} must be "
            f"finite, got {value[b, j]}"
        )
