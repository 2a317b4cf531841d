"""Headless Chromium for the tests: a page's DOM after its scripts ran, and its screenshot.

Chromium is Debian's ``chromium`` (``.ci/run`` installs it). Without it the browser tests
are skipped, except under ``CI=true``, where its absence fails them.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = next(
    (p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None
)
#: Software WebGL (SwiftShader): the CI machines have no GPU.
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--hide-scrollbars",
    "--window-size=1200,800",
    "--virtual-time-budget=5000",
)


def need_chromium() -> str:
    if CHROMIUM is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("headless Chromium is needed under CI=true: apt-get install chromium")
        pytest.skip("headless Chromium is not installed (apt-get install chromium)")
    return CHROMIUM


def _chromium(page: Path, profile: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [need_chromium(), *FLAGS, f"--user-data-dir={profile}", *args, page.resolve().as_uri()],
        capture_output=True,
        text=True,
        timeout=180,
        check=True,
    )


def dom(page: Path, profile: Path) -> str:
    """The page's DOM once loaded, its scripts run."""
    return _chromium(page, profile, "--dump-dom").stdout


def screenshot(page: Path, png: Path, profile: Path) -> np.ndarray:
    """The page as Chromium draws it (RGB in [0, 1], height x width x 3), saved to ``png``."""
    import matplotlib.image

    _chromium(page, profile, f"--screenshot={png}")
    return matplotlib.image.imread(png)[..., :3]


class Elements(HTMLParser):
    """Counts of a DOM's tags, its body's data attributes and its links."""

    def __init__(self, html: str) -> None:
        super().__init__()
        self.tags: dict[str, int] = {}
        self.body: dict[str, str] = {}
        self.links: list[str] = []
        self.feed(html)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags[tag] = self.tags.get(tag, 0) + 1
        a = dict(attrs)
        if tag == "body":
            self.body = {k: v or "" for k, v in a.items() if k.startswith("data-")}
        if tag == "a" and a.get("href"):
            self.links.append(a["href"])


def near(image: np.ndarray, colour: int, tol: float = 0.12) -> int:
    """How many pixels of ``image`` are within ``tol`` of ``colour`` (0xRRGGBB)."""
    rgb = np.array([(colour >> 16) & 255, (colour >> 8) & 255, colour & 255]) / 255.0
    return int((np.abs(image - rgb).max(axis=-1) < tol).sum())
