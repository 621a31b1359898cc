"""The wheel as users install it: its import names beside another project's.

OpenAI's ``baselines`` (the RL package people already have) installs a
top-level ``baselines``; ours installs only ``formation_env`` (with
``formation_env.baselines`` and ``formation_env.agents``), so the two live
in one environment. The test builds our wheel and a stand-in for theirs
(a wheel with a top-level ``baselines``) offline, installs both into one
target folder and imports each, outside the source tree.
"""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("setuptools")


def _pip(*args: str, cwd: Path | None = None) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "pip", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]


@pytest.fixture(scope="module")
def wheels(tmp_path_factory):
    dist = tmp_path_factory.mktemp("dist")
    _pip("wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(ROOT))  # noqa: E501
    other = tmp_path_factory.mktemp("openai-baselines")
    (other / "baselines").mkdir()
    (other / "baselines" / "__init__.py").write_text('WHOSE = "openai"\n')
    (other / "pyproject.toml").write_text(
        '[build-system]\nrequires = ["setuptools"]\nbuild-backend = '
        '"setuptools.build_meta"\n[project]\nname = "baselines"\nversion = "0.1.6"\n'
        '[tool.setuptools]\npackages = ["baselines"]\n'
    )
    _pip(
        "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(other)
    )
    return sorted(dist.glob("*.whl"))


def test_the_wheel_installs_only_formation_env(wheels):
    ours = next(w for w in wheels if w.name.startswith("formation_env"))
    tops = {name.split("/")[0] for name in zipfile.ZipFile(ours).namelist()}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"formation_env"}
    names = set(zipfile.ZipFile(ours).namelist())
    for needed in (
        "formation_env/baselines/rhlf.py",
        "formation_env/agents/models/ppo/policy.safetensors",
        "formation_env/agents/config/random.yaml",
        "formation_env/scenarios/files/paper.yaml",
    ):
        assert needed in names


def test_both_baselines_import_side_by_side(wheels, tmp_path):
    target = tmp_path / "site"
    _pip("install", "--no-deps", "-q", "--target", str(target), *map(str, wheels))
    code = (
        "import baselines, formation_env.baselines as ours, formation_env.agents as ag;"
        "import numpy as np;"
        "assert baselines.WHOSE == 'openai', baselines.__file__;"
        f"assert ours.__file__.startswith({str(target)!r}), ours.__file__;"
        "p = ours.RHLFPolicy(); a = p.act(np.zeros((2, 5), np.float32));"
        "g = ag.load_policy('gain-schedule');"
        "print(a.shape, g.act(np.zeros((1, 5), np.float32)).shape)"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split() == ["(2,", "2)", "(1,", "2)"]
