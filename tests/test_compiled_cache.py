"""The numba cache sees every source a kernel compiles from (``compiled``).

In a copy of the package (its own cache folder), a fresh process runs
``kernels.track`` on one SSOC follower, twice (the second loads from the
cache); then ``geometry.ssoc_point_row``, a callee in another module, is
edited (``kernels.py`` untouched) and a fresh process must see the new
formula. Under numba's own ``cache=True`` that third run printed the old
point (the stale compiled kernel).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

from formation_env.compiled import source_closure

ROOT = Path(__file__).resolve().parent.parent

PROBE = """
import json
import numpy as np
import formation_env
from formation_env.sim import kernels
from formation_env.sim.layout import (
    REF_BEARING, REF_SEPARATION, REF_SEPARATION2, ROW_SIZE,
)

# leaders at (0, 0) and (1, 0); robot 2 by SSOC at 1 m from both, on the left
pose = np.zeros((3, 1, 3))
pose[0, 0, 1] = 1.0
pose[:2, 0, 2] = 0.5, 0.5
rows = np.zeros((ROW_SIZE, 1, 3))
rows[REF_SEPARATION, 0, 2] = 1.0
rows[REF_SEPARATION2, 0, 2] = 1.0
rows[REF_BEARING, 0, 2] = 1.0
first = np.zeros((1, 3), dtype=np.intp)
second = np.ones((1, 3), dtype=np.intp)
ssoc = np.array([[False, False, True]])
desired = np.empty((3, 1, 3))
kernels.track(
    pose, rows, first, second, ssoc, np.ones(3), desired,
    np.empty((5, 1, 3)), np.empty((1, 3)),
)
stats = kernels.track.stats
print(json.dumps({
    "package": formation_env.__file__,
    "point": desired[:2, 0, 2].tolist(),
    "hits": sum(stats.cache_hits.values()),
    "misses": sum(stats.cache_misses.values()),
}))
"""

EDIT = ("    px += xi\n", "    px += xi + 1.0\n")
"""In ``ssoc_point_row``: the point moved by 1 m in x."""


def _copy_package(tmp: Path) -> Path:
    """``formation_env`` in ``tmp``, without caches, ``agents`` and ``baselines``."""

    def ignore(folder: str, names: list[str]) -> set[str]:
        skipped = {"__pycache__"} | {n for n in names if n.endswith((".nbi", ".nbc"))}
        if Path(folder).resolve() == (ROOT / "formation_env").resolve():
            skipped |= {"agents", "baselines"}
        return skipped & set(names)

    shutil.copytree(ROOT / "formation_env", tmp / "formation_env", ignore=ignore)
    return tmp / "formation_env"


def _probe(tmp: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tmp), NUMBA_CACHE_DIR=str(tmp / "cache"))
    env.pop("NUMBA_DISABLE_JIT", None)
    done = subprocess.run(
        [sys.executable, "-c", PROBE],
        cwd=tmp,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_an_edit_to_a_called_function_reaches_the_cached_kernel(tmp_path):
    package = _copy_package(tmp_path)
    first = _probe(tmp_path)
    assert Path(first["package"]).resolve().is_relative_to(package.resolve())
    # the circles of radius 1 about (0, 0) and (1, 0) meet at (0.5, +-sqrt(0.75))
    assert first["point"] == [0.5, math.sqrt(0.75)] or all(
        abs(a - b) < 1e-12
        for a, b in zip(first["point"], [0.5, math.sqrt(0.75)], strict=True)
    )
    assert first["misses"] == 1

    again = _probe(tmp_path)
    assert again["point"] == first["point"]
    assert (again["hits"], again["misses"]) == (1, 0), "the cache was not used"

    geometry = package / "model" / "geometry.py"
    source = geometry.read_text()
    assert source.count(EDIT[0]) == 1, "ssoc_point_row changed: update EDIT"
    geometry.write_text(source.replace(*EDIT))
    edited = _probe(tmp_path)
    assert edited["misses"] == 1, "the stale kernel was loaded from the cache"
    assert abs(edited["point"][0] - (first["point"][0] + 1.0)) < 1e-12
    assert abs(edited["point"][1] - first["point"][1]) < 1e-12


def test_the_kernels_closure_holds_the_modules_they_compile_from():
    names = {
        path.relative_to(ROOT / "formation_env").as_posix()
        for path in source_closure("formation_env.sim.kernels")
    }
    assert {
        "sim/kernels.py",
        "sim/layout.py",
        "model/geometry.py",
        "model/control.py",
        "model/unicycle.py",
    } <= names
    assert not any(name.startswith(("cli/", "evaluation/")) for name in names)
