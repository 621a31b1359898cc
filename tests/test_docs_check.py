"""scripts/docs_check.py on a small site with one defect of each kind it must catch.

Needs Playwright and a Chromium (``make docs-check`` installs both); skipped
where either is absent. The site is served on 127.0.0.1 by the script itself.
"""

from __future__ import annotations

import base64
import importlib.util
import shutil
import sys
from pathlib import Path

import pytest

pytest.importorskip("playwright.sync_api")

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = next(
    (shutil.which(n) for n in ("chromium", "chromium-browser") if shutil.which(n)),
    None,
)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium on PATH")

PNG = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8DwHwAFBQIAX8jx0gAAAABJRU5ErkJggg=="
)
"""A valid 1x1 PNG."""


def load_docs_check():
    spec = importlib.util.spec_from_file_location(
        "docs_check", ROOT / "scripts" / "docs_check.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["docs_check"] = module
    spec.loader.exec_module(module)
    return module


def page(body: str) -> str:
    return f"<!doctype html><html><head><title>t</title></head><body>{body}</body>"


def write_site(root: Path, pages: dict[str, str]) -> Path:
    for name, body in pages.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(page(body))
    (root / "dot.png").write_bytes(PNG)
    (root / "favicon.ico").write_bytes(b"")
    return root


def test_a_sound_site_passes(tmp_path, capsys):
    docs_check = load_docs_check()
    site = write_site(
        tmp_path,
        {
            "index.html": '<h1 id="top">t</h1><img src="dot.png">'
            '<a href="b/">b</a><a href="b/#part">part</a><a href="#top">top</a>'
            '<a href="https://example.org/">out</a>',
            "b/index.html": '<h2 id="part">p</h2><a href="../index.html">home</a>',
        },
    )
    assert docs_check.main(["--site", str(site), "--chromium", CHROMIUM]) == 0
    out = capsys.readouterr().out
    assert "docs_check: 2 pages, 1 images, 4 internal links checked" in out
    assert "1 external links not followed" in out and "no problem" in out


def test_each_defect_is_reported(tmp_path, capsys):
    docs_check = load_docs_check()
    site = write_site(
        tmp_path,
        {
            "index.html": '<img src="missing.png"><img src="broken.png">'
            '<a href="nowhere/">x</a><a href="b/#absent">y</a>'
            '<link rel="stylesheet" href="https://fonts.example.org/a.css">'
            '<script>console.error("boom")</script>'
            "<script>undefinedFunction()</script>",
            "b/index.html": '<h2 id="part">p</h2>',
        },
    )
    (site / "broken.png").write_bytes(b"not a png")
    assert docs_check.main(["--site", str(site), "--chromium", CHROMIUM]) == 1
    out = capsys.readouterr().out
    expected = [
        "index.html: HTTP 404: http://127.0.0.1:",  # missing.png
        "index.html: image did not load: http://127.0.0.1:",
        "/missing.png",
        "/broken.png",
        "index.html: broken link: http://127.0.0.1:",
        "/nowhere/",
        "index.html: link to a missing anchor: http://127.0.0.1:",
        "/b/#absent",
        "index.html: requests an outside address: https://fonts.example.org/a.css",
        "index.html: console error: boom",
        "index.html: uncaught exception: ",
        "undefinedFunction",
    ]
    for text in expected:
        assert text in out, text
    assert "b/index.html:" not in out  # the sound page is not blamed


def test_refuses_a_folder_that_is_no_built_site(tmp_path, capsys):
    docs_check = load_docs_check()
    with pytest.raises(SystemExit) as stop:
        docs_check.main(["--site", str(tmp_path)])
    assert stop.value.code == 2
    assert "index.html not found: build the site (make docs)" in (
        capsys.readouterr().err
    )
