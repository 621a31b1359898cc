"""Draw the scenario gallery: every built-in scenario at 3 and 8 robots.

``python scripts/gallery.py`` writes ``docs/gallery/<scenario>_<n>.png``
(reference paths, the formation every 10 s) and ``docs/gallery.md``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from formation_env.cli.scenario import draw_paths  # noqa: E402
from formation_env.scenarios.builtin import SCENARIOS  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs"
FIXED = {"paper": 3, "fig1": 6}


def main() -> None:
    """Draw every figure and the page."""
    (OUT / "gallery").mkdir(parents=True, exist_ok=True)
    rows = []
    for name, spec in SCENARIOS.items():
        cells = []
        for n in (FIXED[name],) if name in FIXED else (3, 8):
            options = {} if name in FIXED else {"n_robots": n}
            scenario = spec.build(np.random.default_rng(0), options)
            table = scenario.reference(0.1)
            fig, ax = plt.subplots(figsize=(4.5, 4.5), constrained_layout=True)
            draw_paths(ax, scenario, table, every=10.0)
            space, time = scenario.fitted
            fit = (
                ""
                if (space, time) == (1, 1)
                else f", fitted x{space:.2f} / x{time:.2f}"
            )
            ax.set_title(f"{name}, {n} robots{fit}", fontsize=9)
            path = OUT / "gallery" / f"{name}_{n}.png"
            fig.savefig(path, dpi=80, metadata={"Software": None})
            plt.close(fig)
            cells.append(f"![{name} {n}](gallery/{path.name})")
        rows.append(
            f"| `{name}` | " + " | ".join(cells) + (" |" if len(cells) == 2 else " | |")
        )
    page = [
        "# Scenario gallery",
        "",
        "Every built-in scenario's reference paths (one colour per robot) and the",
        "formation every 10 s (grey: each follower to its leaders), at 3 and 8",
        "robots (`paper` and `fig1` have 3 and 6). `random` is seed 0. Where the",
        "title says *fitted*, the scenario at that size broke the limits (22) as",
        "specified and was stretched in space and slowed in time",
        "([Formations of any size](scenarios.md#formations-of-any-size)). Drawn by",
        "`python scripts/gallery.py`.",
        "",
        "| scenario | 3 robots | 8 robots |",
        "|---|---|---|",
        *rows,
        "",
    ]
    (OUT / "gallery.md").write_text("\n".join(page))


if __name__ == "__main__":
    main()
