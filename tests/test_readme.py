"""The README: its Python snippets run as written, and it links every docs page."""

from __future__ import annotations

import re

from snippets import ROOT, nav_pages, python_blocks, run_blocks

README = ROOT / "README.md"


def test_the_readme_has_the_quickstart():
    blocks = python_blocks(README)
    assert any("formation_env.parallel_env" in block.code for block in blocks)


def test_the_snippets_run(tmp_path, monkeypatch):
    run_blocks(python_blocks(README), tmp_path, monkeypatch)


def test_the_readme_links_every_docs_page():
    linked = set(re.findall(r"\]\(docs/([^)#]+\.md)", README.read_text()))
    assert set(nav_pages()) - {"index.md"} <= linked
    assert all((ROOT / "docs" / page).is_file() for page in linked)
