"""Headless Chromium for the replay page's tests, its benchmark and its README screenshot.

Playwright drives Debian's ``chromium`` (``executable_path``: Playwright's own browser is never
downloaded). :func:`launch` starts it, :func:`open_replay` opens a page from ``file://`` and records what a
person would not want to see: console errors, uncaught exceptions and any request other than the page itself.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

VIEWPORT = {"width": 1280, "height": 1000}


def chromium() -> str | None:
    """The Chromium executable (``TRAVERSE_CHROMIUM`` or Debian's), None if there is none or no Playwright."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return None
    path = os.environ.get("TRAVERSE_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    return path if path and Path(path).is_file() else None


@dataclass
class Visit:
    """An open replay page and what happened on it."""

    page: Any
    url: str
    errors: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)

    def other_requests(self) -> list[str]:
        return [r for r in self.requests if r != self.url]


@contextmanager
def launch(executable: str) -> Iterator[Any]:
    """Headless Chromium (one per process: Playwright's sync API does not nest)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, args=["--no-sandbox"])
        try:
            yield browser
        finally:
            browser.close()


@contextmanager
def open_replay(browser: Any, html: Path) -> Iterator[Visit]:
    """``html`` open in a new page of ``browser`` (:func:`launch`) at 1280x1000 CSS pixels, one device pixel
    each, once its script has set ``window.replay`` up."""
    url = html.resolve().as_uri()
    page = browser.new_page(viewport=VIEWPORT, device_scale_factor=1)
    try:
        visit = Visit(page, url)
        page.on("console", lambda m: visit.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: visit.errors.append(f"uncaught: {e}"))
        page.on("request", lambda r: visit.requests.append(r.url))
        page.goto(url)
        page.wait_for_function("window.replay && window.replay.ready", timeout=20_000)
        yield visit
    finally:
        page.close()


def screenshot(visit: Visit, t: float, path: Path, follow: str = "all") -> Path:
    """The page at time ``t`` (view ``follow``: "all" or a vehicle) as a PNG at ``path``."""
    visit.page.evaluate("([t, follow]) => { replay.pause(); replay.setFollow(follow); replay.seek(t); }", [t, follow])
    path.parent.mkdir(parents=True, exist_ok=True)
    visit.page.screenshot(path=str(path), full_page=True)
    return path
