"""The replay opens in a real browser: headless Chromium renders episode.html with WebGL, no server."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from fruitninja.episode import run, write_outputs
from tests.conftest import oracle_scenario

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_replay_renders_the_arm_and_the_fruit_in_chromium(tmp_path):
    matplotlib_image = pytest.importorskip("matplotlib.image")
    written = write_outputs(run(oracle_scenario("record_replay: true, seed: 3, sim: {duration_s: 1.0}")), tmp_path)
    screenshot = tmp_path / "replay.png"
    subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--enable-unsafe-swiftshader", "--use-angle=swiftshader", f"--user-data-dir={tmp_path / 'profile'}",
         "--window-size=1000,700", "--virtual-time-budget=8000", f"--screenshot={screenshot}",
         written["html"].as_uri()],
        check=True, capture_output=True, timeout=120)
    rgb = matplotlib_image.imread(screenshot)[..., :3]
    red, green, blue = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    kuka_orange = (red > 0.8) & (green > 0.25) & (green < 0.6) & (blue < 0.25)
    fruit_green = (green > 0.45) & (red < 0.4) & (blue < 0.3)
    assert np.count_nonzero(kuka_orange) > 100, "the arm is drawn"
    assert np.count_nonzero(fruit_green) > 20, "the fruit is drawn"
