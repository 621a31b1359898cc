"""Render: ``rgb_array`` frames/s (numpy, ``formation_env.raster``) against the step.

``FormationEnv("paper", render_mode="rgb_array")``: its steps/s (random
actions, resets included, the path history kept for the frames), and its
``render()`` frames/s half-way through the episode (350 steps of path) and
at its end (704), with the frame time over the step time per repeat; the
same state drawn by the matplotlib figure of the ``human`` window on the
Agg canvas (``formation_env.render.FormationRenderer``, the ``render``
extra) as the peer, with its frame time over ours.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .measuring import (
    NotMeasured,
    Result,
    Run,
    Setup,
    line,
    package,
    paired_ratio,
    say,
)
from .single import parallel_env_loop

SECTION = "render"
HISTORY = (350, 704)
"""Steps of ``paper`` behind the frames measured (its episode has 705)."""


def episode_at(steps: int) -> Any:
    """``paper`` in ``rgb_array`` mode after ``steps`` steps of RH-LF feedback."""
    formation_env = package()
    from formation_env.baselines import RHLFPolicy

    env = formation_env.parallel_env("paper", render_mode="rgb_array")
    policy = RHLFPolicy()
    observations, _ = env.reset(seed=0)
    for _ in range(steps):
        observations, *_ = env.step(policy(observations))
    return env


def step_setup() -> tuple[Callable[[int], Any], float]:
    """The env's steps in ``rgb_array`` mode (no frame drawn)."""
    env = package().parallel_env("paper", render_mode="rgb_array")
    return parallel_env_loop(env, env.limits.low, env.limits.high), 1.0


def frame_setup(steps: int) -> Setup:
    """``env.render()`` after ``steps`` steps (numpy's frame)."""

    def setup() -> tuple[Callable[[int], Any], float]:
        env = episode_at(steps)
        return (lambda _: env.render()), 1.0

    return setup


def matplotlib_setup(steps: int) -> Setup:
    """The same state drawn by the matplotlib figure, to an array (the peer)."""

    def setup() -> tuple[Callable[[int], Any], float]:
        import numpy as np

        try:
            from formation_env.render import FormationRenderer

            renderer = FormationRenderer("rgb_array", 10)
        except ImportError as error:
            raise NotMeasured(f"matplotlib: {error}") from error
        env = episode_at(steps)
        sim = env.sim
        history = np.asarray(env._history)
        desired, reference = sim.tracking.desired[0], sim.row("pose")[0]
        scenario = env.scenario

        def draw(_: int) -> Any:
            return renderer.draw(
                history, desired, reference, 1.0, scenario.name, scenario.obstacles
            )

        return draw, 1.0

    return setup


def run(state: Run) -> None:
    """Measure and print the section; records ``render_step``, ``frame{T}``."""
    say("\nRender (FormationEnv 'paper', render_mode='rgb_array', 480x480 frames)")
    setups: list[tuple[str, Setup]] = [("render_step", step_setup)]
    for steps in HISTORY:
        setups.append((f"frame{steps}", frame_setup(steps)))
    setups.append(("matplotlib350", matplotlib_setup(HISTORY[0])))
    out = state.measure(setups)
    step = state.record("render_step", "the env's steps", out["render_step"])
    line("env steps (no frame)", step, "steps/s")
    for steps in HISTORY:
        frames = state.record(f"frame{steps}", "numpy frames", out[f"frame{steps}"])
        ratio = paired_ratio(step, frames)
        extra = (
            ""
            if isinstance(ratio, NotMeasured)
            else f"  frame time = {ratio.median:,.1f}x the step's "
            f"{ratio.spread('.1f', 'x')}"
        )
        line(f"numpy frames, {steps} steps of path", frames, "frames/s", extra)
    theirs: Result = out["matplotlib350"]
    ours = state.results[f"frame{HISTORY[0]}"]
    ratio = paired_ratio(ours, theirs)
    extra = (
        ""
        if isinstance(ratio, NotMeasured)
        else f"  numpy is {ratio.median:,.1f}x faster {ratio.spread('.1f', 'x')}"
    )
    line(f"matplotlib figure, {HISTORY[0]} steps", theirs, "frames/s", extra)
