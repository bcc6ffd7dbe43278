"""The replay opens in a real browser: headless Chromium renders episode.html with WebGL, no server.

The view frames the whole action: the arm, the floor, the launch zone on it, and the tracked fruit's
predicted path while it is tracked (the episode ends with the fruit in flight, so its path is on screen in
the recording's last frame).
"""

from __future__ import annotations

import numpy as np
import pytest

from fruitninja.episode import run, write_outputs
from tests.chromium import needs_chromium, run_chromium
from tests.conftest import oracle_scenario


def screenshot(html, tmp_path) -> np.ndarray:
    """RGB (rows × columns × 3, 0–1) of ``html`` rendered at 1000×700 once its animation has played."""
    matplotlib_image = pytest.importorskip("matplotlib.image")
    picture = tmp_path / "replay.png"
    run_chromium(["--window-size=1000,700", "--virtual-time-budget=8000", f"--screenshot={picture}", html.as_uri()],
                 tmp_path)
    return matplotlib_image.imread(picture)[..., :3]


@needs_chromium
def test_replay_shows_the_arm_the_dojo_and_the_predicted_path_in_chromium(tmp_path):
    # 0.6 s: the fruit is still rising past the arm when the recording ends, its path drawn ahead of it.
    written = write_outputs(run(oracle_scenario("record_replay: true, seed: 3, sim: {duration_s: 0.6}")), tmp_path)
    rgb = screenshot(written["html"], tmp_path)
    red, green, blue = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    kuka_orange = (red > 0.8) & (green > 0.25) & (green < 0.6) & (blue < 0.25)
    fruit_green = (green > 0.45) & (red < 0.4) & (blue < 0.3)
    floor_grey = (np.abs(red - green) < 0.05) & (np.abs(green - blue) < 0.05) & (red > 0.25) & (red < 0.7)
    assert np.count_nonzero(kuka_orange) > 100, "the arm is drawn"
    assert np.count_nonzero(fruit_green) > 20, "the fruit is drawn"
    assert np.count_nonzero(floor_grey[350:]) > 0.3 * floor_grey[350:].size, "the floor fills the lower view"
    # The launch zone: a strip of shaded orange on the floor, well below the arm.
    zone_orange = (red > 0.6) & (red < 0.95) & (green > 0.3) & (green < 0.55) & (blue < 0.2)
    assert np.count_nonzero(zone_orange[450:]) > 2000, "the launch zone is drawn on the floor"
    assert not kuka_orange[450:].any(), "the arm stands above it"
    # The predicted path: a thin green curve reaching far from the fruit (the fruit alone is ~25 px tall).
    green_rows = np.nonzero(fruit_green.any(axis=1))[0]
    assert green_rows.max() - green_rows.min() > 200, "the predicted path is drawn"
