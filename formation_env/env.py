"""The formation environment: a PettingZoo ``ParallelEnv``."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from .control import RHLFGains
from .realism import (
    REALISM_OPTIONS,
    RealismOptions,
    episode_realism,
    realism_options,
    sim_realism,
)
from .scenarios import Scenario, get_scenario
from .simulator import EpisodeSource, FormationSimulator, check_env_options
from .tracking import CostWeights
from .unicycle import FloatArray, InputLimits

ENV_OPTIONS = (
    "leader",
    "normalize_actions",
    "max_cycles",
    "dt",
    "weights",
    "leader_gains",
    *REALISM_OPTIONS,
)
"""The env's own options (any other keyword is a scenario option)."""


class FormationEnv(ParallelEnv):
    """Leader-follower formation tracking of unicycle robots (Chen, Sun, Yang, 2008).

    ## Description

    ``n`` unicycle robots drive in formation. The group leader ``R_1`` tracks a
    reference path; every follower keeps its separation, bearing and
    orientation deviation to one leader (SBOC) or two separations and an
    orientation deviation to two leaders (SSOC), while the formation switches
    shape over time. The desired pose of a follower comes from its leaders'
    *actual* poses, eq. (4); each follower sees its Kanayama tracking error
    (5) and commands its velocities.

    ## Agents

    ``robot_2 .. robot_n`` (the followers); also ``robot_1`` when
    ``leader="agent"``.

    ## Action space

    ``Box(low=[-0.5, -0.5], high=[0.6, 0.5], dtype=float32)``, per agent:

    | index | action | unit | limits (22) |
    |-------|--------|------|-------------|
    | 0 | linear velocity ``v`` | m/s | [-0.5, 0.6] |
    | 1 | angular velocity ``omega`` | rad/s | [-0.5, 0.5] |

    Out-of-range values are clipped (``infos[agent]["clipped"]``). With
    ``normalize_actions=True`` the space is ``Box(-1, 1)``, mapped affinely
    onto the limits. NaN, inf or a wrong shape raise ``ValueError``.

    ## Observation space

    ``Box(shape=(5,), dtype=float32)``, per agent:

    | index | observation | unit |
    |-------|-------------|------|
    | 0 | ``x_e``: desired position ahead of the robot | m |
    | 1 | ``y_e``: desired position to the robot's left | m |
    | 2 | ``theta_e = wrap(theta_d - theta)`` in [-pi, pi) | rad |
    | 3 | ``v_r``: reference linear velocity | m/s |
    | 4 | ``omega_r``: reference angular velocity | rad/s |

    ## Rewards

    ``-L(e) dt`` with ``L = q1 x_e^2 + q2 y_e^2 + q3 theta_e^2`` (13) on the
    error after the step, ``q = (0.1, 0.1, 0.05)``: an episode's return is
    ``-J``, the paper's cost (9) with ``R = 0``.

    ## Episode end

    Truncation at the scenario's end (``ceil(duration / dt)`` steps) or at
    ``max_cycles``, whichever comes first. There is no termination, unless
    ``terminate_on_contact``: then a contact ends the episode of every agent
    (termination), and each agent's last reward also pays
    ``L(e) dt K_left + contact_penalty``, the cost to the end at its current
    error (``K_left`` steps left) plus a constant, so ending early never pays.

    ## Realism (all off by default)

    ``pose_noise``, ``actuator_noise``, ``delay``, ``robot_limits``,
    ``safety_radius``, ``terminate_on_contact``, ``contact_penalty``,
    ``avoidance``, ``avoidance_distance``: see ``formation_env.realism``,
    ``formation_env.obstacles`` and ``formation_env.avoidance``. Noise and
    delay change what the agents observe, never the true state, the reward
    or the cost. With ``safety_radius`` the infos also hold
    ``robot_distance``, ``contact`` (and ``obstacle_distance`` where the
    scenario has obstacles); with ``avoidance``, ``avoiding``.

    ## Arguments

    ```python
    >>> import formation_env
    >>> env = formation_env.parallel_env(scenario="paper")
    >>> observations, infos = env.reset(seed=0)
    >>> env.agents
    ['robot_2', 'robot_3']

    ```

    * ``scenario``: a name from ``formation_env.SCENARIOS`` (default ``"paper"``).
    * ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"``.
    * ``leader``: ``"rhlf"`` (default), ``"ideal"`` or ``"agent"``.
    * ``normalize_actions``: actions in ``Box(-1, 1)`` (default False).
    * ``max_cycles``: an upper bound on the episode's steps (default None).
    * ``dt``: the control period in s (default 0.1).
    * ``weights``: ``(q1, q2, q3)`` of the stage cost (default the paper's).
    * ``leader_gains``: ``RHLFGains`` of the leader's RH-LF law.
    * ``pose_noise``: pose-measurement noise stds ``(x, y, theta)``, m, m,
      rad (one number: all three; default 0).
    * ``actuator_noise``: actuator noise stds ``(v, omega)``, m/s, rad/s
      (default 0).
    * ``delay``: measurement delay in control steps (default 0).
    * ``robot_limits``: one ``InputLimits`` (or ``((v_min, v_max),
      (omega_min, omega_max))``) per robot (default: (22) for all).
    * ``safety_radius``: robots are discs of this radius in m; distances and
      contacts in the infos (default None: off).
    * ``terminate_on_contact``: end the episode at a contact (default False).
    * ``contact_penalty``: constant part of the contact penalty (default 1).
    * ``avoidance``: the A3 avoidance layer (default False);
      ``avoidance_distance``: the gap in m within which it acts (0.25).
    * any other keyword: an option of the scenario
      (``formation_env.scenario_options(name)``).

    ## Version history

    * v0: initial version.
    """

    metadata: dict[str, Any] = {
        "name": "formation_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str = "paper",
        render_mode: str | None = None,
        *,
        leader: str = "rhlf",
        normalize_actions: bool = False,
        max_cycles: int | None = None,
        dt: float = 0.1,
        weights: tuple[float, float, float] | CostWeights = (0.1, 0.1, 0.05),
        leader_gains: RHLFGains | None = None,
        pose_noise: Any = (0.0, 0.0, 0.0),
        actuator_noise: Any = (0.0, 0.0),
        delay: int = 0,
        robot_limits: Any = None,
        safety_radius: float | None = None,
        terminate_on_contact: bool = False,
        contact_penalty: float = 1.0,
        avoidance: bool = False,
        avoidance_distance: float = 0.25,
        **scenario_options: Any,
    ) -> None:
        if not isinstance(scenario, str):
            raise ValueError(f"scenario must be a name (str), got {scenario!r}")
        self._spec = get_scenario(scenario)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        weights = check_env_options(
            leader, dt, max_cycles, weights, leader_gains, normalize_actions
        )
        unknown = sorted(set(scenario_options) - set(self._spec.options))
        if unknown:
            raise ValueError(
                f"unknown option(s) {unknown} for scenario {scenario!r}; the env's "
                f"options are {list(ENV_OPTIONS)} and the scenario's are "
                f"{sorted(self._spec.options)}"
            )
        self.scenario_name = scenario
        self.render_mode = render_mode
        self.leader = leader
        self.normalize_actions = bool(normalize_actions)
        self.max_cycles = max_cycles
        self.dt = float(dt)
        self.weights = weights
        self.leader_gains = leader_gains or RHLFGains(weights=self.weights)
        self.limits: InputLimits = self.leader_gains.limits
        self._scenario_options = dict(scenario_options)

        # Builds once: checks the options and, for fixed scenarios, the limits (22).
        self._rng = np.random.default_rng()
        self._source = EpisodeSource(scenario, self._scenario_options, dt, self.limits)
        first = self._source.first
        n = first.n_robots
        self.n_robots = n
        self.realism: RealismOptions = realism_options(
            n,
            pose_noise=pose_noise,
            actuator_noise=actuator_noise,
            delay=delay,
            robot_limits=robot_limits,
            safety_radius=safety_radius,
            terminate_on_contact=terminate_on_contact,
            contact_penalty=contact_penalty,
            avoidance=avoidance,
            avoidance_distance=avoidance_distance,
        )
        self._sim_realism = sim_realism(self.realism, [first], [self._source.max_delay])
        real = self.realism
        self._report_safety = real.safety_radius is not None
        self._report_obstacles = self._report_safety and bool(first.obstacles)
        self._report_avoidance = real.avoidance
        self._contact_end = real.terminate_on_contact
        self._extras = self._report_safety or self._report_avoidance
        self.possible_agents = [
            f"robot_{j}" for j in range(1 if leader == "agent" else 2, n + 1)
        ]
        self.agents: list[str] = []
        self._robot_of = {a: int(a.split("_")[1]) - 1 for a in self.possible_agents}
        self._rows = np.array([self._robot_of[a] for a in self.possible_agents])
        # Rows of the agents in the (n, ...) arrays: a slice (they are contiguous).
        self._sel = slice(int(self._rows[0]), int(self._rows[-1]) + 1)
        self._command_buffer = np.zeros((2, 1, n))  # (v, omega) components

        low, high = (
            self.limits.low.astype(np.float32),
            self.limits.high.astype(np.float32),
        )
        # Each agent's action space: its robot's limits (the same for all by default).
        robot_limits = real.robot_limits or (self.limits,) * n
        agent_limits = [robot_limits[self._robot_of[a]] for a in self.possible_agents]
        if self.normalize_actions:
            action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
            self.action_spaces = {a: action_space for a in self.possible_agents}
        elif real.robot_limits is None:
            action_space = gymnasium.spaces.Box(low, high, dtype=np.float32)
            self.action_spaces = {a: action_space for a in self.possible_agents}
        else:
            self.action_spaces = {
                a: gymnasium.spaces.Box(
                    lim.low.astype(np.float32), lim.high.astype(np.float32)
                )
                for a, lim in zip(self.possible_agents, agent_limits, strict=True)
            }
        obs_low = np.array([-np.inf, -np.inf, -np.pi, 0.0, low[1]], dtype=np.float32)
        obs_high = np.array([np.inf, np.inf, np.pi, high[0], high[1]], dtype=np.float32)
        self.observation_spaces = {
            a: gymnasium.spaces.Box(obs_low, obs_high, dtype=np.float32)
            for a in self.possible_agents
        }
        self.state_space = gymnasium.spaces.Box(
            -np.inf, np.inf, shape=(8 * n,), dtype=np.float32
        )
        self._scale = 0.5 * (self.limits.high - self.limits.low)
        self._centre = 0.5 * (self.limits.high + self.limits.low)
        if real.robot_limits is not None:  # (m, 2): each agent onto its robot's
            self._scale = np.array([0.5 * (m.high - m.low) for m in agent_limits])
            self._centre = np.array([0.5 * (m.high + m.low) for m in agent_limits])
        self.scenario: Scenario = first
        self.sim: FormationSimulator | None = None
        self._applied = np.zeros((1, n, 2))
        self._clipped = np.zeros((1, n), dtype=bool)
        self._normalized_clipped = np.zeros((1, n), dtype=bool)
        self._history: list[FloatArray] = []
        self._renderer: Any = None

    # ------------------------------------------------------------------ API

    def observation_space(self, agent: str) -> gymnasium.spaces.Space:
        """The observation space of ``agent`` (the same object every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Space:
        """The action space of ``agent`` (the same object every call)."""
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` makes it reproducible bit for bit."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        scenario, table, poses = self._source.draw(self._rng)
        self.scenario = scenario
        if self.sim is None:
            self.sim = FormationSimulator(
                [table],
                [scenario.graph],
                dt=self.dt,
                limits=self.limits,
                weights=self.weights,
                leader=self.leader,
                leader_gains=self.leader_gains,
                realism=self._sim_realism,
                obstacles=[scenario.obstacles],
            )
        elif self._source.randomized:
            self.sim.set_table(0, table, scenario.graph)
        if self._sim_realism is None:
            self.sim.reset(poses[None])
        else:
            episode = episode_realism(
                self.realism, scenario, self.limits, self.n_robots
            )
            self.sim.reset(poses[None], episodes=[episode], rngs=[self._rng])
        steps = int(self.sim.num_steps[0])
        self._episode_steps = (
            steps if self.max_cycles is None else min(steps, int(self.max_cycles))
        )
        self._step_count = 0
        self.agents = list(self.possible_agents)
        self._applied = np.zeros((1, self.n_robots, 2))
        self._clipped = np.zeros((1, self.n_robots), dtype=bool)
        self._normalized_clipped = np.zeros((1, self.n_robots), dtype=bool)
        self._history = [self.sim.poses[0].copy()] if self.render_mode else []
        return self._observations(), self._infos()

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Apply every live agent's action for one control period ``dt``."""
        if not self.agents or self.sim is None:
            raise RuntimeError("the episode is over (or not started): call reset()")
        command = self._command(actions)
        tracking, applied, clipped = self.sim.step(command)
        if self.normalize_actions:
            clipped |= self._normalized_clipped
        self._applied, self._clipped = applied, clipped
        self._step_count += 1
        if self.render_mode:
            self._history.append(self.sim.poses[0].copy())
        agents = self.agents
        reward = tracking.cost[0, self._sel] * -self.dt
        done = self._step_count >= self._episode_steps
        ended = False
        if self._contact_end:
            reward, ended = self._contact_penalty(reward)
        rewards = dict(zip(agents, reward.tolist(), strict=True))
        observations, infos = self._observations(), self._infos()
        terminations = dict.fromkeys(agents, ended)
        truncations = dict.fromkeys(agents, done and not ended)
        if done or ended:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global state for centralized critics: ``(8 n,)`` float32.

        Poses ``(n, 3)``, Kanayama errors ``(n, 3)``, ``v_r (n)``, ``omega_r (n)``.
        """
        sim = self._require_sim()
        tracking = sim.tracking
        obs = tracking.observation[0]
        return np.concatenate(
            (sim.poses[0].ravel(), tracking.error[0].ravel(), obs[:, 3], obs[:, 4])
        ).astype(np.float32)

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """Draw the formation: an ``HxWx3`` uint8 frame, or a window for ``"human"``.

        Args:
            mode: None (the mode given at construction), or that same mode.
                Accepted for clients that pass one: RLlib's
                ``ParallelPettingZooEnv.render()`` calls
                ``env.render(self.render_mode)`` with its own ``render_mode``,
                which is None.

        Raises:
            ValueError: ``mode`` is not the env's ``render_mode``.
        """
        if mode is not None and mode != self.render_mode:
            raise ValueError(
                f"render({mode!r}): this env was made with render_mode="
                f"{self.render_mode!r}; the mode is fixed at construction: "
                f"parallel_env(..., render_mode={mode!r})"
            )
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode; returning None"
            )
            return None
        from .render import FormationRenderer

        sim = self._require_sim()
        if self._renderer is None:
            fps = int(self.metadata["render_fps"])
            self._renderer = FormationRenderer(self.render_mode, fps)
        return self._renderer.draw(
            np.asarray(self._history),
            sim.tracking.desired[0],
            sim.row("pose")[0],
            float(sim.time[0]),
            self.scenario.name,
            obstacles=self.scenario.obstacles,
        )

    def close(self) -> None:
        """Close the render window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------- helpers

    def _contact_penalty(self, reward: FloatArray) -> tuple[FloatArray, bool]:
        """On a contact: the rewards with the penalty, and True (the episode ends).

        The penalty of each agent is ``L(e) dt K_left + contact_penalty``: the
        cost it would pay to the end of the episode at its current (true)
        error, plus a constant, so ending early never pays.
        """
        sim = self._require_sim()
        assert sim.safety is not None
        if not sim.safety.contact[0].any():
            return reward, False
        left = self._episode_steps - self._step_count
        cost = sim.tracking.cost[0, self._sel]
        penalty = cost * (self.dt * left) + self.realism.contact_penalty
        return reward - penalty, True

    def _require_sim(self) -> FormationSimulator:
        if self.sim is None:
            raise RuntimeError("call reset() first")
        return self.sim

    def _command(self, actions: dict[str, Any]) -> FloatArray:
        """Validate every action, then build the ``(1, n, 2)`` physical command."""
        agents = self.agents
        value = None
        if type(actions) is dict and len(actions) == len(agents):
            # The common case in few numpy calls; anything odd takes the
            # checked path below, which names the agent and the value.
            try:
                value = np.array([actions[a] for a in agents], dtype=np.float64)
            except (KeyError, TypeError, ValueError):
                value = None
            if value is not None and not (
                value.shape == (len(agents), 2) and np.isfinite(value).all()
            ):
                value = None
        if value is None:
            value = self._checked_actions(actions)
        if self.normalize_actions:
            bounded = np.minimum(value, 1.0)
            np.maximum(bounded, -1.0, out=bounded)
            differs = bounded != value
            self._normalized_clipped[0, self._sel] = differs[:, 0] | differs[:, 1]
            value = bounded
            value *= self._scale
            value += self._centre
        command = self._command_buffer
        command[:, 0, self._sel] = value.T
        return command.transpose(1, 2, 0)

    def _checked_actions(self, actions: Any) -> FloatArray:
        """``(m, 2)`` actions of the live agents, or a ``ValueError`` naming one."""
        if not isinstance(actions, dict):
            raise ValueError(
                "actions must be a dict {agent: action}, got "
                f"{type(actions).__name__}"
            )
        unknown = sorted(set(actions) - set(self.agents))
        if unknown:
            raise ValueError(
                f"actions for unknown or finished agent(s) {unknown}; "
                f"live agents: {self.agents}"
            )
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        command = np.zeros((len(self.agents), 2))
        for i, agent in enumerate(self.agents):
            raw = actions[agent]
            try:
                value = np.asarray(raw, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"action of {agent} is not numeric: {raw!r}") from None
            if value.shape != (2,):
                raise ValueError(
                    f"action of {agent} must have shape (2,) = (v, omega), got "
                    f"shape {value.shape}: {raw!r}"
                )
            if not np.all(np.isfinite(value)):
                raise ValueError(f"action of {agent} must be finite, got {value}")
            command[i] = value
        return command

    def _observations(self) -> dict[str, np.ndarray]:
        obs = self._require_sim().tracking.observation[0, self._sel]
        return dict(zip(self.agents, obs.astype(np.float32), strict=True))

    def _infos(self) -> dict[str, dict[str, Any]]:
        sim = self._require_sim()
        tracking = sim.tracking
        actual, desired = sim.formation()
        sel = self._sel
        # One fresh block per step: the info arrays are views of it.
        block = np.concatenate(
            (
                tracking.desired[0],
                sim.current_rows[0, :, :3],
                actual[0],
                desired[0],
                self._applied[0],
            ),
            axis=1,
        )[sel]
        velocities = tracking.observation[0, sel, 3:].tolist()
        costs = tracking.cost[0, sel].tolist()
        clipped = self._clipped[0, sel].tolist()
        if self._extras:
            return self._infos_with_extras(block, velocities, costs, clipped)
        return {
            agent: {
                "desired_pose": row[0:3],
                "reference_pose": row[3:6],
                "v_r": v_r,
                "omega_r": omega_r,
                "formation": row[6:10],
                "formation_desired": row[10:14],
                "cost": cost,
                "action_applied": row[14:16],
                "clipped": flag,
            }
            for agent, row, (v_r, omega_r), cost, flag in zip(
                self.agents, block, velocities, costs, clipped, strict=True
            )
        }

    def _infos_with_extras(
        self,
        block: FloatArray,
        velocities: list[list[float]],
        costs: list[float],
        clipped: list[bool],
    ) -> dict[str, dict[str, Any]]:
        """The infos with the realism entries (distances, contacts, avoidance)."""
        sim = self._require_sim()
        sel = self._sel
        extra: dict[str, list[Any]] = {}
        if self._report_safety:
            assert sim.safety is not None
            extra["robot_distance"] = sim.safety.robot_distance[0, sel].tolist()
            extra["contact"] = sim.safety.contact[0, sel].tolist()
            if self._report_obstacles:
                distance = sim.safety.obstacle_distance[0, sel]
                extra["obstacle_distance"] = distance.tolist()
        if self._report_avoidance:
            avoiding = sim.avoiding
            extra["avoiding"] = (
                [False] * len(self.agents)
                if avoiding is None or self._step_count == 0
                else avoiding[0, sel].tolist()
            )
        infos = {}
        for i, agent in enumerate(self.agents):
            row = block[i]
            infos[agent] = {
                "desired_pose": row[0:3],
                "reference_pose": row[3:6],
                "v_r": velocities[i][0],
                "omega_r": velocities[i][1],
                "formation": row[6:10],
                "formation_desired": row[10:14],
                "cost": costs[i],
                "action_applied": row[14:16],
                "clipped": clipped[i],
                **{key: values[i] for key, values in extra.items()},
            }
        return infos
