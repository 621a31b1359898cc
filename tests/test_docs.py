"""The documentation site: its snippets run, its generated tables are the code's.

Every ```python block of every page under ``docs/`` runs as written, in page
order, with tiny training budgets (``tests/snippets.py``, shared with the
README's test); ``mkdocs build --strict`` (``make docs``, part of ``make
test``) checks the links, the nav and the docstrings of the API reference.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from snippets import ROOT, nav_pages, python_blocks, run_blocks

DOCS = ROOT / "docs"
PAGES = sorted(DOCS.rglob("*.md"))


def marked(page: Path, name: str) -> str:
    """The text of ``page`` between its ``NAME:start`` and ``NAME:end`` comments."""
    text = page.read_text()
    start, end = f"<!-- {name}:start -->\n", f"\n<!-- {name}:end -->"
    assert text.count(start) == 1 and text.count(end) == 1, (
        f"{page.name} needs one {start.strip()} ... {end.strip()} block"
    )
    return text[text.index(start) + len(start) : text.index(end)]


def scenario_options_table() -> str:
    """Every registered scenario with its options and their defaults, as Markdown."""
    import formation_env

    lines = ["| scenario | options (defaults) |", "|---|---|"]
    for name in formation_env.list_scenarios():
        options = formation_env.scenario_options(name)
        cells = ", ".join(f"`{key}={value!r}`" for key, value in options.items())
        lines.append(f"| `{name}` | {cells} |")
    return "\n".join(lines)


def test_the_pages_have_snippets():
    with_code = [page.name for page in PAGES if python_blocks(page)]
    for name in ("index.md", "env.md", "scenarios.md", "policies.md", "batched.md"):
        assert name in with_code


@pytest.mark.parametrize(
    "page",
    [page for page in PAGES if python_blocks(page)],
    ids=lambda page: str(page.relative_to(DOCS)),
)
def test_the_snippets_of_a_page_run(page, tmp_path, monkeypatch):
    run_blocks(python_blocks(page), tmp_path, monkeypatch)


def test_the_option_table_is_the_codes():
    from formation_env.config import options_table

    assert marked(DOCS / "env.md", "env-options") == options_table()


def test_the_scenario_option_table_is_the_codes():
    assert marked(DOCS / "scenarios.md", "scenario-options") == (
        scenario_options_table()
    )


def test_every_page_is_in_the_nav():
    # generated tables, shown by comparison.md: the folders mkdocs.yml's
    # exclude_docs names ("  /FOLDER/*.md")
    config = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    excluded = set(re.findall(r"^  /([\w-]+)/\*\.md$", config, flags=re.M))
    assert {"comparison", "optimum"} <= excluded
    written = {
        str(page.relative_to(DOCS))
        for page in PAGES
        if page.relative_to(DOCS).parts[0] not in excluded
    }
    assert written == set(nav_pages())


LOADING_COMMAND = re.compile(r"formation (?:evaluate|run|compare)\b[^`\n]*")
"""A documented command that loads ``--policy`` agents, up to its code span's end."""


def rllib_loading_commands() -> list[tuple[str, str]]:
    """``(file, command)`` of every documented command that loads an RLlib agent.

    The README, the docs pages and the examples; an agent is an RLlib one
    where its path says so (``runs/rllib...``, as every RLlib ``--out`` of
    the docs is named).
    """
    files = [ROOT / "README.md", *PAGES, *sorted((ROOT / "examples").glob("*.py"))]
    found = []
    for file in files:
        text = file.read_text().replace("\\\n", " ")  # shell line continuations
        for command in LOADING_COMMAND.findall(text):
            policies = re.findall(r"--policy\s+(\S+)", command)
            if any("rllib" in policy for policy in policies):
                found.append((file.name, command))
    return found


def test_every_documented_rllib_evaluation_trusts_the_pickle():
    """An RLlib checkpoint is a pickle: without --trust-pickles the command exits 2."""
    found = rllib_loading_commands()
    assert len(found) >= 3, found  # the table, evaluate and run on rl_clients.md
    missing = [(name, c) for name, c in found if "--trust-pickles" not in c]
    assert not missing, missing
