"""Scenario sections for the camera and the perception pipeline."""


from collections.abc import Callable
from dataclasses import dataclass, field

DETECTOR_NAMES = ("sphere", "paper")


@dataclass
class CameraConfig:
    """A D415-like RGB-D camera looking down on the dojo (pose in W: metres, degrees roll-pitch-yaw).

    The default pose looks straight down from 5 m above the launch line: the fruit rises from z = -3 m
    (8 m from the camera) to a peak that may reach 4 m, so the camera must sit above every flight's
    apex. Image right is +y of W (the 65° axis covers the launches' ±2 m spread), image down is +x.
    """

    width: int = 640
    height: int = 480
    rate_hz: float = 30.0
    # Vertical field of view (deg); with 640×480 this gives the D415's 65° horizontal depth field of view.
    fov_y_deg: float = 50.0
    position_W: list[float] = field(default_factory=lambda: [0.9, 0.0, 5.0])
    rpy_deg: list[float] = field(default_factory=lambda: [180.0, 0.0, 90.0])
    depth_range_m: list[float] = field(default_factory=lambda: [0.3, 10.0])
    # D415-like depth noise: RMS(Z) = Z² · subpixel / (f_px · baseline), independent per pixel.
    depth_noise: bool = False
    depth_noise_subpixel: float = 0.08
    stereo_baseline_m: float = 0.055


@dataclass
class PerceptionConfig:
    """How the planner learns where the fruit is, and the detector's and tracker's knobs."""

    # True: the planner is handed the fruit's true launch state (the paper's solver study).
    oracle: bool = False
    method: str = "sphere"
    # Sphere detector: a pixel is fruit when saturated and bright enough and not the arm's orange paint.
    min_saturation: float = 0.35
    min_value: float = 0.12
    robot_hues_deg: list[float] = field(default_factory=lambda: [24.0])
    robot_hue_tolerance_deg: float = 4.0
    # Blobs with fewer pixels are ignored (too little surface for a fit).
    min_blob_pixels: int = 12
    # Paper detector: per-channel RGB half-width of the colour window (0–255).
    paper_threshold_rgb: list[float] = field(default_factory=lambda: [50.0, 50.0, 50.0])
    # Tracker: published after this many observations; dropped after this long unseen (s).
    min_observations: int = 3
    max_coast_s: float = 0.3
    # Association gate around a track's predicted position (m), widened by its uncertainty, and the
    # fastest fruit a new track's second observation may imply (m/s).
    gate_m: float = 0.1
    max_speed_mps: float = 20.0


def validate_perception(camera: CameraConfig, perception: PerceptionConfig,
                        check: Callable[[bool, str, str, object], None]) -> None:
    """Check the camera and perception sections; ``check(ok, field, accepted, value)`` raises."""
    check(16 <= camera.width <= 4096, "camera.width", "in [16, 4096]", camera.width)
    check(16 <= camera.height <= 4096, "camera.height", "in [16, 4096]", camera.height)
    check(0.5 <= camera.rate_hz <= 240.0, "camera.rate_hz", "in [0.5, 240]", camera.rate_hz)
    check(5.0 <= camera.fov_y_deg <= 150.0, "camera.fov_y_deg", "in [5, 150]", camera.fov_y_deg)
    check(len(camera.position_W) == 3, "camera.position_W", "3 numbers", camera.position_W)
    check(len(camera.rpy_deg) == 3, "camera.rpy_deg", "3 numbers", camera.rpy_deg)
    check(len(camera.depth_range_m) == 2 and 0 < camera.depth_range_m[0] < camera.depth_range_m[1],
          "camera.depth_range_m", "[near, far] with 0 < near < far", camera.depth_range_m)
    check(0.0 < camera.depth_noise_subpixel <= 2.0, "camera.depth_noise_subpixel", "in (0, 2]",
          camera.depth_noise_subpixel)
    check(0.005 <= camera.stereo_baseline_m <= 1.0, "camera.stereo_baseline_m", "in [0.005, 1]",
          camera.stereo_baseline_m)
    check(perception.method in DETECTOR_NAMES, "perception.method", f"one of {', '.join(DETECTOR_NAMES)}",
          perception.method)
    check(0.0 <= perception.min_saturation < 1.0, "perception.min_saturation", "in [0, 1)",
          perception.min_saturation)
    check(0.0 <= perception.min_value < 1.0, "perception.min_value", "in [0, 1)", perception.min_value)
    check(0.0 <= perception.robot_hue_tolerance_deg <= 90.0, "perception.robot_hue_tolerance_deg",
          "in [0, 90]", perception.robot_hue_tolerance_deg)
    check(3 <= perception.min_blob_pixels <= 100000, "perception.min_blob_pixels", "in [3, 100000]",
          perception.min_blob_pixels)
    thresholds = perception.paper_threshold_rgb
    check(len(thresholds) == 3 and all(0 <= x <= 255 for x in thresholds),
          "perception.paper_threshold_rgb", "3 numbers in [0, 255]", perception.paper_threshold_rgb)
    check(3 <= perception.min_observations <= 1000, "perception.min_observations", "in [3, 1000]",
          perception.min_observations)
    check(0.0 < perception.max_coast_s <= 10.0, "perception.max_coast_s", "in (0, 10]",
          perception.max_coast_s)
    check(0.0 < perception.gate_m <= 5.0, "perception.gate_m", "in (0, 5]", perception.gate_m)
    check(0.0 < perception.max_speed_mps <= 100.0, "perception.max_speed_mps", "in (0, 100]",
          perception.max_speed_mps)
