"""The package data ships every file the shipped agents and scenarios need.

A pattern missing from ``[tool.setuptools.package-data]`` leaves a file out
of the wheel while an editable install (the tests' own) still finds it in
the tree; so every shipped agent's and scenario's file is matched against
the patterns here, without building anything.
"""

from __future__ import annotations

import fnmatch
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DATA = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"][
    "setuptools"
]["package-data"]


FOLDERS = {"formation_env": "formation_env", "formation_env.agents": "agents"}
"""Each package's folder in the repository (``agents/`` is ``formation_env.agents``)."""


def _shipped(package: str, folder: str) -> list[str]:
    base = ROOT / FOLDERS[package]
    return sorted(
        str(path.relative_to(base))
        for path in (base / folder).rglob("*")
        if path.is_file() and "checkpoints" not in path.parts
    )


@pytest.mark.parametrize(
    ("package", "folder"),
    [
        ("formation_env.agents", "models"),
        ("formation_env.agents", "config"),
        ("formation_env", "scenarios/files"),
    ],
)
def test_every_shipped_file_is_package_data(package, folder):
    files = _shipped(package, folder)
    assert files
    patterns = PACKAGE_DATA[package]
    missing = [f for f in files if not any(fnmatch.fnmatch(f, p) for p in patterns)]
    assert not missing, f"not in [tool.setuptools.package-data] {package}: {missing}"
