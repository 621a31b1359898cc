"""The published behaviour, bit for bit: every golden case against its digests.

The digests were recorded before the redesign of the step pipeline
(``tests/golden/episodes.py`` says how to record them); any change to one
published number of one step fails here, naming the case, the field and
the first chunk of steps that differs.
"""

from __future__ import annotations

import json

import pytest
from golden.episodes import CHUNK, GOLDEN_FILE, cases

GOLDEN = json.loads(GOLDEN_FILE.read_text())
CASES = dict(cases())


def test_every_case_is_recorded():
    assert sorted(CASES) == sorted(GOLDEN)


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_episode(name):
    expected = GOLDEN[name]
    got = CASES[name]()
    assert got["steps"] == expected["steps"], name
    assert sorted(got["fields"]) == sorted(expected["fields"]), name
    for key, digest in expected["fields"].items():
        mine = got["fields"][key]
        if mine["sha256"] != digest["sha256"]:
            chunk = next(
                (
                    i
                    for i, (a, b) in enumerate(
                        zip(mine["chunks"], digest["chunks"], strict=False)
                    )
                    if a != b
                ),
                min(len(mine["chunks"]), len(digest["chunks"])),
            )
            pytest.fail(
                f"{name}: {key} differs from step {chunk * CHUNK} "
                f"(sums now {got['sums']}, recorded {expected['sums']})"
            )
    assert got["sums"] == expected["sums"]
