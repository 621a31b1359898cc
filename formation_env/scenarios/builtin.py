"""The built-in scenarios: named builders of ``Scenario``, and their registry.

Every built-in is defined once. The parametric ones (``straight``,
``circle``, ``s_curve``, ``random``: any size, shape, radius, speed) are
builders here, their keyword options their signatures; the fixed ones
(``paper``, ``fig1``) are scenario files in ``scenarios/files/``, which
their builders read, adding only the options ``initial_poses`` and
``obstacles``. ``SCENARIOS`` lists them and ``scenario_options(name)``
their options and defaults. A scenario is checked when its reference is
built: every robot's reference must respect the input limits (22), or it
is refused with the robot, the time and the excess.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..model.unicycle import PAPER_LIMITS, FloatArray, InputLimits
from ..sim.obstacles import as_polygons
from ..sim.realism import MAX_DELAY, MAX_NOISE_STD, check_range
from .file import SCENARIO_FILES, load_scenario
from .fitting import fit_to_limits
from .path import LeaderPath, PiecewiseLinear, ramped_turn_rate
from .reference import InteractionGraph
from .scenario import (
    MAX_COORDINATE,
    GraphSpec,
    RealismRanges,
    Scenario,
    check_n_robots,
    graph_of,
    initial_poses_of,
    positive_number,
    std_pair,
)
from .shapes import SHAPES, FormationSchedule, ShapeSwitch, make_shape

PAPER_GARDEN = ((2.5, 2.5), (10.5, 2.5), (10.5, 12.0), (2.5, 12.0))
"""The garden of the paper scenario: the rectangle inside the corner the path
goes round (x in [2.5, 10.5] m, y in [2.5, 12] m), 0.5 m clear of every
robot's reference (R2 passes it at 0.5 m in the collateral shape, before
and after the corner)."""


RANDOM_GRAPH_DEPTH = 2
"""The most links from ``R_1`` of a follower in ``random``'s drawn graphs.

Errors grow down a chain of followers: a follower's desired pose (SBOC (4),
SSOC) is placed from its leaders' actual poses, so it moves with their
errors, and an SSOC point beyond both leaders with more than the nearer
one's. Two links is the default graph's depth (``R_3`` SSOC on ``R_1, R_2``)
and what the paper's three robots have; deeper draws (``max_depth=None``)
leave RH-LF errors of metres at 10-12 robots (docs/scenarios.md)."""


SBOC_REACH = 2.0
"""In spacings: how near (in every shape of the schedule) a follower must be
to another follower to take it as its one SBOC leader in ``random``'s
bounded draws. SBOC (4) places the desired point ``l_ij`` along the
leader's heading, so it moves by ``l_ij`` times the leader's heading error;
two spacings is the farthest ``R_2`` and ``R_3`` are apart in any shape."""


def random_leaders(
    rng: np.random.Generator,
    n: int,
    max_depth: int | None,
    shapes: Sequence[FloatArray] = (),
    spacing: float = 1.0,
) -> tuple[tuple[int, ...], ...]:
    """A random interaction graph of ``n`` robots, 0-based leaders per robot.

    ``R_2`` follows ``R_1`` by SBOC; every later robot, with even odds, one
    earlier robot by SBOC or two by SSOC, drawn uniformly among the earlier
    robots whose depth (links from ``R_1``: 0 for ``R_1``, one more than its
    deepest leader's for a follower) is below ``max_depth``; with
    ``max_depth`` set, an SBOC leader other than ``R_1`` must also be
    within ``SBOC_REACH`` spacings of the robot in each of ``shapes``
    (``(n, 2)`` offsets). ``max_depth=None``: any earlier robot. With
    ``n <= 3`` every earlier robot qualifies, and the draws are those of the
    unbounded graph.
    """
    leaders: list[tuple[int, ...]] = [(), (0,)]
    depth = [0, 1]
    reach = SBOC_REACH * spacing + 1e-9
    for j in range(2, n):
        shallow = [i for i in range(j) if max_depth is None or depth[i] < max_depth]
        if rng.random() < 0.5:
            near = [
                i
                for i in shallow
                if max_depth is None
                or i == 0
                or all(np.hypot(*(shape[i] - shape[j])) <= reach for shape in shapes)
            ]
            lead: tuple[int, ...] = (near[int(rng.integers(0, len(near)))],)
        else:
            pair = rng.choice(len(shallow), size=2, replace=False)
            lead = (shallow[int(pair[0])], shallow[int(pair[1])])
        leaders.append(lead)
        depth.append(1 + max(depth[i] for i in lead))
    return tuple(leaders)


# --------------------------------------------------------------------- builders


def paper(initial_poses: Any = None, obstacles: Any = (PAPER_GARDEN,)) -> Scenario:
    """The paper's task (section 4, Fig. 5): collateral, sequential, collateral.

    Written as the scenario file ``scenarios/files/paper.yaml``. Three
    robots start at ``(1, 1, 0)``, ``(0, 3, 1.5 pi)``, ``(1, 0, 0.5 pi)``.
    The leader's reference runs at 0.3 m/s: 9 m straight, a 90-degree left
    turn of radius 2 m, 9 m straight (about 70.5 s), its turn rate ramped
    linearly over 3 s centred on each end of the arc. R2 follows R1 by SBOC,
    R3 follows R1 and R2 by SSOC. Collateral (R2 ``(0, 1)``, R3 ``(0, -1)``),
    blended to sequential (R2 ``(-1, 0)``, R3 ``(-2, 0)``) over 10-24 s, and
    back to collateral over 44-60 s. The garden inside the corner
    (``PAPER_GARDEN``) is a static obstacle. The geometry of Fig. 5 is not
    in the paper's text: these numbers are our reconstruction.

    Args:
        initial_poses: ``(3, 3)`` start poses instead of the paper's.
        obstacles: Polygons (lists of ``(x, y)`` in m); default the garden.
    """
    return _shipped_with("paper", initial_poses, obstacles)


def fig1(initial_poses: Any = None, obstacles: Any = ()) -> Scenario:
    """The six robots of the paper's Fig. 1: SBOC and SSOC, triangle to column and back.

    Written as the scenario file ``scenarios/files/fig1.yaml`` (our
    reconstruction: the paper's text gives six robots, SBOC and SSOC
    followers and leaders that are one robot or two consecutive ones). R2,
    R4 and R6 follow R1, R2 and R3 by SBOC; R3 follows R1 and R2, R5
    follows R2 and R3 by SSOC. The leader drives 5 m, a left and a right
    90-degree arc of radius 5 m with 4 m between them, and 5 m, at 0.25 m/s
    (about 119 s); the formation blends from a triangle to a double column
    over 15-27 s and back over 75-87 s.

    Args:
        initial_poses: ``(6, 3)`` start poses instead of the file's.
        obstacles: Polygons (lists of ``(x, y)`` in m); default none.
    """
    return _shipped_with("fig1", initial_poses, obstacles)


@functools.cache
def _shipped(name: str) -> Scenario:
    """The scenario file ``name.yaml`` shipped with the package, read once."""
    return load_scenario(SCENARIO_FILES / f"{name}.yaml", check=False)


def _shipped_with(name: str, initial_poses: Any, obstacles: Any) -> Scenario:
    """The shipped file ``name.yaml`` with its start poses and obstacles replaced.

    Args:
        name: The file's stem in ``scenarios/files/``.
        initial_poses: Start poses instead of the file's, or None (the file's).
        obstacles: Polygons (lists of ``(x, y)`` in m) instead of the file's.
    """
    scenario = _shipped(name)
    poses = scenario.initial_poses
    if initial_poses is not None:
        poses = initial_poses_of(initial_poses)
    return dataclasses.replace(scenario, initial_poses=poses, obstacles=obstacles)


def _one_shape(
    dt: float,
    limits: InputLimits,
    name: str,
    path: LeaderPath,
    duration: float,
    n: int,
    shape: str,
    spacing: float,
    graph: GraphSpec,
    initial_poses: Any,
    initial_noise: Any,
    obstacles: Any,
) -> Scenario:
    """A scenario that keeps one shape the whole way (straight, circle, S-curve).

    Fitted to the limits (22) on ``dt`` (``formation_env.scenarios.fitting``): as
    built if it respects them, else stretched in space, then in time.
    """
    scenario = Scenario(
        name=name,
        path=path,
        schedule=FormationSchedule({shape: make_shape(shape, n, spacing)}, shape),
        graph=graph_of(graph, n),
        duration=duration,
        initial_poses=initial_poses_of(initial_poses),
        initial_noise=std_pair(initial_noise),
        obstacles=obstacles,
    )
    return fit_to_limits(scenario, dt, limits)


def straight(
    n_robots: int = 3,
    shape: str = "wedge",
    spacing: float = 1.0,
    speed: float = 0.3,
    duration: float = 60.0,
    graph: GraphSpec = None,
    initial_poses: Any = None,
    initial_noise: tuple[float, float] = (0.3, 0.3),
    obstacles: Any = (),
    *,
    dt: float = 0.1,
    limits: InputLimits = PAPER_LIMITS,
) -> Scenario:
    """One formation driving a straight line along +x from the origin.

    Args:
        n_robots: Robots in the formation, 2 to 12.
        shape: A shape family from ``formation_env.scenarios.shapes.SHAPES``.
        spacing: The shape's spacing in m.
        speed: Leader reference speed in m/s.
        duration: Episode length in s.
        graph: Leaders of R2..Rn, 1-based, or ``"star"`` (the default: R2
            SBOC on R1, R3 SSOC on R1 and R2, every later robot SBOC on
            R1) or ``"chain"`` (Rj SSOC on Rj-2 and Rj-1).
        initial_poses: ``(n, 3)`` start poses (default: the references).
        initial_noise: Start-pose noise stds (m, rad) drawn at each reset.
        obstacles: Static obstacles: polygons, lists of ``(x, y)`` in m.
        dt: The env's control period in s (the grid the fit is checked on).
        limits: The env's input limits (22) (those the fit must respect).
    """
    n = check_n_robots(n_robots)
    spacing = positive_number(spacing, "spacing", "m", high=MAX_COORDINATE)
    speed = positive_number(speed, "speed", "m/s", zero=True)
    duration = positive_number(duration, "duration", "s")
    path = LeaderPath(
        (0.0, 0.0, 0.0),
        PiecewiseLinear.constant(speed),
        PiecewiseLinear.constant(0.0),
    )
    return _one_shape(
        dt,
        limits,
        "straight",
        path,
        duration,
        n,
        shape,
        spacing,
        graph,
        initial_poses,
        initial_noise,
        obstacles,
    )


def circle(
    n_robots: int = 3,
    shape: str = "collateral",
    spacing: float = 1.0,
    radius: float = 3.0,
    speed: float = 0.3,
    laps: float = 1.0,
    graph: GraphSpec = None,
    initial_poses: Any = None,
    initial_noise: tuple[float, float] = (0.3, 0.3),
    obstacles: Any = (),
    *,
    dt: float = 0.1,
    limits: InputLimits = PAPER_LIMITS,
) -> Scenario:
    """A 5 s straight lead-in, then ``laps`` turns of a left circle.

    Args:
        n_robots: Robots in the formation, 2 to 12.
        shape: A shape family from ``formation_env.scenarios.shapes.SHAPES``.
        spacing: The shape's spacing in m.
        radius: Radius of the leader's circle in m.
        speed: Leader reference speed in m/s.
        laps: Number of turns round the circle.
        graph: Leaders of R2..Rn, 1-based, or ``"star"`` (the default: R2
            SBOC on R1, R3 SSOC on R1 and R2, every later robot SBOC on
            R1) or ``"chain"`` (Rj SSOC on Rj-2 and Rj-1).
        initial_poses: ``(n, 3)`` start poses (default: the references).
        initial_noise: Start-pose noise stds (m, rad) drawn at each reset.
        obstacles: Static obstacles: polygons, lists of ``(x, y)`` in m.
        dt: The env's control period in s (the grid the fit is checked on).
        limits: The env's input limits (22) (those the fit must respect).
    """
    n = check_n_robots(n_robots)
    spacing = positive_number(spacing, "spacing", "m", high=MAX_COORDINATE)
    speed = positive_number(speed, "speed", "m/s")
    radius = positive_number(radius, "radius", "m", high=MAX_COORDINATE)
    laps = positive_number(laps, "laps", "turns")
    omega = speed / radius
    lead_in = 5.0
    path = LeaderPath(
        (0.0, 0.0, 0.0),
        PiecewiseLinear.constant(speed),
        ramped_turn_rate([(0.0, 0.0), (lead_in, omega)], 3.0),
    )
    return _one_shape(
        dt,
        limits,
        "circle",
        path,
        lead_in + laps * 2.0 * np.pi / omega,
        n,
        shape,
        spacing,
        graph,
        initial_poses,
        initial_noise,
        obstacles,
    )


def s_curve(
    n_robots: int = 3,
    shape: str = "wedge",
    spacing: float = 1.0,
    radius: float = 4.0,
    speed: float = 0.3,
    graph: GraphSpec = None,
    initial_poses: Any = None,
    initial_noise: tuple[float, float] = (0.3, 0.3),
    obstacles: Any = (),
    *,
    dt: float = 0.1,
    limits: InputLimits = PAPER_LIMITS,
) -> Scenario:
    """An S: 5 s straight, a 90-degree left arc, a 90-degree right arc, 5 s straight.

    Args:
        n_robots: Robots in the formation, 2 to 12.
        shape: A shape family from ``formation_env.scenarios.shapes.SHAPES``.
        spacing: The shape's spacing in m.
        radius: Radius of both arcs in m.
        speed: Leader reference speed in m/s.
        graph: Leaders of R2..Rn, 1-based, or ``"star"`` (the default: R2
            SBOC on R1, R3 SSOC on R1 and R2, every later robot SBOC on
            R1) or ``"chain"`` (Rj SSOC on Rj-2 and Rj-1).
        initial_poses: ``(n, 3)`` start poses (default: the references).
        initial_noise: Start-pose noise stds (m, rad) drawn at each reset.
        obstacles: Static obstacles: polygons, lists of ``(x, y)`` in m.
        dt: The env's control period in s (the grid the fit is checked on).
        limits: The env's input limits (22) (those the fit must respect).
    """
    n = check_n_robots(n_robots)
    spacing = positive_number(spacing, "spacing", "m", high=MAX_COORDINATE)
    speed = positive_number(speed, "speed", "m/s")
    radius = positive_number(radius, "radius", "m", high=MAX_COORDINATE)
    omega = speed / radius
    arc = 0.5 * np.pi / omega
    t1, t2, t3 = 5.0, 5.0 + arc, 5.0 + 2 * arc
    path = LeaderPath(
        (0.0, 0.0, 0.0),
        PiecewiseLinear.constant(speed),
        ramped_turn_rate([(0.0, 0.0), (t1, omega), (t2, -omega), (t3, 0.0)], 3.0),
    )
    return _one_shape(
        dt,
        limits,
        "s_curve",
        path,
        t3 + 5.0,
        n,
        shape,
        spacing,
        graph,
        initial_poses,
        initial_noise,
        obstacles,
    )


def random(
    rng: np.random.Generator,
    n_robots: int = 3,
    duration: float = 40.0,
    speed_range: tuple[float, float] = (0.2, 0.35),
    max_curvature: float = 0.15,
    segment_range: tuple[float, float] = (6.0, 14.0),
    max_switches: int = 2,
    spacing_range: tuple[float, float] = (0.8, 1.4),
    graph: GraphSpec = None,
    max_depth: int | None = RANDOM_GRAPH_DEPTH,
    initial_noise: tuple[float, float] = (0.5, 0.5),
    max_tries: int = 100,
    obstacles: Any = (),
    noise_range: tuple[float, float] | None = None,
    actuator_noise_range: tuple[float, float] | None = None,
    delay_range: tuple[int, int] | None = None,
    limit_scale_range: tuple[float, float] | None = None,
    *,
    dt: float = 0.1,
    limits: InputLimits = PAPER_LIMITS,
) -> Scenario:
    """The training distribution: a random smooth path, shapes, switches, graph, start.

    The leader drives at a constant random speed through segments of random
    length and curvature (a third of them straight), joined by 3 s ramps.
    The formation starts in a random shape with a random spacing and
    switches up to ``max_switches`` times, each blended over 8-14 s. Unless
    ``graph`` is given, R2 uses SBOC on R1 and every later robot, at random,
    SBOC on one earlier robot or SSOC on two, drawn among the robots fewer
    than ``max_depth`` links from R1, an SBOC leader other than R1 within
    ``SBOC_REACH`` spacings (``random_leaders``): no follower is more than
    ``max_depth`` links from R1. Start poses are the references
    plus Gaussian noise. Draws come from ``rng`` only; a draw whose
    references break (22) is drawn again, up to ``max_tries`` times.

    Domain randomization (each off by default; drawn after the scenario
    and its start poses, so the same seed gives the same path and start
    with or without it, ``RealismRanges``): every episode
    draws its pose-measurement noise ``s ~ U(noise_range)`` (stds ``(s, s,
    s)`` in m, m, rad), its actuator noise ``a ~ U(actuator_noise_range)``
    (``(a, a)`` in m/s, rad/s), its measurement delay, an integer in
    ``delay_range`` (inclusive, steps), and a factor ``~ U(limit_scale_range)``
    per robot on its input limits (22). They replace the env's
    ``pose_noise``, ``actuator_noise``, ``delay`` (which must then be left
    at their defaults).

    Args:
        rng: The env's generator.
        n_robots: Robots in the formation, 2 to 12.
        duration: Episode length in s.
        speed_range: Leader speed range in m/s.
        max_curvature: Largest ``|curvature|`` of the leader's path in 1/m.
        segment_range: Range of segment durations in s.
        max_switches: Most shape switches in an episode.
        spacing_range: Range of the shapes' spacing in m.
        graph: Fixed leaders of R2..Rn, 1-based, instead of random ones
            (``"chain"``: the deepest graph; ``max_depth`` is then not used).
        max_depth: The most links from R1 of a drawn graph's follower, 2 or
            more; None: any (chains as deep as the formation).
        initial_noise: Start-pose noise stds (m, rad).
        max_tries: Draws before giving up.
        obstacles: Static obstacles: polygons, lists of ``(x, y)`` in m.
        noise_range: Range of the pose-measurement noise std, m (and rad).
        actuator_noise_range: Range of the actuator noise std, m/s (and rad/s).
        delay_range: Range of the measurement delay, steps (inclusive).
        limit_scale_range: Range of the per-robot factor on the limits (22).
        dt: The env's control period in s (the grid the draw is checked on).
        limits: The env's input limits (22) (those the draw must respect).
    """
    n = check_n_robots(n_robots)
    if max_depth is not None and not (
        isinstance(max_depth, (int, np.integer))
        and not isinstance(max_depth, bool)
        and max_depth >= 2
    ):
        raise ValueError(
            f"max_depth must be an integer >= 2 (links from R1) or None (any), "
            f"got {max_depth!r}"
        )
    duration = positive_number(duration, "duration", "s")
    max_curvature = positive_number(max_curvature, "max_curvature", "1/m", zero=True)
    for name, count in (("max_tries", max_tries), ("max_switches", max_switches)):
        if not (
            isinstance(count, (int, np.integer))
            and not isinstance(count, bool)
            and count >= (1 if name == "max_tries" else 0)
        ):
            bound = "a positive" if name == "max_tries" else "a non-negative"
            raise ValueError(f"{name} must be {bound} integer, got {count!r}")
    noise = check_range(noise_range, "noise_range", 0.0, units="m", high=MAX_NOISE_STD)
    actuator = check_range(
        actuator_noise_range,
        "actuator_noise_range",
        0.0,
        units="m/s",
        high=MAX_NOISE_STD,
    )
    delays = check_range(delay_range, "delay_range", 0.0, integer=True, units="steps")
    if delays is not None and delays[1] > MAX_DELAY:
        raise ValueError(f"delay_range must be within 0..{MAX_DELAY}, got {delays}")
    scales = check_range(limit_scale_range, "limit_scale_range", 1e-3)
    polygons = as_polygons(obstacles, "random: obstacles")
    ranges = (
        None
        if noise is None and actuator is None and delays is None and scales is None
        else RealismRanges(noise, actuator, delays, scales)
    )
    for name, bounds in (
        ("speed_range", speed_range),
        ("segment_range", segment_range),
        ("spacing_range", spacing_range),
    ):
        check_range(bounds, name, 1e-9, optional=False)
    names = sorted(SHAPES)
    last_error: Exception | None = None
    for _ in range(max_tries):
        speed = float(rng.uniform(*speed_range))
        segments: list[tuple[float, float]] = [(0.0, 0.0)]
        t = float(rng.uniform(*segment_range)) * 0.5
        while t < duration:
            kappa = (
                0.0
                if rng.random() < 1 / 3
                else float(rng.uniform(-1, 1)) * max_curvature
            )
            segments.append((t, speed * kappa))
            t += float(rng.uniform(*segment_range))
        path = LeaderPath(
            (0.0, 0.0, float(rng.uniform(-np.pi, np.pi))),
            PiecewiseLinear.constant(speed),
            ramped_turn_rate(segments, 3.0),
        )
        spacing = float(rng.uniform(*spacing_range))
        order = [names[i] for i in rng.permutation(len(names))]
        n_switch = int(rng.integers(0, max_switches + 1))
        switches = []
        start = float(rng.uniform(2.0, 8.0))
        for m in range(n_switch):
            width = float(rng.uniform(8.0, 14.0))
            if start + width > duration:
                break
            switches.append(ShapeSwitch(start, start + width, order[m + 1]))
            start += width + float(rng.uniform(2.0, 10.0))
        schedule = FormationSchedule(
            {name: make_shape(name, n, spacing) for name in order[: len(switches) + 1]},
            order[0],
            tuple(switches),
        )
        if graph is None:
            interaction = InteractionGraph(
                random_leaders(
                    rng, n, max_depth, list(schedule.shapes.values()), spacing
                )
            )
        else:
            interaction = graph_of(graph, n)
        scenario = Scenario(
            name="random",
            path=path,
            schedule=schedule,
            graph=interaction,
            duration=duration,
            initial_noise=std_pair(initial_noise),
            obstacles=polygons,
            realism_ranges=ranges,
        )
        try:
            scenario.reference(dt, limits)
        except ValueError as error:
            last_error = error
            continue
        return scenario
    raise ValueError(
        f"random: no draw in {max_tries} tries respected the limits (22); "
        f"lower max_curvature or speed_range. Last: {last_error}"
    )


@functools.cache
def _builder_options(builder: Callable[..., Scenario]) -> tuple[tuple[str, Any], ...]:
    """A builder's keyword options and defaults (its signature, read once)."""
    params = inspect.signature(builder).parameters
    return tuple((k, p.default) for k, p in params.items() if k not in _CONTEXT)


_CONTEXT = ("rng", "dt", "limits")
"""Builder arguments that come from the env, not from the scenario's options."""


@dataclass(frozen=True)
class ScenarioSpec:
    """A registered scenario: its builder and whether it draws from the env's RNG."""

    name: str
    builder: Callable[..., Scenario]
    randomized: bool = False

    @property
    def options(self) -> dict[str, Any]:
        """Option names and defaults."""
        return dict(_builder_options(self.builder))

    @property
    def description(self) -> str:
        """First line of the builder's docstring."""
        return (inspect.getdoc(self.builder) or "").splitlines()[0]

    def build(
        self,
        rng: np.random.Generator,
        options: Mapping[str, Any],
        dt: float = 0.1,
        limits: InputLimits = PAPER_LIMITS,
    ) -> Scenario:
        """Build the scenario; unknown options are refused with the valid ones.

        A randomized builder draws from ``rng`` and checks its draws against
        the env's control period ``dt`` and input limits (22) ``limits``
        (drawing again where they break them); a fixed scenario is checked
        when its reference is built.
        """
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            raise ValueError(
                f"scenario {self.name!r} has no option(s) {unknown}; its options are "
                f"{sorted(self.options)}"
            )
        if self.randomized:
            return self.builder(rng, **options, dt=dt, limits=limits)
        if self.fitted:
            return self.builder(**options, dt=dt, limits=limits)
        return self.builder(**options)

    @property
    def fitted(self) -> bool:
        """Whether the builder fits its scenario to the env's ``dt`` and limits."""
        return "dt" in inspect.signature(self.builder).parameters


SCENARIOS: Mapping[str, ScenarioSpec] = {
    spec.name: spec
    for spec in (
        ScenarioSpec("paper", paper),
        ScenarioSpec("fig1", fig1),
        ScenarioSpec("straight", straight),
        ScenarioSpec("circle", circle),
        ScenarioSpec("s_curve", s_curve),
        ScenarioSpec("random", random, randomized=True),
    )
}
"""The registered scenarios by name."""


def list_scenarios() -> list[str]:
    """Names of the registered scenarios."""
    return list(SCENARIOS)


def scenario_options(name: str) -> dict[str, Any]:
    """The options of scenario ``name`` with their defaults."""
    return dict(get_scenario(name).options)


def get_scenario(name: str | Path) -> ScenarioSpec:
    """The spec of scenario ``name`` (or of a scenario file), or an error.

    A name that is not registered but ends in ``.yaml`` / ``.yml``, or is
    an existing file, is a scenario file (``load_scenario``).
    """
    if isinstance(name, str) and name in SCENARIOS:
        return SCENARIOS[name]
    if is_scenario_file(name):
        return _file_spec(Path(name))
    raise ValueError(
        f"unknown scenario {name!r}; the scenarios are {list(SCENARIOS)}, or a "
        "path to a scenario file (.yaml)"
    )


def is_scenario_file(name: str | Path) -> bool:
    """Whether ``name`` names a scenario file rather than a registered scenario."""
    if isinstance(name, str) and name in SCENARIOS:
        return False
    path = Path(name)
    return path.suffix in (".yaml", ".yml") or path.is_file()


def _file_spec(path: Path) -> ScenarioSpec:
    """The spec of a scenario file: no options, read and checked at every build."""

    def build(*, dt: float = 0.1, limits: InputLimits = PAPER_LIMITS) -> Scenario:
        return load_scenario(path, dt, limits)

    build.__doc__ = f"The scenario of the file {path}."
    return ScenarioSpec(str(path), build)
