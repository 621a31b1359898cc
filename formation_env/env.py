"""The formation environment: a PettingZoo ``ParallelEnv``."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from .batch import BatchedFormationEnv
from .config import ENV_OPTION_NAMES, EnvConfig, OptionsView, split_options
from .model.unicycle import FloatArray
from .raster import formation_frame
from .render import RENDER_MODES, check_render_mode, require_matplotlib
from .scenarios.builtin import get_scenario
from .scenarios.scenario import Scenario
from .sim.layout import INFO_SIZE, OBS_OMEGA_R, OBS_V_R, AgentInfos, info_block
from .sim.simulator import FormationSimulator

ENV_OPTIONS = ENV_OPTION_NAMES
"""The env's own options (any other keyword is a scenario option)."""


class FormationEnv(OptionsView, ParallelEnv):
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
    ``avoidance``, ``avoidance_distance``: see ``formation_env.sim.realism``,
    ``formation_env.sim.obstacles`` and ``formation_env.sim.avoidance``. Noise and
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
    * ``render_mode``: ``None``, ``"rgb_array"`` (an ``HxWx3`` uint8 frame,
      drawn with numpy on every install) or ``"human"`` (a matplotlib window:
      the ``render`` extra; ``metadata["render_modes"]`` lists it only where
      matplotlib is installed).
    * the env options (``leader``, ``normalize_actions``, ``max_cycles``,
      ``dt``, ``weights``, ``leader_gains`` and the realism options): the
      table ``formation_env.config.ENV_OPTIONS`` (and the option table of
      ``docs/env.md``) lists them with their defaults and meaning.
    * any other keyword: an option of the scenario
      (``formation_env.scenario_options(name)``).

    ``FormationEnv`` is the PettingZoo face of ``BatchedFormationEnv`` at
    ``B = 1``: one action map, one episode end and contact penalty.

    ## Version history

    * v0: initial version.
    """

    metadata: dict[str, Any] = {
        "name": "formation_v0",
        "render_modes": RENDER_MODES,
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self, scenario: str = "paper", render_mode: str | None = None, **options: Any
    ) -> None:
        if not isinstance(scenario, str):
            raise ValueError(f"scenario must be a name (str), got {scenario!r}")
        spec = get_scenario(scenario)
        check_render_mode(render_mode)
        env_options, scenario_options = split_options(options)
        unknown = sorted(set(scenario_options) - set(spec.options))
        if unknown:
            raise ValueError(
                f"unknown option(s) {unknown} for scenario {scenario!r}; the env's "
                f"options are {list(ENV_OPTIONS)} and the scenario's are "
                f"{sorted(spec.options)}"
            )
        self.batch = BatchedFormationEnv(
            1,
            scenario,
            scenario_options,
            auto_reset=False,
            with_formation=True,
            **env_options,
        )
        batch = self.batch
        self.scenario_name = scenario
        self.render_mode = render_mode
        self.n_robots = n = batch.n_robots
        self.possible_agents = list(batch.possible_agents)
        self.agents: list[str] = []
        rows = batch.agent_rows
        # Rows of the agents in the (n, ...) arrays: a slice (they are contiguous).
        self._sel = slice(int(rows[0]), int(rows[-1]) + 1)
        real = self.realism
        self._report_safety = real.safety_radius is not None
        self._report_obstacles = self._report_safety and bool(
            batch.scenarios[0].obstacles
        )
        self._report_avoidance = real.avoidance
        extra_keys = []
        if self._report_safety:
            extra_keys += ["robot_distance", "contact"]
        if self._report_obstacles:
            extra_keys.append("obstacle_distance")
        if self._report_avoidance:
            extra_keys.append("avoiding")
        self._extra_keys = tuple(extra_keys)

        limits = self.limits
        low, high = limits.low.astype(np.float32), limits.high.astype(np.float32)
        if self.normalize_actions:
            action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
            self.action_spaces = {a: action_space for a in self.possible_agents}
        elif real.robot_limits is None:
            action_space = gymnasium.spaces.Box(low, high, dtype=np.float32)
            self.action_spaces = {a: action_space for a in self.possible_agents}
        else:
            self.action_spaces = {
                agent: gymnasium.spaces.Box(
                    real.robot_limits[j].low.astype(np.float32),
                    real.robot_limits[j].high.astype(np.float32),
                )
                for agent, j in zip(self.possible_agents, rows.tolist(), strict=True)
            }
        self.observation_spaces = {
            a: gymnasium.spaces.Box(
                batch.observation_low, batch.observation_high, dtype=np.float32
            )
            for a in self.possible_agents
        }
        self.state_space = gymnasium.spaces.Box(
            -np.inf, np.inf, shape=(8 * n,), dtype=np.float32
        )
        m = len(self.possible_agents)
        self._info_shape = (1, m, INFO_SIZE)
        self._agent_infos = AgentInfos(m)
        self._action_block = np.zeros((1, m, 2))  # the actions as the kernel takes them
        self._history: list[FloatArray] = []
        self._renderer: Any = None

    @property
    def config(self) -> EnvConfig:
        """The checked env options."""
        return self.batch.config

    @property
    def max_cycles(self) -> int | None:
        """An upper bound on the episode's steps (None: the scenario's end).

        Settable (``pettingzoo.test.parallel_api_test`` sets it); it applies
        from the next ``reset``.
        """
        return self.config.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int | None) -> None:
        self.batch.max_cycles = value

    @property
    def extra_info_keys(self) -> tuple[str, ...]:
        """The realism entries of every agent's info, beyond ``layout.INFO_KEYS``.

        ``robot_distance`` and ``contact`` with ``safety_radius``, and
        ``obstacle_distance`` where the scenario has obstacles; ``avoiding``
        with ``avoidance``. Empty without realism.
        """
        return self._extra_keys

    @property
    def sim(self) -> FormationSimulator | None:
        """The simulator (None before the first ``reset``)."""
        return self.batch.sim if self.batch.sim.batch_size else None

    @property
    def scenario(self) -> Scenario:
        """The current episode's scenario."""
        return self.batch.scenarios[0]

    @property
    def np_random(self) -> np.random.Generator:
        """The env's generator (made on first use; ``reset(seed=...)`` reseeds it)."""
        return self.batch.rng(0)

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
        """Start an episode; ``seed`` makes it reproducible.

        Bit for bit on one machine with one set of library versions; across
        machines the floats agree to about 1e-6 relative (docs: Layout,
        golden episodes).
        """
        if self.render_mode == "human":
            require_matplotlib()  # before the episode starts
        first = self.batch.reset(seed=seed)[0]
        self.agents = list(self.possible_agents)
        sim = self.batch.sim
        self._history = [sim.poses[0].copy()] if self.render_mode else []
        info = info_block(sim.state[:, 0, self._sel])
        observations = dict(zip(self.agents, first, strict=True))
        infos = self._agent_infos(info, self.agents, [False] * len(self.agents))
        if self._extra_keys:
            self._put_extra_infos(infos, False)
        return observations, infos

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
        agents = self.agents
        if not agents:
            raise RuntimeError("the episode is over (or not started): call reset()")
        info = np.empty(self._info_shape)  # new: the infos' arrays are its views
        try:
            observation, reward, clipped, ended, truncated = self.batch.step_single(
                self._actions(actions), info
            )
        except ValueError:  # a non-finite action: name the agent as the env does
            self._checked_actions(actions)
            raise
        if self.render_mode:
            self._history.append(self.batch.sim.poses[0].copy())
        # agents first: zip stops at their end without asking the array for
        # another row (which strict=True would, at the cost of an IndexError)
        observations = dict(zip(agents, observation, strict=False))
        rewards = dict(zip(agents, reward, strict=True))
        # the entries layout.INFO_FIELDS (views of `info`), then `clipped`
        infos = self._agent_infos(info[0], agents, clipped)
        if self._extra_keys:
            self._put_extra_infos(infos, True)
        terminations = dict.fromkeys(agents, ended)
        truncations = dict.fromkeys(agents, truncated)
        if ended or truncated:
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
            (
                sim.poses[0].ravel(),
                tracking.error[0].ravel(),
                obs[:, OBS_V_R],
                obs[:, OBS_OMEGA_R],
            )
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
        sim = self._require_sim()
        history = np.asarray(self._history)
        desired = sim.tracking.desired[0]
        reference = sim.row("pose")[0]
        obstacles = self.scenario.obstacles
        if self.render_mode == "rgb_array":
            return formation_frame(
                history, desired, reference, self.scenario.graph.leaders, obstacles
            )
        from .render import FormationRenderer

        if self._renderer is None:
            fps = int(self.metadata["render_fps"])
            self._renderer = FormationRenderer(self.render_mode, fps)
        return self._renderer.draw(
            history,
            desired,
            reference,
            float(sim.time[0]),
            self.scenario.name,
            obstacles=obstacles,
        )

    def close(self) -> None:
        """Close the render window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------- helpers

    def _require_sim(self) -> FormationSimulator:
        sim = self.sim
        if sim is None:
            raise RuntimeError("call reset() first")
        return sim

    def _actions(self, actions: dict[str, Any]) -> FloatArray:
        """The live agents' actions as ``(1, m, 2)`` float64 (finite: checked later).

        The common case (numpy arrays of two numbers) is copied into the
        env's own block (the kernel only reads it, so it is the same block
        every step); anything else takes the checked path, which names the
        agent and the value.
        """
        agents = self.agents
        if type(actions) is dict and len(actions) == len(agents):
            block = self._action_block  # (no view of it kept: copies would split)
            for i, agent in enumerate(agents):
                row = actions.get(agent)
                # numpy arrays of numbers (not lists: [True, False] would pass as 1, 0)
                if (
                    type(row) is not np.ndarray
                    or row.dtype.kind not in "iuf"
                    or row.shape != (2,)
                ):
                    return self._checked_actions(actions)[None]
                block[0, i] = row
            return block
        return self._checked_actions(actions)[None]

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
            command[i] = self.check_action(agent, actions[agent])
        return command

    def check_action(self, agent: str, action: Any) -> FloatArray:
        """``action`` of ``agent`` as ``(2,)`` float64, or a ``ValueError`` naming both.

        An action is two finite numbers ``(v, omega)``: integers or floats,
        not strings, booleans or a masked array.
        """
        if isinstance(action, np.ma.MaskedArray):
            raise ValueError(f"action of {agent} must be numbers, got a masked array")
        try:
            raw = np.asarray(action)
        except (TypeError, ValueError):
            raise ValueError(f"action of {agent} is not numeric: {action!r}") from None
        if raw.dtype.kind not in "iuf":
            raise ValueError(
                f"action of {agent} must be two numbers (v, omega), got dtype "
                f"{raw.dtype}: {action!r}"
            )
        value = raw.astype(np.float64)
        if value.shape != (2,):
            raise ValueError(
                f"action of {agent} must have shape (2,) = (v, omega), got "
                f"shape {value.shape}: {action!r}"
            )
        if not np.all(np.isfinite(value)):
            raise ValueError(f"action of {agent} must be finite, got {value}")
        return value

    def _put_extra_infos(
        self, infos: dict[str, dict[str, Any]], stepped: bool
    ) -> None:
        """Add the ``extra_info_keys`` to each agent's info (``stepped``: of a step)."""
        extra = self._extra_infos(self.batch.sim, stepped)
        for i, entry in enumerate(infos.values()):
            for key, column in extra.items():
                entry[key] = column[i]

    def _extra_infos(
        self, sim: FormationSimulator, stepped: bool
    ) -> dict[str, list[Any]]:
        """The realism entries of the infos (distances, contacts, avoidance)."""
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
                if avoiding is None or not stepped
                else avoiding[0, sel].tolist()
            )
        return extra
