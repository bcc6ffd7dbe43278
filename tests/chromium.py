"""Headless Chromium for the tests that look at a page as a person would (skipped where it is absent)."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--enable-unsafe-swiftshader", "--use-angle=swiftshader")

needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")

HANG_TIMEOUT_S = 60.0
"""A page renders in a few seconds here; a Chromium still running after this long has hung."""


def run_chromium(arguments: list[str], scratch: Path, text: bool = False) -> subprocess.CompletedProcess:
    """Run headless Chromium (``FLAGS`` plus ``arguments``) with a fresh profile under ``scratch``.

    Headless Chromium now and then hangs on start here (about once in a few dozen runs, with the same page
    rendering in seconds the next time): a run that outlasts ``HANG_TIMEOUT_S`` is tried once more with a
    new profile, and a second hang fails the test.
    """
    for attempt in (1, 2):
        profile = scratch / f"chromium-profile-{attempt}"
        try:
            return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *arguments], check=True,
                                  capture_output=True, text=text, timeout=HANG_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


_PROBE = ("<script>window.addEventListener('load', () => document.body.setAttribute('data-decoded', "
          "JSON.stringify([...document.images].map(i => [i.getAttribute('data-file'), i.complete, "
          "i.naturalWidth, i.naturalHeight]))));</script>")


def decoded_images(page: Path, scratch: Path) -> list[tuple[str, bool, int, int]]:
    """Open a copy of ``page`` in headless Chromium; per image: its data-file, complete, natural size."""
    probe = scratch / f"probe-{page.name}"
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", _PROBE + "</body>"), encoding="utf-8")
    dom = run_chromium(["--virtual-time-budget=5000", "--dump-dom", probe.as_uri()], scratch, text=True).stdout
    found = re.search(r'data-decoded="([^"]*)"', dom)
    assert found, "the page loaded and its images were inspected"
    return [tuple(item) for item in json.loads(html.unescape(found.group(1)))]
