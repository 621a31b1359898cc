"""A scenario: the paper's formation task ``FT(t)`` and ``F(t)``, and its checks.

``Scenario`` holds a leader path, a formation schedule, an interaction graph,
a duration, a start and obstacles; its reference table (on the env's time
grid, checked against the input limits (22)) is built once per ``dt``.
``RealismRanges`` are the ranges a randomized scenario draws its realism
values from every episode. The option checks here are shared by every
scenario builder (``formation_env.scenarios.builtin``), each with an error that
names the option, the value and what is allowed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import MAX_EPISODE_STEPS, check_dt
from ..model.unicycle import (
    PAPER_LIMITS,
    FloatArray,
    InputLimits,
    wrap_float,
)
from ..sim.obstacles import as_polygons, robot_distances
from ..sim.realism import MAX_NOISE_STD, RealismDraw
from .path import LeaderPath
from .reference import (
    InteractionGraph,
    ReferenceTable,
    check_reference_limits,
    path_reference_table,
)
from .shapes import FormationSchedule

MAX_COORDINATE = 1e6
"""The largest start coordinate accepted, m (observations are float32)."""

MIN_START_DISTANCE = 0.01
"""The least distance between two robots' given start positions, m: closer,
they are on each other (whatever their size)."""

GraphSpec = Sequence[Sequence[int]] | str | None
"""Leaders of ``R_2 .. R_n``, numbered from 1 as in the paper (``[[1], [1, 2]]``),
a name of ``NAMED_GRAPHS`` (``"star"``, ``"chain"``) or None (``star``)."""


@dataclass(frozen=True)
class RealismRanges:
    """Domain randomization: ranges drawn from the env's generator every episode.

    Each is ``(lo, hi)`` or None (not drawn). The draws come after the
    scenario and its start poses, so a seed gives the same path and start
    with or without them.

    Attributes:
        noise: Pose-measurement noise std ``s ~ U(lo, hi)``: ``(s, s, s)`` in
            m, m, rad.
        actuator_noise: Actuator noise std ``a ~ U(lo, hi)``: ``(a, a)`` in
            m/s, rad/s.
        delay: Measurement delay, an integer in ``[lo, hi]`` steps.
        limit_scale: A factor ``~ U(lo, hi)`` per robot on its input limits.
    """

    noise: tuple[float, float] | None = None
    actuator_noise: tuple[float, float] | None = None
    delay: tuple[float, float] | None = None
    limit_scale: tuple[float, float] | None = None

    @property
    def max_delay(self) -> int:
        """The longest delay drawn, in steps."""
        return 0 if self.delay is None else int(self.delay[1])

    def draw(self, rng: np.random.Generator, n_robots: int) -> RealismDraw:
        """This episode's values, drawn from ``rng``."""
        pose_noise = actuator_noise = delay = limit_scale = None
        if self.noise is not None:
            pose_noise = (float(rng.uniform(*self.noise)),) * 3
        if self.actuator_noise is not None:
            actuator_noise = (float(rng.uniform(*self.actuator_noise)),) * 2
        if self.delay is not None:
            lo, hi = int(self.delay[0]), int(self.delay[1])
            delay = int(rng.integers(lo, hi + 1))
        if self.limit_scale is not None:
            factors = rng.uniform(*self.limit_scale, size=n_robots)
            limit_scale = tuple(float(f) for f in factors)
        return RealismDraw(pose_noise, actuator_noise, delay, limit_scale)


@dataclass(frozen=True)
class Scenario:
    """A formation task (the paper's ``FT(t)`` and ``F(t)``).

    Attributes:
        name: Scenario name.
        path: The group leader's reference path.
        schedule: Formation shapes over time.
        graph: The interaction graph ``G_LF``.
        duration: Episode length in seconds.
        initial_poses: ``(n, 3)`` start poses, or None for the references at 0.
        initial_noise: Standard deviations (m, rad) of Gaussian noise added to
            the start poses at every reset, drawn from the env's generator.
        obstacles: Static obstacles, each an ``(m, 2)`` polygon in m.
        realism_ranges: Ranges of noise, delay and limit factors drawn for
            every episode (domain randomization), or None: the episode's
            draws are a ``RealismDraw`` of ``formation_env.sim.episodes.Episode``,
            not part of the (static) scenario.
        fitted: The factors ``(space, time)`` by which the path was stretched
            to respect (22) (``formation_env.scenarios.fitting``); ``(1, 1)``: as built.
    """

    name: str
    path: LeaderPath
    schedule: FormationSchedule
    graph: InteractionGraph
    duration: float
    initial_poses: FloatArray | None = None
    initial_noise: tuple[float, float] = (0.0, 0.0)
    obstacles: tuple[FloatArray, ...] = ()
    realism_ranges: RealismRanges | None = None
    fitted: tuple[float, float] = (1.0, 1.0)
    _tables: dict[float, ReferenceTable] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )
    _checked: set[tuple[float, InputLimits]] = field(
        default_factory=set, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        n = self.graph.n_robots
        if self.schedule.n_robots != n:
            raise ValueError(
                f"{self.name}: the shapes have {self.schedule.n_robots} robots, "
                f"the graph {n}"
            )
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(
                f"{self.name}: duration must be > 0 s, got {self.duration}"
            )
        if self.initial_poses is not None:
            poses = np.asarray(self.initial_poses, dtype=np.float64)
            if poses.shape != (n, 3) or not np.all(np.isfinite(poses)):
                raise ValueError(
                    f"{self.name}: initial_poses must be finite, of shape ({n}, 3), "
                    f"got shape {poses.shape}"
                )
            if np.abs(poses).max() > MAX_COORDINATE:
                raise ValueError(
                    f"{self.name}: initial_poses must lie within "
                    f"{MAX_COORDINATE:g} m (and rad) of the origin, got "
                    f"{np.abs(poses).max():g}"
                )
            check_start_distance(poses, f"{self.name}: initial_poses")
        start = np.asarray(self.path.start, dtype=np.float64)
        if not np.abs(start).max() <= MAX_COORDINATE:
            raise ValueError(
                f"{self.name}: the path's start must lie within {MAX_COORDINATE:g} "
                f"m (and rad) of the origin, got {self.path.start}"
            )
        noise = np.asarray(self.initial_noise, dtype=object)
        if (
            noise.shape != (2,)
            or not all(isinstance(v, (int, float, np.number)) for v in noise)
            or not np.isfinite(noise.astype(float)).all()
            or min(noise) < 0
            or max(noise) > MAX_NOISE_STD
        ):
            raise ValueError(
                f"{self.name}: initial_noise must be two finite stds from 0 to "
                f"{MAX_NOISE_STD:g} (m, rad), got {self.initial_noise}"
            )
        object.__setattr__(
            self, "obstacles", as_polygons(self.obstacles, f"{self.name}: obstacles")
        )

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return self.graph.n_robots

    def num_steps(self, dt: float) -> int:
        """Control steps in an episode: ``ceil(duration / dt)``."""
        return int(np.ceil(self.duration / dt - 1e-9))

    def reference(
        self, dt: float, limits: InputLimits = PAPER_LIMITS, check: bool = True
    ) -> ReferenceTable:
        """The reference table on the grid ``t_k = k dt``, checked against (22).

        The table is built once per ``dt`` (in ``(0, MAX_DT]`` s,
        ``formation_env.config.check_dt``) and kept (read-only) on the
        scenario, so a builder that checked it does not pay for it twice;
        nor is it checked twice against the same limits.
        """
        key = float(dt)
        table = self._tables.get(key)
        if table is not None:
            if check and (key, limits) not in self._checked:
                check_reference_limits(table, limits, self.name)
                self._checked.add((key, limits))
            return table
        check_dt(dt)
        steps = self.num_steps(dt)
        if steps > MAX_EPISODE_STEPS:  # before anything is allocated
            raise ValueError(
                f"scenario {self.name!r}: duration {self.duration:g} s at "
                f"dt={dt:g} s is {steps:,} control steps; the limit is "
                f"{MAX_EPISODE_STEPS:,}: raise dt or shorten the duration"
            )
        time = np.arange(steps + 1, dtype=np.float64) * dt
        # Checked while it is built: a refused path is not integrated.
        table = path_reference_table(
            self.path,
            self.schedule,
            self.graph,
            time,
            limits if check else None,
            self.name,
        )
        for array in table:
            array.setflags(write=False)
        self._tables[key] = table
        if check:
            self._checked.add((key, limits))
        return table

    def start_poses(
        self, table: ReferenceTable, rng: np.random.Generator
    ) -> FloatArray:
        """Start poses: the given or reference ones, plus noise from ``rng``."""
        base = table.pose[0] if self.initial_poses is None else self.initial_poses
        poses = np.array(base, dtype=np.float64)
        pos_std, heading_std = self.initial_noise
        if pos_std > 0 or heading_std > 0:
            noise = rng.standard_normal(poses.shape) * (pos_std, pos_std, heading_std)
            poses = poses + noise
        poses[:, 2] = [wrap_float(a) for a in poses[:, 2].tolist()]
        return poses


NAMED_GRAPHS = {"star": InteractionGraph.star, "chain": InteractionGraph.chain}
"""Graphs named by a word: ``star`` (the default) and ``chain`` (the paper's)."""


def graph_of(graph: GraphSpec, n: int) -> InteractionGraph:
    """The interaction graph of ``n`` robots from its spec (None: ``star``).

    Raises:
        ValueError: the spec is not one or two leaders (1-based) per follower.
    """
    if graph is None:
        return InteractionGraph.star(n)
    if isinstance(graph, str) and graph in NAMED_GRAPHS:
        return NAMED_GRAPHS[graph](n)
    allowed = (
        f"graph must be 'star', 'chain' or list the leaders of R2..R{n}, numbered "
        f"from 1: one (SBOC) or two (SSOC) each, e.g. "
        f"{[[1]] + [[j - 1, j] for j in range(2, n)]}"
    )
    try:
        leaders = [
            tuple(robot_number(i) - 1 for i in lead)
            for lead in graph
            if not isinstance(lead, (str, bytes))
        ]
    except TypeError:
        raise ValueError(f"{allowed}; got {graph!r}") from None
    if isinstance(graph, (str, bytes)) or len(leaders) != len(graph):
        raise ValueError(f"{allowed}; got {graph!r}")
    if len(leaders) != n - 1:
        raise ValueError(
            f"graph must list the leaders of R2..R{n} ({n - 1} entries), got "
            f"{len(leaders)}"
        )
    return InteractionGraph(((),) + tuple(leaders))


def check_start_distance(poses: FloatArray, name: str) -> None:
    """Refuse start poses of two robots closer than ``MIN_START_DISTANCE``.

    Raises:
        ValueError: naming the two robots, their distance and the least allowed.
    """
    distance = robot_distances(poses)
    i, j = np.unravel_index(np.argmin(distance), distance.shape)
    if distance[i, j] < MIN_START_DISTANCE * (1.0 - 1e-9):  # round-off spared
        raise ValueError(
            f"{name} put R{i + 1} and R{j + 1} {distance[i, j]:.3g} m apart: robots "
            f"must start at least {MIN_START_DISTANCE:g} m apart (not on each other)"
        )


def robot_number(value: Any) -> int:
    """A robot number (an integer, not a bool); ``TypeError`` otherwise."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(value)
    return int(value)


def positive_number(
    value: Any, name: str, units: str, zero: bool = False, high: float = np.inf
) -> float:
    """A finite number > 0 (>= 0 with ``zero``), ``<= high``, or an error saying so."""
    ok = (
        isinstance(value, (int, float, np.integer, np.floating))
        and not isinstance(value, (bool, np.bool_))
        and np.isfinite(value)
        and (value >= 0 if zero else value > 0)
        and value <= high
    )
    if not ok:
        bound = ">= 0" if zero else "> 0"
        top = f" and at most {high:g}" if high != np.inf else ""
        raise ValueError(
            f"{name} must be a number {bound} ({units}){top}, got {value!r}"
        )
    return float(value)


def check_n_robots(n_robots: int) -> int:
    """``n_robots`` from 2 to 12, or an error saying so."""
    if not isinstance(n_robots, (int, np.integer)) or not 2 <= n_robots <= 12:
        raise ValueError(f"n_robots must be an integer from 2 to 12, got {n_robots!r}")
    return int(n_robots)


def initial_poses_of(initial_poses: Any) -> FloatArray | None:
    """Start poses as an array (checked by ``Scenario``), or None."""
    if initial_poses is None:
        return None
    try:
        return np.asarray(initial_poses, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            "initial_poses must be an (n, 3) array of (x, y, theta) in m, m, rad, "
            f"got {initial_poses!r}"
        ) from None


def std_pair(value: Any, name: str = "initial_noise") -> tuple[float, float]:
    """Two stds (m, rad) from a pair (or one number for both)."""
    if isinstance(value, (int, float, np.number)) and not isinstance(value, bool):
        return (float(value), float(value))
    try:
        pair: tuple[Any, ...] = tuple(value)
    except TypeError:
        pair = ()
    if len(pair) != 2:
        raise ValueError(
            f"{name} must be two stds >= 0 (m, rad), e.g. (0.3, 0.3), got {value!r}"
        )
    return (pair[0], pair[1])
