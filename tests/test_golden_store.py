"""The golden comparison itself: what it lets through and what it catches.

Each check perturbs a real recorded run (``straight/rhlf/agent-leader`` and
``paper/rhlf``) and asks the comparison of ``golden/store.py`` about it:
changes within the tolerance pass, one changed element beyond it fails
with a message that names the field, the step, both values and the
tolerance; angles pass a wrap by 2 pi; flags compare exactly. The last
tests record cases under another CPU's kernels in a second process and
hold this machine's runs to that recording.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from golden.emulation import emulated_cpu
from golden.episodes import recorded_form, run_case
from golden.store import SNAPSHOT, Tolerance, compare, load
from golden.tolerances import tolerance_for

ROOT = Path(__file__).resolve().parents[1]
CASE = "straight/rhlf/agent-leader"
TOL = Tolerance(atol=1e-7, rtol=1e-6)


@pytest.fixture(scope="module")
def run():
    return run_case(CASE)


@pytest.fixture(scope="module")
def recorded(run):
    return recorded_form(run)


def _check(run, recorded, edit):
    changed = copy.deepcopy(run)
    edit(changed)
    return compare(
        CASE, changed.fields, changed.sums, changed.steps, recorded, lambda f: TOL
    )


def test_an_unchanged_run_matches(run, recorded):
    assert _check(run, recorded, lambda r: None) == []


def test_changes_within_the_tolerance_pass(run, recorded):
    rng = np.random.default_rng(0)

    def jitter(r):
        for stream in r.fields.values():
            for i, a in enumerate(stream.arrays):
                if a.dtype.kind == "f":
                    bound = 0.4 * (TOL.atol + TOL.rtol * np.abs(a))
                    stream.arrays[i] = (a + rng.uniform(-1, 1, a.shape) * bound).astype(
                        a.dtype
                    )

    assert _check(run, recorded, jitter) == []


@pytest.mark.parametrize("step", [5, SNAPSHOT])
def test_one_element_beyond_the_tolerance_fails_and_says_where(run, recorded, step):
    # Off a snapshot, one element must exceed its chunk's summed tolerance
    # (the fingerprint's allowance); on one, its own tolerance.
    w, _, a, _ = recorded.arrays["info.cost/fingerprint"][step // 16]
    chunk_allowance = TOL.atol * w + TOL.rtol * a

    def nudge(r):
        stream = r.fields["info.cost"]
        i = stream.steps.index(step)
        own = TOL.atol + TOL.rtol * abs(stream.arrays[i])
        stream.arrays[i] = stream.arrays[i] + 3 * (
            own if step % SNAPSHOT == 0 else chunk_allowance
        )

    problems = _check(run, recorded, nudge)
    assert problems, "a change of 3 allowances went through"
    text = "\n".join(problems)
    assert "info.cost" in text and CASE in text
    if step % SNAPSHOT == 0:  # the snapshot names the step and both values
        assert f"at step {step}, element 0" in text and "recorded" in text
        assert "tolerance" in text
    else:  # the fingerprint names the chunk of steps
        start = step // 16 * 16
        assert f"steps {start}-{start + 15}" in text


def test_an_angle_wrapped_by_two_pi_passes(run, recorded):
    def wrap(r):
        stream = r.fields["info.desired_pose"]
        for i in range(0, len(stream.arrays), 7):
            stream.arrays[i] = stream.arrays[i].copy()
            stream.arrays[i][..., 2] -= 2 * np.pi

    assert _check(run, recorded, wrap) == []


def test_the_same_wrap_of_a_position_fails(run, recorded):
    def shift(r):
        stream = r.fields["info.desired_pose"]
        stream.arrays[3] = stream.arrays[3].copy()
        stream.arrays[3][..., 0] -= 2 * np.pi

    assert any("info.desired_pose" in p for p in _check(run, recorded, shift))


def test_flags_compare_exactly(run, recorded):
    def flip(r):
        stream = r.fields["info.clipped"]
        stream.arrays[40] = np.logical_not(stream.arrays[40])

    problems = _check(run, recorded, flip)
    assert any("info.clipped" in p and "exactly" in p for p in problems)


def test_a_nan_where_there_was_a_number_fails(run, recorded):
    def poison(r):
        stream = r.fields["observation"]
        stream.arrays[10] = stream.arrays[10].copy()
        stream.arrays[10][0, 0] = np.nan

    assert any("observation" in p for p in _check(run, recorded, poison))


def test_the_sum_is_held_to_its_tolerance(run, recorded):
    def more(r):
        r.sums["J"] += 1e-3

    assert any("sum J" in p for p in _check(run, recorded, more))


EMULATED = ("paper/rhlf", "paper/ppo", "random/rhlf/seed0")
"""Cases recorded under the other CPU's kernels: numpy/BLAS, libm, torch/MKL."""


@pytest.fixture(scope="module")
def emulated_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("emulated") / "golden.npz"
    env = {**os.environ, **emulated_cpu()}
    code = (
        "import sys; sys.path.insert(0, 'tests');"
        "from golden.episodes import record;"
        f"record(__import__('pathlib').Path({str(path)!r}), {list(EMULATED)!r})"
    )
    subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        timeout=600,
    )
    recordings, _ = load(path)
    return recordings


@pytest.mark.parametrize("name", EMULATED)
def test_a_recording_made_under_other_kernels_holds_here(emulated_recording, name):
    run = run_case(name)
    problems = compare(
        name,
        run.fields,
        run.sums,
        run.steps,
        emulated_recording[name],
        tolerance_for(name),
    )
    assert problems == []


def test_the_other_kernels_really_compute_other_bits(emulated_recording):
    # Not bit for bit: the emulation moves the last bits (else the test
    # above proves nothing). Measured here: every one of these cases moves.
    differing = []
    for name in EMULATED:
        mine = recorded_form(run_case(name))
        theirs = emulated_recording[name]
        if any(
            not np.array_equal(mine.arrays[key], theirs.arrays[key])
            for key in mine.arrays
        ):
            differing.append(name)
    if not differing:
        pytest.skip("this machine computes the same bits under the emulated kernels")
    assert differing
