"""The published behaviour: every golden case against its recording.

Across machines the floats are compared within the tolerances of
``golden/tolerances.py`` (and the flags, names and counts exactly); on one
machine and one set of library versions, runs are bit for bit the same, which
the last test checks in two processes. ``make test`` runs this file a
second time under another CPU's kernels (``golden/emulation.py``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from golden.episodes import GOLDEN_FILE, bit_digest, cases, run_case
from golden.store import compare, load
from golden.tolerances import tolerance_for

RECORDED, META = load(GOLDEN_FILE)
CASES = dict(cases())
ROOT = Path(__file__).resolve().parents[1]


def test_every_case_is_recorded():
    assert sorted(CASES) == sorted(RECORDED)


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_episode(name):
    run = CASES[name]()
    problems = compare(
        name, run.fields, run.sums, run.steps, RECORDED[name], tolerance_for(name)
    )
    if problems:
        pytest.fail("\n".join(problems[:12]), pytrace=False)


TWICE = ("paper/rhlf", "paper/ppo", "random/rhlf-rh/seed3", "batched/random/B8/rhlf")
"""Cases run in two fresh processes: every policy kind, the batched env."""


def _digests_in_a_process() -> dict[str, str]:
    code = (
        "import json, sys; sys.path.insert(0, 'tests');"
        "from golden.episodes import bit_digest, run_case;"
        f"print(json.dumps({{n: bit_digest(run_case(n)) for n in {list(TWICE)!r}}}))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_runs_are_bit_for_bit_the_same_in_two_processes_on_one_machine():
    first = _digests_in_a_process()
    second = _digests_in_a_process()
    assert first == second
    assert first == {name: bit_digest(run_case(name)) for name in TWICE}
