"""Scenario files: a formation task written in YAML, read into a ``Scenario``.

``load_scenario(FILE)`` reads the file by ``formation_env.storage.reading``'s rules
(a regular file of at most 1 MiB; ``yaml.safe_load``'s rules, no tags, no
code; no aliases or anchors, no key twice, bounded nesting and integers),
checks every field and builds the
scenario only when all of them are right, so a bad file builds nothing. An
error names the file, the YAML line, the field and what is allowed. The
reference is then checked against the input limits (22) as for the built-in
scenarios. The schema is in ``docs/scenarios.md`` ("Scenario files"); the files that
ship with the package are in ``formation_env/scenarios/files/``.

Angles in a file are in degrees (headings, arc angles, the heading noise);
lengths in m, times in s, speeds in m/s.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..model.unicycle import PAPER_LIMITS, FloatArray, InputLimits, wrap_angle
from ..sim.obstacles import as_polygons
from ..sim.realism import MAX_DELAY, MAX_NOISE_STD
from ..storage.reading import (
    InputFileError,
    parse_yaml,
    read_text,
    shorten,
    strict_loader,
)
from .fitting import fit_to_limits
from .path import LeaderPath, PiecewiseLinear, ramped_turn_rate
from .reference import InteractionGraph
from .scenario import (
    MAX_COORDINATE,
    NAMED_GRAPHS,
    RealismRanges,
    Scenario,
    check_start_distance,
    graph_of,
)
from .shapes import SHAPES, FormationSchedule, ShapeSwitch, make_shape

SCENARIO_FILES = Path(__file__).with_name("files")
"""The scenario files shipped with the package."""

MAX_NAME_LENGTH = 80
"""The longest scenario or shape name, characters (names go in titles and legends)."""

_TINY = 1e-9
"""Turns (rad) and lengths (m) of a waypoint leg below this are dropped."""


class ScenarioFileError(ValueError):
    """A scenario file that cannot be read or is not a valid scenario."""


class _Map(dict[Any, Any]):
    """A YAML mapping with the line of each key's value (1-based)."""

    line = 0
    lines: dict[Any, int]


class _Seq(list[Any]):
    """A YAML sequence with the line of each item (1-based)."""

    line = 0
    lines: list[int]


@functools.cache
def _line_loader() -> type:
    """The strict YAML loader (``formation_env.storage.reading``), keeping lines."""

    class Loader(strict_loader()):  # type: ignore[misc]
        def finish_mapping(
            self, node: Any, mapping: dict[str, Any], lines: dict[str, int]
        ) -> _Map:
            out = _Map(mapping)
            out.line, out.lines = node.start_mark.line + 1, lines
            return out

        def finish_sequence(self, node: Any, items: list[Any]) -> _Seq:
            out = _Seq(items)
            out.line = node.start_mark.line + 1
            out.lines = [item.start_mark.line + 1 for item in node.value]
            return out

    return Loader


class _Field:
    """A value of the file with its dotted name and line, for errors."""

    def __init__(self, file: str, name: str, value: Any, line: int) -> None:
        self.file, self.name, self.value, self.line = file, name, value, line

    def error(self, what: str) -> ScenarioFileError:
        """An error naming the file, the line and the field."""
        return ScenarioFileError(
            f"{self.file}, line {self.line}: {self.name}: {what}; got "
            f"{shorten(self.value)}"
        )

    def child(self, key: Any, value: Any, line: int) -> _Field:
        sep = f"[{key}]" if isinstance(key, int) else f".{key}"
        name = f"{self.name}{sep}" if self.name else str(key)
        return _Field(self.file, name, value, line)

    # -- containers

    def mapping(
        self, required: tuple[str, ...] = (), optional: tuple[str, ...] = ()
    ) -> dict[str, _Field]:
        """The fields of a mapping with these keys (unknown or missing: error)."""
        keys = ", ".join(dict.fromkeys(required + optional))
        if not isinstance(self.value, dict):
            raise self.error(f"must be a mapping with the keys {keys}")
        lines = getattr(self.value, "lines", {})
        unknown = sorted(set(self.value) - set(required) - set(optional))
        if unknown:
            raise _Field(
                self.file, self.name, unknown, lines.get(unknown[0], self.line)
            ).error(
                f"unknown key(s); allowed: {keys} "
                f"(required: {', '.join(required) or 'none'})"
            )
        missing = [k for k in required if k not in self.value]
        if missing:
            raise self.error(f"missing the key(s) {', '.join(missing)}")
        return {
            k: self.child(k, v, lines.get(k, self.line)) for k, v in self.value.items()
        }

    def items(self, least: int = 0, exactly: int | None = None) -> list[_Field]:
        """The items of a list (at least ``least``, or exactly ``exactly``)."""
        ok = isinstance(self.value, list)
        if ok and exactly is not None:
            ok = len(self.value) == exactly
        if not ok or len(self.value) < least:
            count = f"exactly {exactly}" if exactly is not None else f"{least} or more"
            raise self.error(f"must be a list of {count} items")
        lines = getattr(self.value, "lines", [self.line] * len(self.value))
        return [self.child(k, v, lines[k]) for k, v in enumerate(self.value)]

    # -- scalars

    def number(
        self,
        low: float = -math.inf,
        units: str = "",
        strict: bool = False,
        high: float = math.inf,
    ) -> float:
        """A finite number ``>= low`` (``> low`` with ``strict``) and ``<= high``."""
        value = self.value
        ok = (
            isinstance(value, (int, float))
            and not isinstance(value, bool)
            and math.isfinite(value)
            and (value > low if strict else value >= low)
            and value <= high
        )
        if not ok:
            bound = "" if low == -math.inf else f" {'>' if strict else '>='} {low:g}"
            if high != math.inf:
                bound += f"{' and' if bound else ''} <= {high:g}"
            raise self.error(
                f"must be a finite number{bound}{' ' + units if units else ''}"
            )
        return float(value)

    def integer(self, low: int, high: int) -> int:
        """An integer in ``low..high``."""
        value = self.value
        if (
            isinstance(value, bool)
            or not isinstance(value, int)
            or not (low <= value <= high)
        ):
            raise self.error(f"must be an integer from {low} to {high}")
        return int(value)

    def word(self, allowed: list[str]) -> str:
        """One of the ``allowed`` strings."""
        if not isinstance(self.value, str) or self.value not in allowed:
            raise self.error(f"must be one of {allowed}")
        return self.value

    def text(self) -> str:
        """A name: a non-empty line of at most ``MAX_NAME_LENGTH`` characters."""
        value = self.value
        if (
            not isinstance(value, str)
            or not value.strip()
            or len(value) > MAX_NAME_LENGTH
            or not value.isprintable()
        ):
            raise self.error(
                f"must be a non-empty line of at most {MAX_NAME_LENGTH} printable "
                "characters"
            )
        return value

    def flag(self) -> bool:
        """``true`` or ``false``."""
        if not isinstance(self.value, bool):
            raise self.error("must be true or false")
        return self.value

    def point(self, size: int, units: str) -> list[float]:
        """A list of ``size`` numbers within ``MAX_COORDINATE`` of 0."""
        return [
            f.number(-MAX_COORDINATE, units, high=MAX_COORDINATE)
            for f in self.items(exactly=size)
        ]

    def checked(self, build: Callable[[Any], Any]) -> Any:
        """``build(value)``, its ``ValueError`` reported at this field."""
        try:
            return build(self.value)
        except ScenarioFileError:
            raise
        except ValueError as error:
            raise self.error(str(error)) from None


# ------------------------------------------------------------------- the path


def _leader_path(field: _Field) -> tuple[LeaderPath, float]:
    """The leader's path of ``path:`` and the time it ends."""
    keys = field.mapping(("speed", "segments"), ("start", "ramp"))
    speed = keys["speed"].number(0.0, "m/s", strict=True)
    ramp = keys["ramp"].number(0.0, "s", strict=True) if "ramp" in keys else 3.0
    start = keys["start"].point(3, "(m, m, deg)") if "start" in keys else [0.0] * 3
    heading = float(np.deg2rad(start[2]))
    pose = np.array([start[0], start[1], heading])
    # Each piece: (its field, turn rate, duration), of constant turn rate.
    pieces: list[tuple[_Field, float, float]] = []
    for item in keys["segments"].items(least=1):
        kind = item.mapping(optional=("straight", "arc", "waypoints"))
        if len(kind) != 1:
            raise item.error("must have exactly one key: straight, arc or waypoints")
        ((name, spec),) = kind.items()
        if name == "straight":
            pieces.append((spec, 0.0, _straight_time(spec, speed)))
            pose = _advance(pose, speed, 0.0, pieces[-1][2])
        elif name == "arc":
            arc = spec.mapping(("radius", "angle"))
            radius = arc["radius"].number(0.0, "m", strict=True)
            angle = arc["angle"].number(units="deg")
            if angle == 0:
                raise arc["angle"].error("must not be 0 (deg; + left, - right)")
            rate = speed / radius
            duration = abs(float(np.deg2rad(angle))) / rate
            pieces.append((spec, math.copysign(rate, angle), duration))
            pose = _advance(pose, speed, pieces[-1][1], duration)
        else:
            for piece in _waypoint_pieces(spec, pose, speed):
                pieces.append(piece)
                pose = _advance(pose, speed, piece[1], piece[2])
    segments: list[tuple[float, float]] = []
    opened: list[_Field] = []  # the field of the piece that opens each segment
    t = 0.0
    for spec, rate, duration in pieces:
        if not segments or rate != segments[-1][1]:
            if segments and t - segments[-1][0] <= ramp:
                raise _short(opened[-1], t - segments[-1][0], ramp, last=False)
            segments.append((t, rate))
            opened.append(spec)
        t = t + duration
    if len(segments) > 1 and t - segments[-1][0] <= 0.5 * ramp:
        raise _short(opened[-1], t - segments[-1][0], ramp, last=True)
    path = LeaderPath(
        (float(start[0]), float(start[1]), heading),
        PiecewiseLinear.constant(speed),
        ramped_turn_rate(segments, ramp),
    )
    return path, t


def _short(
    spec: _Field, duration: float, ramp: float, *, last: bool
) -> ScenarioFileError:
    """The error of a piece of constant turn rate too short for the ramps.

    A piece between two others must outlast ``ramp`` (half of each ramp
    falls in it); the last piece, half of the ramp into it.
    """
    need = (
        f"half of path.ramp ({0.5 * ramp:g} s of the {ramp:g} s ramp into the "
        "last piece)"
        if last
        else f"path.ramp ({ramp:g} s: half of the ramp into it and half of "
        "the ramp out)"
    )
    return spec.error(
        f"its constant turn rate lasts {duration:.3f} s, not longer than {need}: "
        "lengthen it (a waypoint further off, a larger radius) or shorten "
        "path.ramp"
    )


def _straight_time(spec: _Field, speed: float) -> float:
    """The duration of ``straight: {length: m}`` or ``{duration: s}``."""
    keys = spec.mapping(optional=("length", "duration"))
    if len(keys) != 1:
        raise spec.error("must have exactly one key: length (m) or duration (s)")
    if "length" in keys:
        return keys["length"].number(0.0, "m", strict=True) / speed
    return keys["duration"].number(0.0, "s", strict=True)


def _advance(
    pose: FloatArray, speed: float, rate: float, duration: float
) -> FloatArray:
    """The nominal pose after ``duration`` s at ``speed`` and turn rate ``rate``."""
    x, y, theta = pose
    turn = rate * duration
    if abs(turn) < 1e-12:
        chord = speed * duration
        return np.array(
            [x + chord * math.cos(theta), y + chord * math.sin(theta), theta]
        )
    radius = speed / rate
    return np.array(
        [
            x + radius * (math.sin(theta + turn) - math.sin(theta)),
            y - radius * (math.cos(theta + turn) - math.cos(theta)),
            theta + turn,
        ]
    )


def _waypoint_pieces(
    spec: _Field, pose: FloatArray, speed: float
) -> list[tuple[_Field, float, float]]:
    """``waypoints: {points, radius}``: per point, turn towards it, drive to it.

    From the current pose the leader turns on a circle of ``radius``
    towards the point (left if the point is on its left), leaves the circle
    on the tangent through the point and drives straight to it.
    """
    keys = spec.mapping(("points", "radius"))
    radius = keys["radius"].number(0.0, "m", strict=True)
    rate = speed / radius
    pieces: list[tuple[_Field, float, float]] = []
    x, y, theta = (float(v) for v in pose)
    for point in keys["points"].items(least=1):
        qx, qy = point.point(2, "m")
        dx, dy = qx - x, qy - y
        cross = math.cos(theta) * dy - math.sin(theta) * dx
        side = 1.0 if cross >= 0 else -1.0
        cx, cy = (
            x - side * radius * math.sin(theta),
            y + side * radius * math.cos(theta),
        )
        dist = math.hypot(qx - cx, qy - cy)
        if dist <= radius * (1 + 1e-9):
            raise point.error(
                f"is within the turning circle of radius {radius:g} m from the "
                "previous point: move it further or lower waypoints.radius"
            )
        towards = math.atan2(qy - cy, qx - cx)
        tangent = towards - side * math.acos(radius / dist)
        heading = tangent + side * 0.5 * math.pi
        turn = (side * (heading - theta)) % (2 * math.pi)
        if turn > 2 * math.pi - _TINY:
            turn = 0.0
        if turn > _TINY:
            pieces.append((point, side * rate, turn / rate))
        leg = math.sqrt(dist**2 - radius**2)
        if leg > _TINY:
            pieces.append((point, 0.0, leg / speed))
        x, y, theta = qx, qy, theta + side * turn
    return pieces


# ---------------------------------------------------------- shapes and graph


def _schedule(shapes: _Field, formation: _Field | None, n: int) -> FormationSchedule:
    """The shapes of ``shapes:`` on the schedule of ``formation:``."""
    if not isinstance(shapes.value, dict) or not shapes.value:
        raise shapes.error("must map at least one shape name to its offsets")
    table: dict[str, FloatArray] = {}
    for name, spec in shapes.mapping(optional=tuple(shapes.value)).items():
        _Field(shapes.file, f"{spec.name} (a shape name)", name, spec.line).text()
        keys = spec.mapping(optional=("family", "spacing", "offsets"))
        if ("family" in keys) == ("offsets" in keys):
            raise spec.error("needs exactly one of family or offsets")
        if "offsets" in keys:
            if "spacing" in keys:
                raise keys["spacing"].error("goes with family, not with offsets")
            rows = [f.point(2, "m (ahead, left)") for f in keys["offsets"].items()]
            if len(rows) != n - 1:
                raise keys["offsets"].error(
                    f"must list the (ahead, left) offsets of R2..R{n}: {n - 1} rows"
                )
            table[name] = np.vstack(([0.0, 0.0], rows))
        else:
            family = keys["family"].word(sorted(SHAPES))
            spacing = (
                keys["spacing"].number(0.0, "m", strict=True, high=MAX_COORDINATE)
                if "spacing" in keys
                else 1.0
            )
            table[name] = make_shape(family, n, spacing)
    names = sorted(table)
    if formation is None:
        if len(table) > 1:
            raise shapes.error("has several shapes: say which is first in formation")
        return FormationSchedule(table, names[0])
    keys = formation.mapping(("initial",), ("switches",))
    initial = keys["initial"].word(names)
    switches: list[ShapeSwitch] = []
    last = -math.inf
    for item in keys["switches"].items() if "switches" in keys else []:
        switch = item.mapping(("start", "end", "shape"))
        start = switch["start"].number(0.0, "s")
        end = switch["end"].number(start, "s", strict=True)
        if start < last:
            raise switch["start"].error(
                f"must not be before the previous switch's end ({last:g} s)"
            )
        switches.append(ShapeSwitch(start, end, switch["shape"].word(names)))
        last = end
    return FormationSchedule(table, initial, tuple(switches))


def _graph(field: _Field | None, n: int) -> InteractionGraph:
    """``graph:``: ``star`` (the default), ``chain`` or the leaders of R2..Rn from 1."""
    if field is None:
        return InteractionGraph.star(n)
    if isinstance(field.value, str) and field.value not in NAMED_GRAPHS:
        raise field.error("must be star, chain or a list of the leaders of R2..Rn")
    return field.checked(lambda value: graph_of(value, n))


def _realism(field: _Field) -> RealismRanges | None:
    """``realism:``: fixed values or ``[lo, hi]`` ranges drawn every episode."""
    keys = field.mapping(
        optional=("pose_noise", "actuator_noise", "delay", "limit_scale")
    )
    units = {"pose_noise": "m", "actuator_noise": "m/s", "delay": "steps"}
    ranges: dict[str, tuple[float, float]] = {}
    for name, spec in keys.items():
        low = 1e-3 if name == "limit_scale" else 0.0
        high = MAX_NOISE_STD if name.endswith("noise") else math.inf
        unit = units.get(name, "")
        if isinstance(spec.value, list):
            lo, hi = (f.number(low, unit, high=high) for f in spec.items(exactly=2))
            if hi < lo:
                raise spec.error("must be [lo, hi] with lo <= hi")
        else:
            lo = hi = spec.number(low, unit, high=high)
        if name == "delay" and not (
            lo.is_integer() and hi.is_integer() and hi <= MAX_DELAY
        ):
            raise spec.error(f"must be integers from 0 to {MAX_DELAY} (steps)")
        ranges[name] = (lo, hi)
    if not ranges:
        return None
    return RealismRanges(
        noise=ranges.get("pose_noise"),
        actuator_noise=ranges.get("actuator_noise"),
        delay=ranges.get("delay"),
        limit_scale=ranges.get("limit_scale"),
    )


def _start(
    field: _Field | None, n: int
) -> tuple[FloatArray | None, tuple[float, float]]:
    """``start:``: the start poses (heading in deg) and the noise stds (m, deg)."""
    if field is None:
        return None, (0.0, 0.0)
    keys = field.mapping(optional=("poses", "noise"))
    poses = None
    if "poses" in keys:
        rows = [f.point(3, "(m, m, deg)") for f in keys["poses"].items()]
        if len(rows) != n:
            raise keys["poses"].error(f"must list the {n} robots' (x, y, heading deg)")
        poses = np.array(rows, dtype=np.float64)
        poses[:, 2] = wrap_angle(np.deg2rad(poses[:, 2]))
        keys["poses"].checked(lambda _: check_start_distance(poses, "they"))
    noise = (0.0, 0.0)
    if "noise" in keys:
        pos, heading = (
            f.number(0.0, u, high=MAX_NOISE_STD)
            for f, u in zip(keys["noise"].items(exactly=2), ("m", "deg"), strict=True)
        )
        noise = (pos, float(np.deg2rad(heading)))
    return poses, noise


# ------------------------------------------------------------------- the file

TOP_KEYS = (
    "name",
    "robots",
    "path",
    "shapes",
    "formation",
    "graph",
    "duration",
    "start",
    "obstacles",
    "realism",
    "fit_to_limits",
)
"""The keys of a scenario file (``robots``, ``path`` and ``shapes`` required)."""


def read_scenario_file(path: str | Path) -> tuple[Any, str]:
    """The parsed YAML of a scenario file, and its name for errors.

    Read by ``formation_env.storage.reading``'s rules: a regular file of at most
    1 MiB, no aliases or anchors, no key twice, bounded nesting and integers.
    """
    name = str(Path(path))
    try:
        text = read_text(path, "scenario file")
        return parse_yaml(text, name, _line_loader()), name
    except InputFileError as error:
        raise ScenarioFileError(str(error)) from None


def load_scenario(
    path: str | Path,
    dt: float = 0.1,
    limits: InputLimits = PAPER_LIMITS,
    check: bool = True,
) -> Scenario:
    """The scenario of a YAML file, checked field by field and against (22).

    Args:
        path: The file.
        dt: The control period the reference is checked on, s.
        limits: The input limits (22) the reference must respect.
        check: Check the reference against (22) (with ``fit_to_limits:
            true`` in the file, fit it instead).

    Raises:
        ScenarioFileError: the file, the line and the field that is wrong.
        LimitViolation: the references break (22).
    """
    data, name = read_scenario_file(path)
    top = _Field(name, "", data, getattr(data, "line", 1))
    if data is None:
        raise top.error("the file is empty: a scenario needs robots, path and shapes")
    keys = top.mapping(("robots", "path", "shapes"), TOP_KEYS)
    n = keys["robots"].integer(2, 12)
    leader, end = _leader_path(keys["path"])
    schedule = _schedule(keys["shapes"], keys.get("formation"), n)
    graph = _graph(keys.get("graph"), n)
    duration = (
        keys["duration"].number(0.0, "s", strict=True) if "duration" in keys else end
    )
    poses, noise = _start(keys.get("start"), n)
    obstacles = (
        keys["obstacles"].checked(lambda v: as_polygons(v, "obstacles"))
        if "obstacles" in keys
        else ()
    )
    realism = _realism(keys["realism"]) if "realism" in keys else None
    fit = keys["fit_to_limits"].flag() if "fit_to_limits" in keys else False
    title = keys["name"].text() if "name" in keys else Path(path).stem
    scenario = Scenario(
        name=title,
        path=leader,
        schedule=schedule,
        graph=graph,
        duration=duration,
        initial_poses=poses,
        initial_noise=noise,
        obstacles=obstacles,
        realism_ranges=realism,
    )
    if fit:
        return fit_to_limits(scenario, dt, limits)
    if check:
        scenario.reference(dt, limits)
    return scenario
