"""The learning curve of a training run: J on ``paper`` by env steps and time.

``python scripts/learning_curve.py RUN --out docs/learned_follower`` loads
every validated snapshot of a run that keeps them (``gain-schedule``:
``RUN/checkpoints/STAGE_N``, listed with its env steps, wall time and
validation ratio in ``RUN/train.json``) with ``formation_env.agents.load_policy``,
scores
each on ``paper`` (seed 0; only evaluated, never trained on nor selected on;
``formation_env.sim.batch_rollout.episode_costs``) and writes
``learning_curve.png`` (J on paper and the validation median J / J_rhlf-rh
against env steps and against wall seconds, the classical controllers as
lines) and ``learning_curve.json``.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.kinds import kind_of  # noqa: E402
from formation_env.evaluation import resolve_policy  # noqa: E402
from formation_env.sim.batch_rollout import episode_costs  # noqa: E402
from formation_env.storage.files import atomic_path, atomic_write_text  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLASSICAL = ("rhlf-rh", "kanayama", "nmpc")


def read_curve(
    run: Path, parser: argparse.ArgumentParser
) -> tuple[dict, list[dict]]:
    """``run``'s ``train.json`` and its curve, once every snapshot is there."""
    try:
        record = json.loads((run / "train.json").read_text())
    except (OSError, ValueError) as error:
        parser.error(f"{run} is not a training run: cannot read train.json: {error}")
    curve = record.get("validation", {}).get("curve")
    if not curve:
        parser.error(f"{run}/train.json has no validation curve of snapshots")
    absent = [e["snapshot"] for e in curve if not (run / e["snapshot"]).is_dir()]
    if absent:
        command = str(record.get("command", "formation train --kind gain-schedule"))
        mine = re.sub(r"--out \S+", "--out runs/gain-schedule", command)
        if "--out" not in mine:
            mine += " --out runs/gain-schedule"
        parser.error(
            f"{run}: {len(absent)} of the {len(curve)} snapshots its train.json "
            f"lists are not there (first {run / absent[0]}; checkpoints/ folders "
            "are git-ignored, so a clone has none): train a run that keeps them "
            f"first, `{mine}`, then `python scripts/learning_curve.py "
            "runs/gain-schedule`"
        )
    return record, curve


def main() -> None:
    """Score the snapshots and draw the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "run", type=Path, help="a run directory with validated snapshots"
    )
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "learned_follower")
    args = parser.parse_args()
    record, curve = read_curve(args.run, parser)
    kind = kind_of(args.run).name
    for entry in curve:
        policy = load_policy(args.run / entry["snapshot"])
        entry["paper_J"] = round(float(episode_costs(policy.act, [0], "paper")[0]), 6)
        print(f"{entry['snapshot']}: J on paper {entry['paper_J']:.4f}")
    lines = {}
    for name in CLASSICAL:
        try:
            policy = resolve_policy(name)
        except (ImportError, ValueError) as error:
            print(f"{name}: left out ({error})")
            continue
        lines[name] = round(float(episode_costs(policy.act, [0], "paper")[0]), 6)
    args.out.mkdir(parents=True, exist_ok=True)
    chosen = record["validation"]["chosen"]
    atomic_write_text(
        args.out / "learning_curve.json",
        json.dumps(
            {
                "command": record["command"],
                "train_seconds": record["train_seconds"],
                "chosen": chosen,
                "curve": curve,
                "paper_J": lines,
            },
            indent=2,
        ),
    )
    fig, axes = plt.subplots(
        2, 2, figsize=(10, 6.5), sharey="row", constrained_layout=True
    )
    for column, (key, label) in enumerate(
        (("env_steps", "env steps"), ("seconds", "wall time (s, with validation)"))
    ):
        x = [e[key] for e in curve]
        top, bottom = axes[0, column], axes[1, column]
        top.plot(
            x,
            [e["paper_J"] for e in curve],
            "o-",
            ms=3,
            color="C0",
            label=kind,
        )
        for i, (name, value) in enumerate(lines.items()):
            top.axhline(value, color=f"C{i + 1}", ls="--", lw=1, label=name)
        kept = [e for e in curve if e["snapshot"] == chosen]
        top.plot(
            [c[key] for c in kept],
            [c["paper_J"] for c in kept],
            "*",
            ms=14,
            color="C0",
            label="kept (best on validation)",
        )
        top.set_ylabel("J on paper (held out)")
        bottom.plot(x, [e["validation_ratio"] for e in curve], "o-", ms=3, color="C0")
        bottom.axhline(1.0, color="C1", ls="--", lw=1)
        bottom.set_ylabel("validation: worst group's median J / J_rhlf-rh")
        bottom.set_xlabel(label)
    axes[0, 1].legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=8)
    with atomic_path(args.out / "learning_curve.png") as tmp:
        fig.savefig(tmp, dpi=110)
    print(f"wrote {args.out}/learning_curve.png and learning_curve.json")


if __name__ == "__main__":
    main()
