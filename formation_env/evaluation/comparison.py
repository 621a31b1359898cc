"""Policies compared on the paper's scenario and on held-out random seeds.

``compare`` runs every policy on ``paper`` and on ``n_seeds`` held-out
``random`` episodes, and writes a markdown table (per follower and in total:
``J``, RMS and max position error, control effort, saturation), the Fig. 6-8
set of every policy on ``paper``, and the distribution of ``J`` over the
held-out seeds. The metric is always the paper's cost ``J`` (9) with ``R = 0``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..agents.kinds import KINDS
from ..storage.files import atomic_write_text
from . import evaluate, summarize, write_rows

HELD_OUT_SEED_START = 1_000_000_000
"""The held-out random seeds are ``HELD_OUT_SEED_START + k``. Training seeds its
formations with ``seed + b`` (``b`` < the number of formations, plus the step
count on resume), far below this."""

DEFAULT_POLICIES = ("rhlf", "rhlf-rh", "kanayama", *KINDS)
"""What ``formation compare`` runs by default: the baselines but ``nmpc`` (slow),
and the shipped agent of every kind (``agents.kinds.KINDS``)."""

PROFILE_FILE = "performance_profile.png"
"""The performance profile of ``--runs``, in the output directory."""

README_BLOCK = "comparison"
"""The block of a page that ``--readme`` replaces unless ``--readme-block``."""
README_START = "<!-- comparison:start -->"
README_END = "<!-- comparison:end -->"

TABLE_METRICS = (
    ("J", "J"),
    ("rms_position_error", "RMS pos (m)"),
    ("max_position_error", "max pos (m)"),
    ("effort", "effort"),
    ("saturated_fraction", "saturated"),
)


@dataclass(frozen=True)
class Comparison:
    """What ``compare`` measured and wrote."""

    markdown: str
    paper_rows: list[dict[str, Any]]
    random_rows: list[dict[str, Any]]
    median_ratio: dict[str, float]  # policy -> median over seeds of J / J_rhlf
    files: list[Path]


def _cell(value: float) -> str:
    if not np.isfinite(value):
        return "-"
    return f"{value:.3f}" if abs(value) < 100 else f"{value:.0f}"


def _table(summary: Sequence[Mapping[str, Any]], policies: Sequence[str]) -> list[str]:
    robots = list(dict.fromkeys(r["robot"] for r in summary))
    head = ["policy", "robot"] + [label for _, label in TABLE_METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by_key = {(r["policy"], r["robot"]): r for r in summary}
    for policy in policies:
        for robot in robots:
            row = by_key.get((policy, robot))
            if row is None:
                continue
            cells = [_cell(float(row[m])) for m, _ in TABLE_METRICS]
            name = f"**{policy}**" if robot == "total" else policy
            lines.append("| " + " | ".join([name, str(robot), *cells]) + " |")
    return lines


def total_j(rows: Sequence[Mapping[str, Any]], policy: str) -> dict[int, float]:
    """Seed -> total ``J`` of ``policy``."""
    return {
        int(r["seed"]): float(r["J"])
        for r in rows
        if r["policy"] == policy and r["robot"] == "total"
    }


def median_ratios(
    rows: Sequence[Mapping[str, Any]], policies: Sequence[str], reference: str
) -> dict[str, float]:
    """Median over seeds of ``J(policy) / J(reference)``, per policy."""
    base = total_j(rows, reference)
    out = {}
    for policy in policies:
        mine = total_j(rows, policy)
        ratios = [mine[s] / base[s] for s in base if s in mine and base[s] > 0]
        out[policy] = float(np.median(ratios)) if ratios else float("nan")
    return out


def compare(
    policies: Mapping[str, Any],
    out: str | Path,
    *,
    n_seeds: int = 100,
    seed_start: int = HELD_OUT_SEED_START,
    reference: str = "rhlf",
    progress: bool = False,
    optimum: Mapping[str, float] | None = None,
    held_out_optimum: Mapping[int, float] | None = None,
    runs: Mapping[str, Mapping[str, Any]] | None = None,
) -> Comparison:
    """Run the comparison and write ``out/comparison.md`` with its plots.

    Args:
        policies: Names to policies; ``reference`` must be among them.
        out: Output directory.
        n_seeds: Held-out ``random`` seeds.
        seed_start: The first held-out seed.
        reference: The policy the ``J`` ratios are taken against.
        progress: Show progress bars.
        optimum: ``J*`` on ``paper`` (seed 0), agent to value (the ``J`` of
            ``formation optimum``'s ``optimum.json``): adds ``J / J*`` per
            policy, in total and per follower.
        held_out_optimum: Seed to total ``J*`` on the held-out seeds (a
            ``optimum.optimum_table``): adds the median and quartiles of
            ``J / J*`` over them per policy; it must hold every seed.
        runs: Group (a kind) to its training runs, run name to policy: each
            run also runs on ``paper`` and the held-out seeds, and the page
            gets the statistics over runs of each group (``across_runs``:
            IQM and median of ``J_reference / J`` with bootstrap intervals)
            and ``performance_profile.png``. Needs the ``stats`` extra.
    """
    if reference not in policies:
        raise ValueError(f"the reference policy {reference!r} must be compared too")
    if n_seeds < 1:
        raise ValueError(f"n_seeds must be >= 1, got {n_seeds}")
    if held_out_optimum is not None:
        missing = sorted(
            set(range(seed_start, seed_start + n_seeds)) - set(held_out_optimum)
        )
        if missing:
            raise ValueError(
                f"the J* table lacks {len(missing)} of the held-out seeds (first "
                f"{missing[0]}); compute them with formation optimum --table"
            )
    out = Path(out)
    names = list(policies)
    if runs:
        from .across_runs import require_rliable

        require_rliable()  # before any episode runs
    paper = evaluate(policies, ["paper"], [0], keep_logs=True, progress=progress)
    seeds = range(seed_start, seed_start + n_seeds)
    held_out = evaluate(policies, ["random"], seeds, progress=progress)
    ratios = median_ratios(held_out.rows, names, reference)
    paper_j = {p: total_j(paper.rows, p)[0] for p in names}

    from ..storage.files import distinct_names
    from .plotting import plot_j_distribution, save_figures

    files: list[Path] = []
    folders = distinct_names(names)  # a spec like /abs/agent stays under out
    for log in paper.logs:
        files.extend(save_figures(log, out / "paper" / folders[log.policy]).values())
    files.append(
        plot_j_distribution(
            {p: list(total_j(held_out.rows, p).values()) for p in names},
            out / "j_distribution.png",
        )
    )
    files.extend(write_rows(paper.rows, out / "paper_metrics"))
    files.extend(write_rows(held_out.rows, out / "random_metrics"))

    lines = [
        "### On `paper` (seed 0)",
        "",
        *_table(summarize(paper.rows), names),
        "",
        f"### On {n_seeds} held-out `random` seeds ({seed_start} ..."
        f" {seed_start + n_seeds - 1}), means over seeds",
        "",
        *_table(summarize(held_out.rows), names),
        "",
        f"### Total J against `{reference}`",
        "",
        f"| policy | J on paper | J on paper / {reference} | median J / {reference} "
        "over held-out seeds | ms per control step |",
        "|---|---|---|---|---|",
    ]
    for p in names:
        lines.append(
            f"| {p} | {_cell(paper_j[p])} | {_cell(paper_j[p] / paper_j[reference])} "
            f"| {_cell(ratios[p])} | {held_out.step_ms[p]:.3f} |"
        )
    if optimum is not None:
        lines += ["", *optimum_lines(paper.rows, names, optimum)]
    if held_out_optimum is not None:
        lines += ["", *held_out_optimum_lines(held_out.rows, names, held_out_optimum)]
    if runs:
        run_lines, run_files = _over_runs(
            runs, out, seeds, total_j(held_out.rows, reference), reference, progress
        )
        lines += ["", *run_lines]
        files.extend(run_files)
    markdown = "\n".join(lines) + "\n"
    path = out / "comparison.md"
    atomic_write_text(path, markdown)
    files.append(path)
    return Comparison(markdown, paper.rows, held_out.rows, ratios, files)


def _over_runs(
    runs: Mapping[str, Mapping[str, Any]],
    out: Path,
    seeds: range,
    j_reference: Mapping[int, float],
    reference: str,
    progress: bool,
) -> tuple[list[str], list[Path]]:
    """Every run on ``paper`` and ``seeds``; the statistics over runs per group."""
    from . import across_runs

    flat = {name: policy for group in runs.values() for name, policy in group.items()}
    held_out = evaluate(flat, ["random"], seeds, progress=progress)
    paper = evaluate(flat, ["paper"], [0], progress=progress)
    scores = {
        group: across_runs.score_matrix(
            [total_j(held_out.rows, name) for name in members], j_reference
        )
        for group, members in runs.items()
    }
    statistics = across_runs.aggregate(scores)
    per_run = {
        group: [
            (name, float(np.median(row)), total_j(paper.rows, name)[0])
            for name, row in zip(members, scores[group], strict=True)
        ]
        for group, members in runs.items()
    }
    taus = across_runs.profile_thresholds(scores)
    profiles, bands = across_runs.performance_profiles(scores, taus)
    figure = across_runs.plot_performance_profile(
        profiles,
        bands,
        taus,
        {group: len(members) for group, members in runs.items()},
        reference,
        out / PROFILE_FILE,
    )
    files = [figure]
    files.extend(write_rows(held_out.rows, out / "runs_random_metrics"))
    files.extend(write_rows(paper.rows, out / "runs_paper_metrics"))
    lines = across_runs.markdown_lines(
        statistics, per_run, reference, (seeds[0], seeds[-1]), figure.name
    )
    return lines, files


def optimum_lines(
    rows: Sequence[Mapping[str, Any]],
    policies: Sequence[str],
    optimum: Mapping[str, float],
) -> list[str]:
    """The table of ``J / J*`` on ``paper``: per policy, in total and per follower.

    ``J*`` is the episode optimum (``formation optimum``): the least ``J``
    any followers could pay on the episode, so every ratio is at least 1.
    """
    robots = [r for r in optimum if r != "total"]
    best = {**optimum, "total": float(sum(optimum[r] for r in robots))}
    head = ["policy", *(f"J / J* {r}" for r in [*robots, "total"])]
    lines = [
        "### J on `paper` against the episode optimum J*",
        "",
        "J* = " + ", ".join(f"{r} {best[r]:.4f}" for r in [*robots, "total"]),
        "",
        "J* is the least total; per follower, its share at that optimum. A "
        "follower may pay less than its share (one led by another can be made "
        "to pay more for the sake of the one it leads), never the total.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    by_key = {(r["policy"], str(r["robot"])): float(r["J"]) for r in rows}
    for policy in policies:
        cells = [
            _cell(by_key.get((policy, r), float("nan")) / best[r])
            for r in [*robots, "total"]
        ]
        lines.append("| " + " | ".join([policy, *cells]) + " |")
    return lines


def held_out_optimum_lines(
    rows: Sequence[Mapping[str, Any]],
    policies: Sequence[str],
    optimum: Mapping[int, float],
) -> list[str]:
    """The table of ``J / J*`` over the held-out seeds: median and quartiles.

    ``optimum`` is seed to total ``J*`` (``optimum.optimum_table``); each
    policy's total ``J`` on a seed is divided by that seed's ``J*``.
    """
    seeds = sorted({int(r["seed"]) for r in rows})
    lines = [
        f"### Total J against the episode optimum J* on the {len(seeds)} held-out "
        "seeds",
        "",
        "| policy | median J / J* | quartiles | least | largest |",
        "|---|---|---|---|---|",
    ]
    for policy in policies:
        mine = total_j(rows, policy)
        ratios = np.array([mine[s] / optimum[s] for s in seeds if s in mine])
        q1, median, q3 = np.quantile(ratios, [0.25, 0.5, 0.75])
        lines.append(
            f"| {policy} | {_cell(median)} | {_cell(q1)} - {_cell(q3)} "
            f"| {_cell(ratios.min())} | {_cell(ratios.max())} |"
        )
    return lines


def readme_markers(block: str = README_BLOCK) -> tuple[str, str]:
    """The start and end markers of the block called ``block``."""
    return f"<!-- {block}:start -->", f"<!-- {block}:end -->"


def update_readme(
    readme: str | Path, markdown: str, note: str = "", block: str = README_BLOCK
) -> None:
    """Replace the text between the markers of ``block`` in ``readme``."""
    path = Path(readme)
    text = path.read_text()
    first, last = readme_markers(block)
    start, end = text.find(first), text.find(last)
    if start < 0 or end < start:
        raise ValueError(f"{path} has no '{first}' ... '{last}' block to replace")
    replaced = f"{first}\n{note}{markdown}{last}"
    atomic_write_text(path, text[:start] + replaced + text[end + len(last) :])
