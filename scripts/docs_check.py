"""The built docs site opened in a real headless browser: every page, image and link.

``make docs-check`` builds the site (``make docs``) and runs this script: it
serves ``site/`` on 127.0.0.1 (a free port, the standard library's
``http.server``), opens every HTML page of it in headless Chromium (the
Debian package's ``/usr/bin/chromium``, driven by Playwright, which launches
it rather than a browser of its own) and fails, naming each, on

* a page, image, script, stylesheet or font the site serves with an HTTP
  error, or a request that fails;
* any request for an address other than the local server (the site must
  work offline and send nothing out: such requests are blocked, then
  reported);
* a console error or an uncaught exception in a page;
* an image that did not load (``naturalWidth == 0`` once loading settled);
* an internal link to a file the server does not have, or to an anchor
  (``#id``) that is not on its page.

External links are counted, not followed (the check needs no network).
Prints one line per problem, then a summary; exits 1 on any problem.

    python scripts/docs_check.py [--site site] [--chromium /usr/bin/chromium]
"""

from __future__ import annotations

import argparse
import functools
import http.server
import shutil
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urldefrag, urljoin, urlsplit

LOOPBACK = "127.0.0.1"
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
"""Where the browser is looked for on PATH when --chromium is not given."""

IMAGES_SETTLED = """
async () => {
  const images = Array.from(document.images);
  for (const image of images) image.loading = "eager";
  await Promise.all(images.map((image) => image.decode().catch(() => null)));
  return images
    .filter((image) => !image.complete || image.naturalWidth === 0)
    .map((image) => image.currentSrc || image.src);
}
"""
"""Loads every image now (lazy ones too) and returns those that did not load."""

PAGE_LINKS = """
() => ({
  links: Array.from(document.querySelectorAll("a[href]"), (a) => a.href),
  ids: Array.from(document.querySelectorAll("[id]"), (e) => e.id),
  images: document.images.length,
})
"""
"""The absolute targets of a page's links, its element ids and its image count."""


@dataclass
class SiteReport:
    """What the browser found over the whole site."""

    pages: int = 0
    images: int = 0
    internal_links: int = 0
    external_links: int = 0
    problems: list[str] = field(default_factory=list)


class QuietHandler(http.server.SimpleHTTPRequestHandler):
    """Serves the site without a line per request on stderr."""

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002
        pass


@contextmanager
def serve(site: Path) -> Iterator[str]:
    """Serve ``site`` on 127.0.0.1 at a free port; yield its base URL; stop."""
    handler = functools.partial(QuietHandler, directory=str(site))
    server = http.server.ThreadingHTTPServer((LOOPBACK, 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://{LOOPBACK}:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


def site_pages(site: Path) -> list[str]:
    """The site's HTML pages, as paths relative to its root (``a/index.html``)."""
    return sorted(p.relative_to(site).as_posix() for p in site.rglob("*.html"))


def served_file(site: Path, url: str, base: str) -> Path | None:
    """The file of ``site`` that the local server answers ``url`` with, if any."""
    path = unquote(urlsplit(url).path)
    relative = path[len(urlsplit(base).path) :].lstrip("/")
    target = site / relative
    if target.is_dir():
        target = target / "index.html"
    return target if target.is_file() else None


def find_chromium(given: str | None) -> str:
    """The browser executable: ``given``, or the first of ``CHROMIUM_NAMES`` on PATH."""
    if given:
        return given
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    raise SystemExit(
        "docs_check: no Chromium found (looked for "
        f"{', '.join(CHROMIUM_NAMES)} on PATH); on Debian: apt-get install chromium, "
        "or give --chromium PATH"
    )


def check_site(site: Path, chromium: str) -> SiteReport:
    """Open every page of ``site`` in headless ``chromium``; collect the problems."""
    from playwright.sync_api import sync_playwright

    report = SiteReport()
    pages = site_pages(site)
    ids: dict[str, set[str]] = {}
    links: dict[str, set[str]] = {}
    with serve(site) as base, sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=chromium,
            headless=True,
            args=["--no-sandbox", "--disable-gpu", "--no-first-run"],
        )
        context = browser.new_context()
        page_name = {"current": ""}

        def outside(route: object) -> None:
            request = route.request  # type: ignore[attr-defined]
            report.problems.append(
                f"{page_name['current']}: requests an outside address: {request.url}"
            )
            route.abort()  # type: ignore[attr-defined]

        context.route(
            lambda url: not url.startswith(base) and not url.startswith("data:"),
            outside,
        )
        page = context.new_page()

        def on_console(message: object) -> None:
            if message.type == "error":  # type: ignore[attr-defined]
                text = message.text  # type: ignore[attr-defined]
                report.problems.append(f"{page_name['current']}: console error: {text}")

        def on_response(response: object) -> None:
            status = response.status  # type: ignore[attr-defined]
            if status >= 400:
                url = response.url  # type: ignore[attr-defined]
                report.problems.append(f"{page_name['current']}: HTTP {status}: {url}")

        def on_failed(request: object) -> None:
            url = request.url  # type: ignore[attr-defined]
            if not url.startswith(base):
                return  # blocked above, and reported there
            failure = request.failure  # type: ignore[attr-defined]
            if failure == "net::ERR_ABORTED" and served_file(site, url, base):
                return  # still in flight when the next page opened: it is there
            report.problems.append(
                f"{page_name['current']}: request failed ({failure}): {url}"
            )

        page.on("console", on_console)
        page.on(
            "pageerror",
            lambda error: report.problems.append(
                f"{page_name['current']}: uncaught exception: {error}"
            ),
        )
        page.on("response", on_response)
        page.on("requestfailed", on_failed)
        for name in pages:
            page_name["current"] = name
            url = urljoin(base, name)
            response = page.goto(url, wait_until="networkidle")
            if response is None or not response.ok:
                status = None if response is None else response.status
                report.problems.append(f"{name}: the page did not load (HTTP {status})")
                continue
            for missing in page.evaluate(IMAGES_SETTLED):
                report.problems.append(f"{name}: image did not load: {missing}")
            found = page.evaluate(PAGE_LINKS)
            report.pages += 1
            report.images += found["images"]
            ids[url] = set(found["ids"])
            links[name] = set(found["links"])
        browser.close()
        report.problems.extend(broken_links(site, base, links, ids, report))
    return report


def broken_links(
    site: Path,
    base: str,
    links: dict[str, set[str]],
    ids: dict[str, set[str]],
    report: SiteReport,
) -> list[str]:
    """Internal links whose file is not served or whose anchor is not on its page."""
    problems = []
    for name, targets in sorted(links.items()):
        for target in sorted(targets):
            if not target.startswith(base):
                if target.startswith(("http:", "https:")):
                    report.external_links += 1
                continue
            report.internal_links += 1
            address, anchor = urldefrag(target)
            file = served_file(site, address, base)
            if file is None:
                problems.append(f"{name}: broken link: {target}")
                continue
            if not anchor or file.suffix != ".html":
                continue
            page_url = urljoin(base, file.relative_to(site).as_posix())
            page_ids = ids.get(page_url, ids.get(address, set()))
            if unquote(anchor) not in page_ids:
                problems.append(f"{name}: link to a missing anchor: {target}")
    return problems


def main(argv: list[str] | None = None) -> int:
    """Check the site; print the problems and a summary; 1 if any problem."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--site", type=Path, default=Path("site"))
    parser.add_argument("--chromium", default=None, help="the browser executable")
    args = parser.parse_args(argv)
    if not (args.site / "index.html").is_file():
        parser.error(f"{args.site}/index.html not found: build the site (make docs)")
    start = time.perf_counter()
    report = check_site(args.site.resolve(), find_chromium(args.chromium))
    for problem in report.problems:
        print(problem)
    verdict = f"{len(report.problems)} problems" if report.problems else "no problem"
    print(
        f"docs_check: {report.pages} pages, {report.images} images, "
        f"{report.internal_links} internal links checked, {report.external_links} "
        f"external links not followed, in {time.perf_counter() - start:.1f} s: "
        f"{verdict}"
    )
    return 1 if report.problems else 0


if __name__ == "__main__":
    sys.exit(main())
