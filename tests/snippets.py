"""Run the ```python blocks of a Markdown page (the README, the docs) as written.

Shared by ``tests/test_readme.py`` and ``tests/test_docs.py``. A page's blocks
run in order in one namespace, in a fresh directory, as a reader would paste
them; training budgets are cut to tiny ones (``TINY_BUDGETS``). Two kinds of
block are not executed in place:

* a block whose first line is ``# NAME.py`` is a module the reader saves:
  it is written to ``NAME.py`` there and imported (later blocks import it);
* a block after ``<!-- tests/test_X.py runs the next python block -->`` is
  run by that test (which must exist and name the page).
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

BLOCK = re.compile(
    r"(?:<!--\s*(?P<runner>tests/test_\w+\.py) runs the next python block\s*-->\s*\n)?"
    r"^(?P<indent>[ \t]*)```python\n(?P<code>.*?)^(?P=indent)```",
    re.S | re.M,
)
MODULE_LINE = re.compile(r"#\s*(?P<name>[A-Za-z_]\w*)\.py\s*$")

TINY_BUDGETS = (
    (".learn(100_000)", ".learn(2_000)"),
    (
        "VecNormalize(VecMonitor(venv)))",
        "VecNormalize(VecMonitor(venv)), n_steps=16, batch_size=64)",
    ),
    ("iterations=200,", "iterations=1,"),
    (
        "RLlibPPOConfig(train_batch_size=4000,",
        "RLlibPPOConfig(train_batch_size=200, minibatch_size=100, num_epochs=1,",
    ),
)
"""(as written, as run): training calls in the pages and the budget they run at."""

TRAINING_CALLS = (".learn(", "train_rllib(")
"""Calls that train: a block with one must have had its budget cut."""

OPTIONAL_PACKAGES = {"ray": "Ray RLlib (the rllib extra, in .venv-rllib)"}
"""Packages a block may need that a venv of the suite lacks: the block is
skipped there (and runs in the venv that has it)."""


@dataclass(frozen=True)
class Block:
    """One ```python block of a page."""

    page: Path
    index: int
    code: str
    runner: str | None

    @property
    def label(self) -> str:
        """``PAGE block I``, the name tracebacks give the block."""
        return f"{self.page.relative_to(ROOT)} block {self.index}"


def nav_pages(entries: list | None = None) -> list[str]:
    """The pages of the nav of ``mkdocs.yml`` (or of ``entries``, a part of it)."""
    if entries is None:
        import yaml

        entries = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]
    pages: list[str] = []
    for entry in entries:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        pages += nav_pages(value) if isinstance(value, list) else [value]
    return pages


def python_blocks(page: Path) -> list[Block]:
    """The ```python blocks of ``page`` in order (indented ones dedented)."""
    blocks = []
    for index, match in enumerate(BLOCK.finditer(page.read_text())):
        indent = match["indent"]
        lines = match["code"].splitlines(keepends=True)
        code = "".join(line.removeprefix(indent) for line in lines)
        blocks.append(Block(page, index, code, match["runner"]))
    return blocks


def with_tiny_budgets(code: str) -> str:
    """``code`` with every training call of ``TINY_BUDGETS`` cut to its tiny budget."""
    for written, run in TINY_BUDGETS:
        code = code.replace(written, run)
    trains = any(call in code for call in TRAINING_CALLS)
    if trains and not any(run in code for _, run in TINY_BUDGETS):
        raise AssertionError(
            "a training snippet without a tiny budget: add its call to "
            "tests/snippets.py TINY_BUDGETS"
        )
    return code


def run_blocks(blocks: list[Block], tmp_path: Path, monkeypatch) -> dict:
    """Run ``blocks`` in order in one namespace, in ``tmp_path``; the namespace."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    namespace: dict = {"__name__": "__snippet__"}
    for block in blocks:
        if block.runner is not None:
            runner = ROOT / block.runner
            assert runner.is_file(), f"{block.label}: {block.runner} does not exist"
            assert block.page.name in runner.read_text(), (
                f"{block.label}: {block.runner} does not read {block.page.name}"
            )
            continue
        first = block.code.splitlines()[0] if block.code.strip() else ""
        module = MODULE_LINE.fullmatch(first.strip())
        if module:
            name = module["name"]
            (tmp_path / f"{name}.py").write_text(block.code)
            # Imported afresh, and forgotten after the test.
            monkeypatch.setitem(sys.modules, name, None)
            del sys.modules[name]
            namespace[name] = importlib.import_module(name)
            continue
        code = with_tiny_budgets(block.code)
        try:
            exec(compile(code, block.label, "exec"), namespace)
        except ImportError as error:
            missing = missing_optional_package(error)
            if missing is None:
                raise
            pytest.skip(f"{block.label} needs {OPTIONAL_PACKAGES[missing]}")
    return namespace


def missing_optional_package(error: BaseException) -> str | None:
    """The package of ``OPTIONAL_PACKAGES`` whose absence raised ``error``, if any."""
    cause: BaseException | None = error
    while cause is not None:
        if isinstance(cause, ModuleNotFoundError) and cause.name:
            package = cause.name.split(".")[0]
            installed = importlib.util.find_spec(package) is not None
            if package in OPTIONAL_PACKAGES and not installed:
                return package
        cause = cause.__cause__ or cause.__context__
    return None
