"""Headless Chromium for the tests that look at a page as a person would (skipped where it is absent)."""

from __future__ import annotations

import contextlib
import html
import json
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--run-all-compositor-stages-before-draw")
"""``--run-all-compositor-stages-before-draw``: without it, a WebGL replay's ``--screenshot`` hung (never
written, the browser never exiting) in 4 of 22 runs here on 2026-12-25; with it, in none of 36 (Chromium 150,
the same 2.3 MB episode page; the screenshots the same, pixel for pixel)."""

needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")

HANG_TIMEOUT_S = 45.0
"""A page renders in a few seconds here; a Chromium still running after this long has hung."""

ATTEMPTS = 4
"""Runs of Chromium a test makes before a hang fails it (a hung run had drawn its WebGL frames and never
wrote its screenshot; by hand on 2026-12-25, hangs came several in a row)."""


def run_chromium(arguments: list[str], scratch: Path, text: bool = False) -> subprocess.CompletedProcess:
    """Run headless Chromium (``FLAGS`` plus ``arguments``) with a fresh profile under ``scratch``.

    Headless Chromium used to hang here now and then (see ``FLAGS``), the same page rendering in seconds the
    next time: a run that still outlasts ``HANG_TIMEOUT_S`` is stopped with all its processes (its own
    session) and tried again with a new profile, up to ``ATTEMPTS`` runs in all.
    """
    for attempt in range(1, ATTEMPTS + 1):
        profile = scratch / f"chromium-profile-{attempt}"
        with subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *arguments], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=text, start_new_session=True) as process:
            try:
                stdout, stderr = process.communicate(timeout=HANG_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                _stop_session(process)
                if attempt == ATTEMPTS:
                    raise
                continue
        completed = subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)
        completed.check_returncode()
        return completed
    raise AssertionError("unreachable")


def _stop_session(process: subprocess.Popen) -> None:
    """Kill ``process`` and every process of its session (Chromium's renderer and GPU helpers), then reap it."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
    process.communicate()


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
