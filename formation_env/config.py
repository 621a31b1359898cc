"""The env's options: one table, one frozen config, validated once.

``FormationEnv``, ``BatchedFormationEnv`` and ``agents.FormationVecEnv``
take the same keyword options; ``ENV_OPTIONS`` lists them with their
defaults and meaning (the option table of ``docs/env.md`` is printed from
it, and the env docstrings point here), and ``EnvConfig.from_options``
checks them all at once, with errors that name the option, the value and
what is allowed. Any other
keyword is an option of the scenario (``formation_env.scenario_options``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from .model.control import RHLFGains
from .model.tracking import PAPER_WEIGHTS, CostWeights
from .model.unicycle import InputLimits
from .sim.realism import REALISM_DEFAULTS, RealismOptions, check_limits, realism_options

LEADER_MODES = ("rhlf", "ideal", "agent")
"""How ``R_1`` moves: the RH-LF law on its reference, exactly on it, or by an agent."""

MAX_EPISODE_STEPS = 1_000_000
"""The most control steps an episode may have (``duration / dt``, ``max_cycles``)."""

MAX_DT = 1.0
"""The longest control period accepted, s (the env's ``dt`` is in ``(0, MAX_DT]``)."""


def check_dt(dt: Any, name: str = "dt") -> float:
    """A control period in ``(0, MAX_DT]`` s, or an error naming ``name``."""
    if not (
        isinstance(dt, (int, float, np.integer, np.floating))
        and not isinstance(dt, (bool, np.bool_))
        and math.isfinite(dt)
        and 0 < dt <= MAX_DT
    ):
        raise ValueError(
            f"{name} must be a number of seconds in (0, {MAX_DT:g}], got {dt!r}"
        )
    return float(dt)


class EnvOption(NamedTuple):
    """One env option: its default and what it means."""

    name: str
    default: Any
    help: str


ENV_OPTIONS: tuple[EnvOption, ...] = (
    EnvOption(
        "leader",
        "rhlf",
        "how `R1` moves: the RH-LF law on its reference (`rhlf`), exactly on it "
        "(`ideal`), or as the agent `robot_1` (`agent`)",
    ),
    EnvOption(
        "normalize_actions",
        False,
        "actions in `Box(-1, 1)`, mapped affinely onto each robot's limits (22)",
    ),
    EnvOption("max_cycles", None, "cap on the episode's steps (None: the scenario's)"),
    EnvOption("dt", 0.1, "control period (the paper's delta), s, in (0, 1]"),
    EnvOption("weights", (0.1, 0.1, 0.05), "`q1, q2, q3 >= 0` of the stage cost (13)"),
    EnvOption(
        "observation_bound",
        None,
        "a bound in m on `x_e`, `y_e` (either sign) in the observations: they "
        "are clipped to it and the observation Box is finite (None: unbounded); "
        "the reward is the true error's",
    ),
    EnvOption(
        "leader_gains",
        None,
        "`RHLFGains` of the leader's law (None: the paper's); its `limits` are "
        "every robot's input limits (22)",
    ),
    EnvOption(
        "pose_noise",
        REALISM_DEFAULTS["pose_noise"],
        "std of Gaussian noise on each measured pose `(x, y, theta)`, m, m, rad, "
        "every step (one number: all three)",
    ),
    EnvOption(
        "actuator_noise",
        REALISM_DEFAULTS["actuator_noise"],
        "std of Gaussian noise on each applied `(v, omega)`, m/s, rad/s, then "
        "clipped to the robot's limits",
    ),
    EnvOption(
        "delay",
        REALISM_DEFAULTS["delay"],
        "measurement delay `k`, control steps: robots act on the observation "
        "measured `k` steps ago",
    ),
    EnvOption(
        "robot_limits",
        None,
        "one `InputLimits` or `((v_min, v_max), (omega_min, omega_max))` per "
        "robot `R1..Rn` instead of (22) for all",
    ),
    EnvOption(
        "safety_radius",
        None,
        "robots are discs of this radius, m; the infos get `robot_distance`, "
        "`contact` (and `obstacle_distance`)",
    ),
    EnvOption(
        "terminate_on_contact",
        False,
        "a contact ends the episode (a termination, with the contact penalty); "
        "needs `safety_radius`",
    ),
    EnvOption("contact_penalty", 1.0, "the constant part of the contact penalty, cost"),
    EnvOption(
        "avoidance",
        False,
        "the A3 avoidance layer overrides commands near robots and obstacles; "
        "the infos get `avoiding`",
    ),
    EnvOption(
        "avoidance_distance",
        0.25,
        "the gap (distance minus contact distance) within which A3 acts, m",
    ),
)
"""Every env option, in the order of the docs."""

ENV_OPTION_NAMES = tuple(option.name for option in ENV_OPTIONS)
"""The env's option names (any other keyword is a scenario option)."""

_REALISM_NAMES = tuple(REALISM_DEFAULTS)


def options_table() -> str:
    """``ENV_OPTIONS`` as a Markdown table (option, default, meaning)."""
    lines = ["| option | default | meaning |", "|---|---|---|"]
    lines += [f"| `{o.name}` | `{o.default!r}` | {o.help} |" for o in ENV_OPTIONS]
    return "\n".join(lines)


def split_options(options: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``options`` as (env options, scenario options)."""
    env = {k: v for k, v in options.items() if k in ENV_OPTION_NAMES}
    scenario = {k: v for k, v in options.items() if k not in ENV_OPTION_NAMES}
    return env, scenario


def _check_weights(weights: Any) -> CostWeights:
    if isinstance(weights, CostWeights):
        return weights
    allowed = "weights must be three finite numbers (q1, q2, q3) >= 0 of the cost (13)"
    if isinstance(weights, (str, bytes, Mapping)):
        raise ValueError(f"{allowed}, got {weights!r}")
    try:
        values = [float(q) for q in weights]
    except (TypeError, ValueError):
        raise ValueError(f"{allowed}, got {weights!r}") from None
    if len(values) != 3:
        raise ValueError(f"{allowed}, got {weights!r}")
    return CostWeights(*values)


@dataclass(frozen=True)
class EnvConfig:
    """The env's options, checked (see ``ENV_OPTIONS``).

    Attributes:
        leader: One of ``LEADER_MODES``.
        normalize_actions: Agents act in ``Box(-1, 1)``.
        max_cycles: An upper bound on the episode's steps, or None.
        dt: The control period in s.
        weights: The stage-cost weights (13).
        observation_bound: The bound (m) on ``|x_e|, |y_e|`` observed, or None.
        leader_gains: The leader's RH-LF law; its ``limits`` are the input
            limits (22) of every robot (unless ``realism.robot_limits``).
        realism: The realism options (all off by default).
    """

    leader: str = "rhlf"
    normalize_actions: bool = False
    max_cycles: int | None = None
    dt: float = 0.1
    weights: CostWeights = PAPER_WEIGHTS
    observation_bound: float | None = None
    leader_gains: RHLFGains = RHLFGains()
    realism: RealismOptions = RealismOptions()

    @property
    def limits(self) -> InputLimits:
        """The input limits (22)."""
        return self.leader_gains.limits

    @classmethod
    def from_options(cls, **options: Any) -> EnvConfig:
        """Check the env options (``ENV_OPTION_NAMES``; defaults for the others).

        ``robot_limits`` is checked by ``for_robots``, once the number of
        robots is known (the scenario's).

        Raises:
            ValueError: for an unknown option or a bad value, naming the
                option, the value and what is allowed.
        """
        unknown = sorted(set(options) - set(ENV_OPTION_NAMES))
        if unknown:
            raise ValueError(
                f"unknown env option(s) {unknown}; the env's options are "
                f"{list(ENV_OPTION_NAMES)}"
            )
        values = {o.name: o.default for o in ENV_OPTIONS} | options
        leader = values["leader"]
        if not isinstance(leader, str) or leader not in LEADER_MODES:
            raise ValueError(f"leader must be one of {LEADER_MODES}, got {leader!r}")
        dt = check_dt(values["dt"])
        max_cycles = values["max_cycles"]
        if max_cycles is not None and not (
            isinstance(max_cycles, (int, np.integer))
            and not isinstance(max_cycles, (bool, np.bool_))
            and 0 < max_cycles <= MAX_EPISODE_STEPS
        ):
            raise ValueError(
                "max_cycles must be None or an integer in "
                f"[1, {MAX_EPISODE_STEPS:,}], got {max_cycles!r}"
            )
        normalize = values["normalize_actions"]
        if not isinstance(normalize, (bool, np.bool_)):
            raise ValueError(
                f"normalize_actions must be True or False, got {normalize!r}"
            )
        gains = values["leader_gains"]
        if gains is not None and not isinstance(gains, RHLFGains):
            raise ValueError(
                f"leader_gains must be a formation_env.RHLFGains or None, got {gains!r}"
            )
        weights = _check_weights(values["weights"])
        bound = values["observation_bound"]
        if bound is not None and not (
            isinstance(bound, (int, float, np.integer, np.floating))
            and not isinstance(bound, (bool, np.bool_))
            and math.isfinite(bound)
            and bound > 0
        ):
            raise ValueError(
                "observation_bound must be None (unbounded) or a number of m > 0, "
                f"got {bound!r}"
            )
        realism = {k: values[k] for k in _REALISM_NAMES}
        limits = realism.pop("robot_limits")  # checked by for_robots(n)
        return cls(
            leader=leader,
            normalize_actions=bool(normalize),
            max_cycles=None if max_cycles is None else int(max_cycles),
            dt=float(dt),
            weights=weights,
            observation_bound=None if bound is None else float(bound),
            leader_gains=gains or RHLFGains(weights=weights),
            realism=replace(realism_options(0, **realism), robot_limits=limits),
        )

    def for_robots(self, n_robots: int) -> EnvConfig:
        """This config for ``n_robots`` robots: ``robot_limits`` checked.

        Raises:
            ValueError: ``robot_limits`` is not one entry per robot, each an
                ``InputLimits`` or ``((v_min, v_max), (omega_min, omega_max))``.
        """
        limits = self.realism.robot_limits
        if limits is None:
            return self
        checked = check_limits(limits, n_robots)
        return replace(self, realism=replace(self.realism, robot_limits=checked))


class OptionsView:
    """The env options as read-only attributes of an env (from its ``_config``)."""

    _config: EnvConfig

    @property
    def config(self) -> EnvConfig:
        """The checked env options (frozen)."""
        return self._config

    @property
    def leader(self) -> str:
        """How ``R_1`` moves (one of ``LEADER_MODES``)."""
        return self.config.leader

    @property
    def normalize_actions(self) -> bool:
        """Whether agents act in ``Box(-1, 1)``."""
        return self.config.normalize_actions

    @property
    def max_cycles(self) -> int | None:
        """An upper bound on the episode's steps, or None."""
        return self.config.max_cycles

    @property
    def dt(self) -> float:
        """The control period in s."""
        return self.config.dt

    @property
    def weights(self) -> CostWeights:
        """The stage-cost weights (13)."""
        return self.config.weights

    @property
    def leader_gains(self) -> RHLFGains:
        """The leader's RH-LF law."""
        return self.config.leader_gains

    @property
    def limits(self) -> InputLimits:
        """The input limits (22)."""
        return self.config.limits

    @property
    def realism(self) -> RealismOptions:
        """The realism options."""
        return self.config.realism
