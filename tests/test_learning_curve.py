"""``scripts/learning_curve.py`` in a clone, whose shipped run lacks its snapshots."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")
ROOT = Path(__file__).resolve().parents[1]


def test_a_run_without_its_snapshots_says_what_to_run_first(tmp_path):
    shipped = ROOT / "agents" / "models" / "gain-schedule"
    run = tmp_path / "gain-schedule"
    run.mkdir()
    for name in ("policy.json", "policy.safetensors", "train.json"):
        shutil.copyfile(shipped / name, run / name)  # as a clone has it
    out = tmp_path / "figure"
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "learning_curve.py"), str(run)]
        + ["--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr, done.stderr
    assert "git-ignored" in done.stderr
    assert "formation train --kind gain-schedule" in done.stderr
    assert "--out runs/gain-schedule" in done.stderr
    assert "python scripts/learning_curve.py runs/gain-schedule" in done.stderr
    assert not out.exists()
