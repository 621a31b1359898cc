"""Realism on demand: sensor and actuator noise, measurement delay, per-robot limits.

Real robots are not the paper's ideal unicycles. These options make the
env harder; all are off by default, and then the simulator runs exactly
the paper's model (bit for bit the same numbers).

* **Pose-measurement noise** ``pose_noise = (s_x, s_y, s_theta)`` (m, m,
  rad): every robot's pose is measured as the true pose plus independent
  Gaussian noise of these standard deviations (heading wrapped), drawn
  from the env's own generator at every step. What a robot observes (its
  Kanayama error (5), and so its desired pose, from its leaders' *measured*
  poses, A2) is computed from the measured poses; the leader's RH-LF law
  sees its measured pose too. The true state, the reward and the cost ``J``
  stay the paper's, on the true error.
* **Measurement delay** ``delay = k`` (control steps): at step ``t`` every
  robot acts on the observation of the measurement taken at step ``t - k``
  (the whole observation, reference velocities included, is ``k`` steps
  old); in the first ``k`` steps of an episode, on the first measurement.
* **Actuator noise** ``actuator_noise = (s_v, s_omega)`` (m/s, rad/s): the
  command each robot's motors execute is the command plus Gaussian noise,
  then clipped to that robot's limits.
* **Per-robot limits** ``robot_limits``: one ``InputLimits`` per robot
  (robots of different kinds), instead of (22) for all.

The noise is drawn in chunks of ``NOISE_CHUNK`` steps (``NoiseStream``) from
each formation's generator, so that a formation of the batched env and a
``FormationEnv`` with the same seed draw the same numbers. This module has
the options (checked, with errors that say what is allowed), the
per-episode values and the array helpers; ``formation_env.sim.simulator``
applies them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..model.unicycle import FloatArray, InputLimits, wrap_angle
from .layout import NOISE_WIDTH

NOISE_CHUNK = 32
"""Steps of standard-normal draws taken from a generator at once."""

MAX_DELAY = 1000
"""The longest measurement delay accepted, in control steps."""


def _number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


MAX_NOISE_STD = 1e3
"""The largest noise standard deviation (m, rad, m/s or rad/s): beyond it the
noisy observations leave float32's range (inf, then NaN)."""


def check_stds(value: Any, count: int, name: str, units: str) -> tuple[float, ...]:
    """Standard deviations: one number for all components, or ``count`` of them.

    Raises:
        ValueError: naming the option, the value and what is allowed.
    """
    allowed = (
        f"{name} must be one number or {count} numbers >= 0 ({units}), "
        f"e.g. {name}={(0.02,) * count}"
    )
    if _number(value):
        values: tuple[float, ...] = (float(value),) * count
    elif isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, str):
        if len(value) != count or not all(_number(v) for v in value):
            raise ValueError(f"{allowed}; got {value!r}")
        values = tuple(float(v) for v in value)
    else:
        raise ValueError(f"{allowed}; got {value!r}")
    if not all(math.isfinite(v) and v >= 0.0 for v in values):
        raise ValueError(f"{allowed}; got {value!r}")
    if any(v > MAX_NOISE_STD for v in values):  # noisy poses would overflow float32
        raise ValueError(f"{allowed} and <= {MAX_NOISE_STD:g}; got {value!r}")
    return values


def check_limits(value: Any, n_robots: int, name: str = "robot_limits") -> tuple:
    """Per-robot input limits: ``n`` ``InputLimits``, or ``(n, 2, 2)`` numbers.

    Entry ``j`` is robot ``R_{j+1}``'s ``InputLimits`` or
    ``((v_min, v_max), (omega_min, omega_max))``.

    Raises:
        ValueError: naming the robot, the value and what is allowed.
    """
    allowed = (
        f"{name} must list {n_robots} entries, one per robot R1..R{n_robots}, each "
        "an InputLimits or ((v_min, v_max), (omega_min, omega_max)) in m/s and "
        "rad/s with min < max"
    )
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(
        value, (Sequence, np.ndarray)
    ):
        raise ValueError(f"{allowed}; got {value!r}")
    if len(value) != n_robots:
        raise ValueError(f"{allowed}; got {len(value)} entries")
    out = []
    for j, entry in enumerate(value):
        if isinstance(entry, InputLimits):
            out.append(entry)
            continue
        try:
            array = np.array(entry, dtype=np.float64)
        except (TypeError, ValueError):
            array = np.zeros(0)
        if array.shape != (2, 2):
            raise ValueError(f"{allowed}; R{j + 1} has {entry!r}")
        try:
            out.append(InputLimits(*array.ravel().tolist()))
        except ValueError as error:
            raise ValueError(f"{name}: R{j + 1}: {error}") from None
    return tuple(out)


def check_range(
    value: Any,
    name: str,
    low: float,
    integer: bool = False,
    units: str = "",
    optional: bool = True,
    high: float = math.inf,
) -> tuple[float, float] | None:
    """A ``(lo, hi)`` range with ``low <= lo <= hi <= high``, finite (or None: off)."""
    if value is None and optional:
        return None
    kind = "integers" if integer else "numbers"
    top = f" <= {high:g}" if high != math.inf else ""
    allowed = (
        f"{name} must be {'None or ' if optional else ''}two {kind} (lo, hi) with "
        f"{low:g} <= lo <= hi{top}{' in ' + units if units else ''}"
    )
    if (
        isinstance(value, (str, bytes))
        or not isinstance(value, (Sequence, np.ndarray))
        or len(value) != 2
        or not all(_number(v) for v in value)
    ):
        raise ValueError(f"{allowed}; got {value!r}")
    lo, hi = (float(v) for v in value)
    if integer and not (lo.is_integer() and hi.is_integer()):
        raise ValueError(f"{allowed}; got {value!r}")
    if not (math.isfinite(lo) and math.isfinite(hi) and low <= lo <= hi <= high):
        raise ValueError(f"{allowed}; got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class RealismOptions:
    """The env's realism and robustness options (all off by default).

    Attributes:
        pose_noise: Standard deviations ``(x, y, theta)`` of the pose
            measurement noise, m, m, rad.
        actuator_noise: Standard deviations ``(v, omega)`` of the actuator
            noise, m/s, rad/s.
        delay: Measurement delay in control steps.
        robot_limits: One ``InputLimits`` per robot, or None for (22) for all.
        safety_radius: Robots are discs of this radius (m): distances and
            contacts are reported in the infos; None: not checked.
        terminate_on_contact: End the episode (termination) at the first
            contact, with a penalty (``contact_penalty``); needs
            ``safety_radius``.
        contact_penalty: The constant added to the penalty of a contact
            termination (on top of the cost to the end at the current error).
        avoidance: Run the A3 avoidance layer (``formation_env.sim.avoidance``).
        avoidance_distance: The layer acts within this gap (m) of a hazard.
    """

    pose_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)
    actuator_noise: tuple[float, float] = (0.0, 0.0)
    delay: int = 0
    robot_limits: tuple[InputLimits, ...] | None = None
    safety_radius: float | None = None
    terminate_on_contact: bool = False
    contact_penalty: float = 1.0
    avoidance: bool = False
    avoidance_distance: float = 0.25

    @property
    def noisy(self) -> bool:
        """Whether any noise is drawn."""
        return any(self.pose_noise) or any(self.actuator_noise)

    @property
    def active(self) -> bool:
        """Whether any option differs from the paper's ideal robots."""
        return (
            self.noisy
            or self.delay > 0
            or self.robot_limits is not None
            or self.safety_radius is not None
            or self.avoidance
        )


REALISM_OPTIONS = tuple(f.name for f in fields(RealismOptions))
"""The names of the realism options (keywords of the env and the batched env)."""

REALISM_DEFAULTS = {f.name: f.default for f in fields(RealismOptions)}
"""Their defaults."""


def realism_options(n_robots: int, **options: Any) -> RealismOptions:
    """Check the realism options of an env of ``n_robots`` robots.

    Args:
        n_robots: Number of robots (for ``robot_limits``).
        **options: Any of ``REALISM_OPTIONS``.

    Raises:
        ValueError: for an unknown option, or a value of the wrong type,
            range or shape, saying what is allowed.
    """
    unknown = sorted(set(options) - set(REALISM_OPTIONS))
    if unknown:
        raise ValueError(
            f"unknown realism option(s) {unknown}; they are {list(REALISM_OPTIONS)}"
        )
    values = {**REALISM_DEFAULTS, **options}
    pose = check_stds(values["pose_noise"], 3, "pose_noise", "m, m, rad")
    actuator = check_stds(values["actuator_noise"], 2, "actuator_noise", "m/s, rad/s")
    delay = values["delay"]
    if not (
        isinstance(delay, (int, np.integer))
        and not isinstance(delay, (bool, np.bool_))
        and 0 <= delay <= MAX_DELAY
    ):
        raise ValueError(
            f"delay must be an integer number of control steps from 0 to "
            f"{MAX_DELAY}, got {delay!r}"
        )
    limits = values["robot_limits"]
    if limits is not None:
        limits = check_limits(limits, n_robots)
    radius = values["safety_radius"]
    if radius is not None and not (
        _number(radius) and math.isfinite(radius) and radius > 0
    ):
        raise ValueError(
            f"safety_radius must be None (off) or a number of m > 0, got {radius!r}"
        )
    flags = {}
    for name in ("terminate_on_contact", "avoidance"):
        if not isinstance(values[name], (bool, np.bool_)):
            raise ValueError(f"{name} must be True or False, got {values[name]!r}")
        flags[name] = bool(values[name])
    if flags["terminate_on_contact"] and radius is None:
        raise ValueError(
            "terminate_on_contact=True needs safety_radius (m) to define a contact"
        )
    penalty = values["contact_penalty"]
    if not (_number(penalty) and math.isfinite(penalty) and penalty >= 0):
        raise ValueError(f"contact_penalty must be a number >= 0, got {penalty!r}")
    distance = values["avoidance_distance"]
    if not (_number(distance) and math.isfinite(distance) and distance > 0):
        raise ValueError(
            f"avoidance_distance must be a number of m > 0, got {distance!r}"
        )
    return RealismOptions(
        pose_noise=pose,  # type: ignore[arg-type]
        actuator_noise=actuator,  # type: ignore[arg-type]
        delay=int(delay),
        robot_limits=limits,
        safety_radius=None if radius is None else float(radius),
        terminate_on_contact=flags["terminate_on_contact"],
        contact_penalty=float(penalty),
        avoidance=flags["avoidance"],
        avoidance_distance=float(distance),
    )


@dataclass(frozen=True)
class SimRealism:
    """What the simulator runs beyond the ideal model (per-episode values apart).

    Attributes:
        noise: Draw measurement and actuator noise every step.
        max_delay: The longest delay of any episode (the delay line's length).
        safety_radius: Check distances and contacts with this radius (m).
        avoidance_distance: Run the A3 layer within this gap (m).
    """

    noise: bool = False
    max_delay: int = 0
    safety_radius: float | None = None
    avoidance_distance: float | None = None


class RealismDraw(NamedTuple):
    """One episode's draws of a randomized scenario's realism ranges.

    Each is None where the scenario draws nothing (the env's option holds).
    """

    pose_noise: tuple[float, float, float] | None = None  # m, m, rad
    actuator_noise: tuple[float, float] | None = None  # m/s, rad/s
    delay: int | None = None  # control steps
    limit_scale: tuple[float, ...] | None = None  # (n,) factors on (22)


class EpisodeRealism(NamedTuple):
    """One episode's realism values (the env's options, or a scenario's draws)."""

    pose_std: FloatArray  # (3,) m, m, rad
    actuator_std: FloatArray  # (2,) m/s, rad/s
    delay: int  # control steps
    low: FloatArray  # (n, 2) each robot's v_min, omega_min
    high: FloatArray  # (n, 2) each robot's v_max, omega_max


def episode_realism(
    options: RealismOptions,
    drawn: RealismDraw | None,
    limits: InputLimits,
    n_robots: int,
) -> EpisodeRealism:
    """The episode's values: the env's options, or the episode's draws.

    A randomized scenario (``random`` with ``noise_range`` and the like)
    draws ``pose_noise``, ``actuator_noise``, ``delay`` and ``limit_scale``
    (each robot's limits (22) are multiplied by its factor) every episode.
    """
    drawn = drawn or RealismDraw()
    per_robot = options.robot_limits or (limits,) * n_robots
    low = np.array([lim.low for lim in per_robot])
    high = np.array([lim.high for lim in per_robot])
    if drawn.limit_scale is not None:
        factor = np.asarray(drawn.limit_scale, dtype=np.float64)[:, None]
        low, high = low * factor, high * factor
    pose = options.pose_noise if drawn.pose_noise is None else drawn.pose_noise
    actuator = (
        options.actuator_noise if drawn.actuator_noise is None else drawn.actuator_noise
    )
    return EpisodeRealism(
        pose_std=np.array(pose, dtype=float),
        actuator_std=np.array(actuator, dtype=float),
        delay=int(options.delay if drawn.delay is None else drawn.delay),
        low=low,
        high=high,
    )


# ------------------------------------------------------------------ arrays


def measured_poses(soa: FloatArray, std: FloatArray, noise: FloatArray) -> FloatArray:
    """Measured poses ``(3, B, n)``: true + ``std (3, B, 1)`` x ``noise (3, B, n)``.

    The heading is wrapped to ``[-pi, pi)``.
    """
    measured = soa + std * noise
    wrap_angle(measured[2], out=measured[2])
    return measured


class NoiseStream:
    """Standard-normal draws for every formation's steps, chunk by chunk.

    Row ``k`` of a formation's episode holds ``NOISE_WIDTH`` draws per robot:
    the measurement noise of the measurement at step ``k`` (``k = 0`` at the
    reset) and the actuator noise of the command applied at step ``k``. Rows
    are drawn ``chunk`` at a time from the formation's generator, when first
    needed, so the draws depend only on the formation's generator and its
    step count (not on the batch around it).

    Args:
        n_robots: Robots per formation.
        chunk: Rows per draw.
    """

    def __init__(self, n_robots: int, chunk: int = NOISE_CHUNK) -> None:
        self.n_robots = n_robots
        self.chunk = chunk
        self._block = np.zeros((0, chunk, NOISE_WIDTH, n_robots))
        self._start = np.zeros(0, dtype=np.intp)
        self._rngs: list[np.random.Generator] = []

    def restart(
        self, slots: Sequence[int], rngs: Sequence[np.random.Generator], batch: int
    ) -> None:
        """Start formations ``slots`` at row 0 with generators ``rngs``."""
        if self._block.shape[0] != batch:
            self._block = np.zeros((batch, self.chunk, NOISE_WIDTH, self.n_robots))
            self._start = np.zeros(batch, dtype=np.intp)
            self._rngs = [np.random.default_rng(0)] * batch
        for slot, rng in zip(slots, rngs, strict=True):
            self._rngs[slot] = rng
            self._start[slot] = 0
            self._draw(slot)

    def _draw(self, slot: int) -> None:
        self._block[slot] = self._rngs[slot].standard_normal(
            (self.chunk, NOISE_WIDTH, self.n_robots)
        )

    def rows(self, rows: NDArray[np.intp]) -> FloatArray:
        """``(NOISE_WIDTH, B, n)``: row ``rows[b]`` of every formation ``b``.

        Rows must not go back (except by ``restart``) nor skip a chunk.
        """
        local = rows - self._start
        ahead = local >= self.chunk
        if ahead.any():
            for slot in np.flatnonzero(ahead).tolist():
                self._start[slot] += self.chunk
                self._draw(slot)
            local = rows - self._start
        picked = self._block[np.arange(rows.shape[0]), local]  # (B, W, n)
        return picked.transpose(1, 0, 2)


class DelayLine:
    """The last ``max_delay + 1`` observations of every formation (a ring).

    Args:
        max_delay: The longest delay in steps.
        n_robots: Robots per formation.
        width: Observation entries per robot.
    """

    def __init__(self, max_delay: int, n_robots: int, width: int = 5) -> None:
        self.length = max_delay + 1
        self._ring = np.zeros((self.length, width, 0, n_robots))

    def restart(self, slots: NDArray[np.intp], first: FloatArray, batch: int) -> None:
        """Fill the ring of ``slots`` with their first observation ``(W, k, n)``."""
        if self._ring.shape[2] != batch:
            shape = self._ring.shape
            self._ring = np.zeros((shape[0], shape[1], batch, shape[3]))
        self._ring[:, :, slots] = first[None]

    def push(
        self, step: NDArray[np.intp], observation: FloatArray, delay: NDArray[np.intp]
    ) -> FloatArray:
        """Store the observations ``(W, B, n)`` of ``step``; return ``step - delay``'s.

        In the first ``delay`` steps of an episode that is the first one
        (the ring was filled with it at the restart).
        """
        index = np.arange(step.shape[0])
        self._ring[step % self.length, :, index] = observation.transpose(1, 0, 2)
        return self._ring[(step - delay) % self.length, :, index].transpose(1, 0, 2)


def sim_realism(
    options: RealismOptions, scenarios: Sequence[Any], max_delays: Sequence[int]
) -> SimRealism | None:
    """What the simulator must run for these options and scenarios (None: nothing).

    Args:
        options: The env's realism options.
        scenarios: A first draw of every scenario the env runs; a randomized
            one that draws noise, a delay or limit factors has them set.
        max_delays: The longest delay each scenario can draw (0: none).

    Raises:
        ValueError: where an option and a scenario's draw of it are both set.
    """
    ranges = [r for s in scenarios if (r := getattr(s, "realism_ranges", None))]
    for scenario in scenarios:
        drawn = getattr(scenario, "realism_ranges", None)
        if drawn is None:
            continue
        for field, value, what in (
            ("noise", any(options.pose_noise), "pose_noise"),
            ("actuator_noise", any(options.actuator_noise), "actuator_noise"),
            ("delay", options.delay > 0, "delay"),
        ):
            if getattr(drawn, field) is not None and value:
                raise ValueError(
                    f"{what} is set and scenario {scenario.name!r} draws it too "
                    f"({field}_range): set one of them"
                )
    noise = options.noisy or any(
        r.noise is not None or r.actuator_noise is not None for r in ranges
    )
    max_delay = max([options.delay, *max_delays])
    scaled = any(r.limit_scale is not None for r in ranges)
    if not (options.active or noise or max_delay or scaled):
        return None
    return SimRealism(
        noise=noise,
        max_delay=max_delay,
        safety_radius=options.safety_radius,
        avoidance_distance=options.avoidance_distance if options.avoidance else None,
    )
