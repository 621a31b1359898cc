"""The targets: each judged on the median of its figure, in one table.

A target whose figure was not measured is NOT MEASURED (with the reason),
never met or missed; ``report`` prints the table and says whether the run
is complete.
"""

from __future__ import annotations

from dataclasses import dataclass

from .follower_vector import GYMNASIUM_COPIES
from .measuring import Figure, NotMeasured, Result, Run, say


@dataclass
class Target:
    """A target: the figure it is judged on (its median), the bound, the test."""

    label: str
    result: Result
    bound: float
    at_most: bool = False
    scale: float = 1.0
    fmt: str = ",.0f"
    suffix: str = ""

    def row(self, width: int) -> tuple[str, bool]:
        """The table's row, and whether it was measured."""
        head = f"  {self.label:<{width}s}"
        result = self.result
        if isinstance(result, NotMeasured):
            return f"{head} NOT MEASURED ({result})", False
        median = result.median
        met = median <= self.bound if self.at_most else median >= self.bound
        shown = Figure([self.scale * v for v in result.values])
        value = f"{shown.median:{self.fmt}}{self.suffix}"
        spread = shown.spread(self.fmt, self.suffix)
        return f"{head} {value:>14s} {spread:<34s} {'met' if met else 'NOT met'}", True


def targets(state: Run) -> list[Target]:
    """The targets of the run, on the figures the sections recorded."""
    soak_label = "soak: zero failures"
    if "soak_steps" in state.notes:
        soak_label += f" in {state.notes['soak_steps']:,} steps (once)"
    return [
        Target(
            "FormationEnv 'paper' >= 20x MPE2 simple_spread steps/s "
            "(measured in the same run)",
            state.result("env/mpe2", "single"),
            20.0,
            fmt=",.1f",
            suffix="x",
        ),
        Target(
            "batched B=4096 >= 1,100x MPE2 simple_spread single-env steps/s "
            "(in turns)",
            state.result("batch/mpe2", "batched"),
            1100.0,
            fmt=",.0f",
            suffix="x",
        ),
        Target(
            "batched B=4096 >= 4,000,000 formation-steps/s (this machine)",
            state.result("batch4096", "batched"),
            4e6,
        ),
        Target(
            f"Follower-v0 vector env >= 10x SyncVectorEnv at {GYMNASIUM_COPIES} copies",
            state.result("gym/sync", "gymnasium"),
            10.0,
            fmt=",.1f",
            suffix="x",
        ),
        Target(
            "RH-LF feedback >= 10,000,000 actions/s (8192/call)",
            state.result("rhlf8192", "rhlf"),
            1e7,
        ),
        Target(soak_label, state.result("soak_failures", "soak"), 0.0, at_most=True),
        Target(
            "PPO: env <= 10% of training wall time (cProfile)",
            state.result("ppo_share", "ppo"),
            0.10,
            at_most=True,
            scale=100.0,
            fmt=".1f",
            suffix="%",
        ),
    ]


def report(state: Run) -> int:
    """Print the targets and what was not measured; the exit status (1: incomplete)."""
    say("\nTargets (judged on the median)")
    table = targets(state)
    width = max(len(target.label) for target in table)
    unmeasured = 0
    for target in table:
        text, measured = target.row(width)
        say(text)
        unmeasured += not measured
    if state.missing or unmeasured:
        say(
            f"\nNOT MEASURED: {unmeasured} of {len(table)} targets; "
            f"{len(state.missing)} figures or peers:"
        )
        for text in state.missing:
            say(f"  {text}")
        say("exit status 1: the benchmark is incomplete")
        return 1
    return 0
