"""Results over training runs: the rliable statistics of several runs of one kind.

One training run is one draw of a random process (the training seed): to
report a kind of agent rather than one run of it, ``formation compare
--runs`` evaluates several runs of each kind on the same held-out episodes
and reports what Agarwal et al. (2021, "Deep Reinforcement Learning at the
Edge of the Statistical Precipice", the ``rliable`` library) recommend:

* the **score** of run ``n`` on held-out episode ``m`` is
  ``J_reference(m) / J_n(m)``: how many times less than the reference
  (``rhlf``, the RH-LF law in feedback mode) the run pays on that episode
  (higher is better; 1 is the reference's level, 4 a quarter of its cost);
* per group of runs, the **interquartile mean** (the mean of the middle 50 %
  of all run x episode scores) and the **median** (of the per-episode means
  over runs, rliable's ``aggregate_median``), each with a 95 % stratified
  bootstrap confidence interval (runs resampled with replacement within
  every episode);
* a **performance profile**: the fraction of run x episode scores above
  ``tau``, for every ``tau``, with its bootstrap band.

The bootstrap draws from numpy's global generator (rliable's
``StratifiedBootstrap`` does); ``aggregate`` seeds it for the length of the
call and puts its state back, so the same scores give the same intervals.

rliable (and seaborn, which its plots import) is the ``stats`` extra.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..extras import require
from ..storage.files import atomic_path

CONFIDENCE = 0.95
"""The coverage of every interval."""

INTERVAL_REPS = 50_000
"""Bootstrap resamples of the interval estimates (rliable's default)."""

PROFILE_REPS = 2_000
"""Bootstrap resamples of the performance profile (rliable's default)."""

BOOTSTRAP_SEED = 0
"""The seed of numpy's global generator while the bootstrap runs."""

SCORE_HELP = "J(rhlf) / J per held-out episode (higher is better; 1 = rhlf)"
"""The score of ``formation compare --runs``, whose reference is ``rhlf``."""


@dataclass(frozen=True)
class RunStatistics:
    """The across-runs statistics of one group of runs (one kind)."""

    runs: int
    episodes: int
    iqm: float
    iqm_ci: tuple[float, float]
    median: float
    median_ci: tuple[float, float]


def require_rliable() -> None:
    """Raise an ``ImportError`` naming the ``stats`` extra unless rliable imports."""
    require("stats", "rliable", what="statistics over training runs (--runs)")


def score_matrix(
    j_of_run: Sequence[Mapping[int, float]], j_reference: Mapping[int, float]
) -> np.ndarray:
    """Scores ``(runs, episodes)``: ``J_reference / J`` on every shared episode.

    Args:
        j_of_run: Per run, held-out seed to the run's total ``J``.
        j_reference: Held-out seed to the reference policy's total ``J``.

    Raises:
        ValueError: no episode is shared by every run and the reference, or
            a ``J`` there is not finite and positive.
    """
    seeds = sorted(set(j_reference).intersection(*(set(j) for j in j_of_run)))
    if not seeds:
        raise ValueError("the runs and the reference share no held-out episode")
    reference = np.array([j_reference[s] for s in seeds], dtype=np.float64)
    runs = np.array([[j[s] for s in seeds] for j in j_of_run], dtype=np.float64)
    if not (np.all(np.isfinite(runs) & (runs > 0)) and np.all(reference > 0)):
        raise ValueError("a J of a run or of the reference is not finite and > 0")
    return reference / runs


@contextmanager
def _seeded_global_generator(seed: int) -> Iterator[None]:
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def aggregate(
    scores: Mapping[str, np.ndarray],
    *,
    reps: int | None = None,
    seed: int = BOOTSTRAP_SEED,
) -> dict[str, RunStatistics]:
    """IQM and median of each group's scores, with stratified bootstrap CIs.

    Args:
        scores: Group name to its ``(runs, episodes)`` score matrix.
        reps: Bootstrap resamples (default ``INTERVAL_REPS``).
        seed: The bootstrap's seed.
    """
    require_rliable()
    from rliable import library, metrics

    def both(matrix: np.ndarray) -> np.ndarray:
        return np.array(
            [metrics.aggregate_iqm(matrix), metrics.aggregate_median(matrix)]
        )

    with _seeded_global_generator(seed):
        points, intervals = library.get_interval_estimates(
            dict(scores),
            both,
            reps=INTERVAL_REPS if reps is None else reps,
            confidence_interval_size=CONFIDENCE,
        )
    out = {}
    for name, matrix in scores.items():
        low, high = intervals[name]
        out[name] = RunStatistics(
            runs=int(matrix.shape[0]),
            episodes=int(matrix.shape[1]),
            iqm=float(points[name][0]),
            iqm_ci=(float(low[0]), float(high[0])),
            median=float(points[name][1]),
            median_ci=(float(low[1]), float(high[1])),
        )
    return out


def profile_thresholds(
    scores: Mapping[str, np.ndarray], count: int = 201
) -> np.ndarray:
    """``tau`` from 0 to the largest score of any group, ``count`` of them."""
    top = max(float(np.max(m)) for m in scores.values())
    return np.linspace(0.0, top, count)


def performance_profiles(
    scores: Mapping[str, np.ndarray],
    taus: np.ndarray,
    *,
    reps: int | None = None,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The fraction of scores above each ``tau``, per group, and its band.

    ``reps`` bootstrap resamples (default ``PROFILE_REPS``).

    Returns:
        Group name to the profile ``(len(taus),)``, and to its 95 % band
        ``(2, len(taus))`` (lower, upper).
    """
    require_rliable()
    from rliable import library

    with _seeded_global_generator(seed):
        profiles, bands = library.create_performance_profile(
            dict(scores),
            taus,
            reps=PROFILE_REPS if reps is None else reps,
            confidence_interval_size=CONFIDENCE,
        )
    return dict(profiles), dict(bands)


def plot_performance_profile(
    profiles: Mapping[str, np.ndarray],
    bands: Mapping[str, np.ndarray],
    taus: np.ndarray,
    runs: Mapping[str, int],
    reference: str,
    path: str | Path,
    dpi: int = 110,
) -> Path:
    """Draw the performance profiles (rliable's plot) into the PNG ``path``."""
    require_rliable()
    from rliable import plot_utils

    from .plotting import _figure

    figure = _figure(6.5, 4.0)
    ax = figure.add_subplot(1, 1, 1)
    labelled = {f"{name} ({runs[name]} runs)": p for name, p in profiles.items()}
    plot_utils.plot_performance_profiles(
        labelled,
        taus,
        performance_profile_cis={
            f"{name} ({runs[name]} runs)": b for name, b in bands.items()
        },
        ax=ax,
        xlabel=rf"score $\tau$ = J({reference}) / J",
        ylabel=r"fraction of run $\times$ episode scores $> \tau$",
        labelsize="medium",
        ticklabelsize="medium",
    )
    ax.axvline(1.0, color="0.5", linestyle=":", linewidth=1.0)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("Performance profiles over training runs (95 % bootstrap bands)")
    out = Path(path)
    with atomic_path(out) as tmp:
        figure.savefig(tmp, dpi=dpi, metadata={"Software": None})
    return out


def _interval(value: float, ci: tuple[float, float]) -> str:
    return f"{value:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def markdown_lines(
    statistics: Mapping[str, RunStatistics],
    per_run: Mapping[str, Sequence[tuple[str, float, float]]],
    reference: str,
    seeds: tuple[int, int],
    profile_file: str,
) -> list[str]:
    """The section of ``comparison.md`` on the runs.

    Args:
        statistics: Group to its statistics (``aggregate``).
        per_run: Group to ``(run, median score, J on paper)`` of each run.
        reference: The reference policy of the scores.
        seeds: The first and last held-out seed.
        profile_file: The performance profile's file, relative to the page.
    """
    any_group = next(iter(statistics.values()))
    lines = [
        "### Over training runs (rliable)",
        "",
        f"Score of a run on a held-out episode: J({reference}) / J (higher is "
        f"better; 1 = {reference}). Per kind, over its runs x the "
        f"{any_group.episodes} held-out episodes ({seeds[0]} ... {seeds[1]}): the "
        "interquartile mean (IQM) and the median of the per-episode means, with "
        f"{CONFIDENCE:.0%} stratified bootstrap confidence intervals "
        f"({INTERVAL_REPS:,} resamples of the runs within each episode, seed "
        f"{BOOTSTRAP_SEED}).",
        "",
        "| kind | runs | IQM score [95% CI] | median score [95% CI] |",
        "|---|---|---|---|",
    ]
    for name, stats in statistics.items():
        lines.append(
            f"| {name} | {stats.runs} | {_interval(stats.iqm, stats.iqm_ci)} "
            f"| {_interval(stats.median, stats.median_ci)} |"
        )
    lines += [
        "",
        "| kind | run | median score over held-out episodes | J on paper |",
        "|---|---|---|---|",
    ]
    for name, runs in per_run.items():
        for run, median, paper_j in runs:
            lines.append(f"| {name} | `{run}` | {median:.3f} | {paper_j:.3f} |")
    lines += ["", f"![performance profiles]({profile_file})"]
    return lines


def group_runs(specs: Sequence[str], kind_of: Any) -> dict[str, list[str]]:
    """Runs grouped by label: ``LABEL=DIR`` or a bare ``DIR`` (its agent kind).

    Args:
        specs: The ``--runs`` items.
        kind_of: ``kind_of(directory)`` -> the name of the agent's kind.

    Raises:
        ValueError: a group of fewer than 2 runs, or a run given twice.
    """
    groups: dict[str, list[str]] = {}
    for spec in specs:
        label, sep, directory = spec.partition("=")
        if not sep or not label or "/" in label or "\\" in label:
            label, directory = kind_of(spec), spec
        if any(directory in runs for runs in groups.values()):
            raise ValueError(f"--runs: {directory} is given twice")
        groups.setdefault(label, []).append(directory)
    few = {label: runs for label, runs in groups.items() if len(runs) < 2}
    if few:
        said = "; ".join(f"{label}: {', '.join(runs)}" for label, runs in few.items())
        raise ValueError(
            f"--runs: statistics over runs need at least 2 runs per kind, got 1 for "
            f"{said} (give more runs of it, or LABEL=DIR to group runs by label)"
        )
    return groups
