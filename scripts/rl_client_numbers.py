"""Every number of docs/rl_clients.md's client table, from seeded runs of examples/.

::

    .venv/bin/python scripts/rl_client_numbers.py                 # every run
    .venv/bin/python scripts/rl_client_numbers.py --budget tiny   # smoke budgets
    .venv/bin/python scripts/rl_client_numbers.py --only skrl-mappo supersuit

runs each example of ``RUNS`` with ``--seed 0`` at its tiny budget and at
``LONG_BUDGET`` steps, in its venv (the main ``.venv`` for skrl and
SuperSuit; ``.venv-<client>`` for BenchMARL, AgileRL and Tianshou, built by
``make .venv-<client>/.installed`` when missing), reads each ``RESULT``
line and the versions of the packages it ran on (``importlib.metadata`` in
that venv), writes them to ``examples/results.json`` (runs not asked for
keep their earlier record) and rewrites the table between the
``rl-clients`` markers of ``docs/rl_clients.md`` from that file.
``tests/test_examples.py`` checks the table is that file's, and runs the
tiny budgets the main venv can run to the same ``J``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "examples" / "results.json"
DOCS = ROOT / "docs" / "rl_clients.md"
START = "<!-- rl-clients:start -->"
END = "<!-- rl-clients:end -->"
LONG_BUDGET = 100_000
SEED = 0


@dataclass(frozen=True)
class Run:
    """One row of the table: an example, its algorithm, where and how it runs."""

    key: str
    client: str
    script: str
    venv: str  # ".venv" or ".venv-<client>"
    tiny: int  # the example's default budget
    algorithm_label: str
    needed: str
    how: str
    packages: tuple[str, ...]
    algorithm: str | None = None

    def argv(self, budget: int) -> list[str]:
        """The example's command line in its venv."""
        argv = [str(ROOT / self.venv / "bin" / "python"), str(ROOT / self.script)]
        argv += ["--timesteps", str(budget), "--seed", str(SEED)]
        if self.algorithm:
            argv += ["--algorithm", self.algorithm]
        return argv


COMMON = ("torch", "pettingzoo", "gymnasium", "numpy")
RUNS = (
    Run(
        "skrl-mappo",
        "skrl",
        "examples/skrl_ippo_mappo.py",
        ".venv",
        1024,
        "MAPPO",
        "per-agent `{uid: {}}` kwargs; `headless=True`; `time_limit_bootstrap=True`",
        "`.venv/bin/python examples/skrl_ippo_mappo.py` (CI: `tests/test_examples.py`)",
        ("skrl", *COMMON),
        "mappo",
    ),
    Run(
        "skrl-ippo",
        "skrl",
        "examples/skrl_ippo_mappo.py",
        ".venv",
        1024,
        "IPPO",
        "as MAPPO, and `state_spaces`",
        "same, `--algorithm ippo`",
        ("skrl", *COMMON),
        "ippo",
    ),
    Run(
        "benchmarl-mappo",
        "BenchMARL",
        "examples/benchmarl_mappo.py",
        ".venv-benchmarl",
        6000,
        "MAPPO (also IPPO, MADDPG)",
        "a custom task; `torchrl<0.12`, `torch==2.13.0` on the same pip line; "
        "loggers off (wandb)",
        "`make example-benchmarl`",
        ("benchmarl", "torchrl", "tensordict", *COMMON),
    ),
    Run(
        "agilerl-matd3",
        "AgileRL",
        "examples/agilerl_matd3.py",
        ".venv-agilerl",
        2000,
        "MATD3 (also MADDPG)",
        "`peft`; `vect_noise_dim=num_envs`; envs seeded when made",
        "`make example-agilerl`",
        ("agilerl", "peft", "tensordict", *COMMON),
    ),
    Run(
        "tianshou-ppo",
        "Tianshou",
        "examples/tianshou_ppo.py",
        ".venv-tianshou",
        2048,
        "PPO, shared, on `Follower-v0`",
        "the Gymnasium face (its `PettingZooEnv` starves the first follower); "
        "`normalize_actions=True`",
        "`make example-tianshou`",
        ("tianshou", *COMMON),
    ),
    Run(
        "supersuit",
        "SuperSuit + SB3",
        "examples/supersuit_sb3.py",
        ".venv",
        2048,
        "PPO, shared",
        "`TimeLimitInfo` (time limits); seeding through `vec.venv.reset(seed=)`",
        "`.venv/bin/python examples/supersuit_sb3.py` (CI: `tests/test_examples.py`)",
        ("supersuit", "stable-baselines3", *COMMON),
    ),
)
"""Every row of the table, in its order."""


def versions(run: Run) -> dict[str, str]:
    """The installed version of each of ``run.packages`` in the run's venv."""
    code = (
        "import json, sys\nfrom importlib.metadata import version\n"
        "print(json.dumps({p: version(p) for p in sys.argv[1:]}))"
    )
    python = str(ROOT / run.venv / "bin" / "python")
    done = subprocess.run(
        [python, "-c", code, *run.packages], capture_output=True, text=True, check=True
    )
    found: dict[str, str] = json.loads(done.stdout)
    return found


def result_of(stdout: str) -> dict[str, Any]:
    """The ``RESULT {json}`` line of an example's output."""
    lines = [line for line in stdout.splitlines() if line.startswith("RESULT ")]
    if len(lines) != 1:
        raise ValueError(f"expected one RESULT line, got {len(lines)}")
    found: dict[str, Any] = json.loads(lines[0].removeprefix("RESULT "))
    return found


def measure(run: Run, budget: int) -> dict[str, Any]:
    """Run the example at ``budget`` in its venv; its ``RESULT``."""
    if not (ROOT / run.venv / "bin" / "python").exists():
        if run.venv == ".venv":
            raise SystemExit(f"{run.key}: no .venv here; run `make .venv/.installed`")
        subprocess.run(["make", f"{run.venv}/.installed"], cwd=ROOT, check=True)
    print(f"{run.key}: {budget} steps ...", file=sys.stderr, flush=True)
    done = subprocess.run(run.argv(budget), capture_output=True, text=True, cwd=ROOT)
    if done.returncode != 0:
        raise SystemExit(f"{run.key} failed:\n{done.stderr[-3000:]}")
    return result_of(done.stdout)


def _j(record: dict[str, Any] | None) -> str:
    if record is None:
        return "-"
    total = float(record["J_total"])
    text = f"{total:.1f}" if total >= 100 else f"{total:.3g}"
    return f"{text} ({record['timesteps']:,} steps)"


def _versions_cell(found: dict[str, str]) -> str:
    return ", ".join(f"{name} {v}" for name, v in found.items())


def render(results: dict[str, Any]) -> str:
    """The table of ``results`` (``examples/results.json``), as markdown."""
    lines = [
        "| client | runs on (its venv) | algorithm | what it needed | example, "
        "how to run | J on `paper` (total), tiny budget | J on `paper` (total), "
        f"{LONG_BUDGET:,} steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for run in RUNS:
        record = results["runs"].get(run.key, {})
        lines.append(
            f"| {run.client} | {_versions_cell(record.get('versions', {}))} "
            f"(`{run.venv}`) | {run.algorithm_label} | {run.needed} "
            f"| `{run.script}`: {run.how} | {_j(record.get('tiny'))} "
            f"| {_j(record.get('long'))} |"
        )
    rhlf = results.get("J_total_rhlf")
    note = f"RH-LF's total on the same episode: {rhlf:.3f}." if rhlf else ""
    return "\n".join(lines) + ("\n\n" + note if note else "") + "\n"


def load_results() -> dict[str, Any]:
    """``examples/results.json``, or an empty record."""
    if RESULTS.exists():
        found: dict[str, Any] = json.loads(RESULTS.read_text())
        return found
    return {"seed": SEED, "runs": {}}


def write_docs(results: dict[str, Any]) -> None:
    """Replace the table between the markers of ``docs/rl_clients.md``."""
    text = DOCS.read_text()
    start, end = text.find(START), text.find(END)
    if start < 0 or end < start:
        raise SystemExit(f"{DOCS} has no {START} ... {END} block")
    block = f"{START}\n{render(results)}{END}"
    DOCS.write_text(text[:start] + block + text[end + len(END) :])


def main() -> None:
    """Run what the command line asks for; write the results and the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--budget", choices=("tiny", "long", "all"), default="all", help="(all)"
    )
    parser.add_argument(
        "--only", nargs="+", choices=[r.key for r in RUNS], help="these runs only"
    )
    args = parser.parse_args()
    results = load_results()
    for run in RUNS:
        if args.only and run.key not in args.only:
            continue
        record = results["runs"].setdefault(run.key, {})
        record["versions"] = versions(run)
        if args.budget in ("tiny", "all"):
            record["tiny"] = measure(run, run.tiny)
            results["J_total_rhlf"] = record["tiny"]["J_total_rhlf"]
        if args.budget in ("long", "all"):
            record["long"] = measure(run, LONG_BUDGET)
        RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    write_docs(results)
    print(render(results))


if __name__ == "__main__":
    main()
