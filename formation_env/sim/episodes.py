"""Where episodes come from: a scenario, its reference table, a start, the draws.

``EpisodeSource`` is one scenario with its options, on one control period
and input limits. ``draw(rng)`` gives the next ``Episode`` in the order of
draws of every env's reset: a randomized scenario is built from ``rng``
(its draws checked against the env's ``dt`` and limits (22)), then the
start poses are drawn, then (domain randomization) the episode's realism
values. A fixed scenario is built, and its reference checked against (22),
once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from ..config import MAX_EPISODE_STEPS
from ..model.unicycle import FloatArray, InputLimits
from ..scenarios.builtin import get_scenario
from ..scenarios.reference import ReferenceTable
from ..scenarios.scenario import Scenario
from .realism import RealismDraw


class Episode(NamedTuple):
    """One episode's static scenario and what was drawn for it."""

    scenario: Scenario
    table: ReferenceTable  # the reference on the env's time grid, checked (22)
    poses: FloatArray  # (n, 3) start poses
    realism: RealismDraw | None  # this episode's realism draws, if any


def _check_duration(scenario: str, duration: Any, dt: float) -> None:
    """Refuse a ``duration`` option of more than ``MAX_EPISODE_STEPS`` steps.

    Checked before any draw, so that a builder that retries its draws does not
    build (and refuse) a huge path a hundred times; ``Scenario.reference``
    checks every episode's length again before it allocates the table.
    """
    if not isinstance(duration, (int, float)) or isinstance(duration, bool):
        return  # the builder checks what it is
    if not (math.isfinite(duration) and dt > 0):
        return
    steps = math.ceil(duration / dt - 1e-9)
    if steps > MAX_EPISODE_STEPS:
        raise ValueError(
            f"scenario {scenario!r}: duration {duration:g} s at dt={dt:g} s is "
            f"{steps:,} control steps; the limit is {MAX_EPISODE_STEPS:,}: raise "
            "dt or shorten the duration"
        )


class EpisodeSource:
    """The episodes of one scenario with its options.

    Args:
        scenario: A name from ``formation_env.SCENARIOS``.
        options: The scenario's options.
        dt: Control period in s.
        limits: Input limits (22).
    """

    def __init__(
        self,
        scenario: str,
        options: Mapping[str, Any],
        dt: float,
        limits: InputLimits,
    ) -> None:
        self.spec = get_scenario(scenario)
        unknown = sorted(set(options) - set(self.spec.options))
        if unknown:
            raise ValueError(
                f"unknown option(s) {unknown} for scenario {scenario!r}; the "
                f"scenario's options are {sorted(self.spec.options)}"
            )
        self.name = scenario
        self.options = dict(options)
        self.dt = float(dt)
        _check_duration(scenario, self.options.get("duration"), self.dt)
        self.limits = limits
        # Build once: checks the options and, for fixed scenarios, the limits (22).
        self.first = self._build(np.random.default_rng(0))
        ranges = self.first.realism_ranges
        # The longest measurement delay an episode can draw (steps).
        self.max_delay = 0 if ranges is None else ranges.max_delay
        self.fixed: tuple[Scenario, ReferenceTable] | None = None
        if not self.spec.randomized:
            self.fixed = (self.first, self.first.reference(self.dt, self.limits))

    @property
    def randomized(self) -> bool:
        """Whether every episode draws a new scenario."""
        return self.fixed is None

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return self.first.n_robots

    def scenario(self, rng: np.random.Generator) -> tuple[Scenario, ReferenceTable]:
        """The episode's scenario and reference table (drawn if randomized)."""
        if self.fixed is not None:
            return self.fixed
        scenario = self._build(rng)
        return scenario, scenario.reference(self.dt, self.limits)

    def draw(self, rng: np.random.Generator) -> Episode:
        """The next episode, drawn from ``rng``."""
        scenario, table = self.scenario(rng)
        poses = scenario.start_poses(table, rng)
        ranges = scenario.realism_ranges
        drawn = None if ranges is None else ranges.draw(rng, scenario.n_robots)
        return Episode(scenario, table, poses, drawn)

    def _build(self, rng: np.random.Generator) -> Scenario:
        return self.spec.build(rng, self.options, self.dt, self.limits)
