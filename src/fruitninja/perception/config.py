"""Scenario sections for the camera and the perception pipeline."""


from collections.abc import Callable
from dataclasses import dataclass, field

DETECTOR_NAMES = ("sphere", "paper")


@dataclass
class CameraConfig:
    """A D415-like RGB-D camera looking down on the dojo (pose in W: metres, degrees roll-pitch-yaw)."""

    width: int = 640
    height: int = 480
    rate_hz: float = 30.0
    # Vertical field of view (deg); the D415's depth field of view is about 65° × 40°.
    fov_y_deg: float = 50.0
    position_W: list[float] = field(default_factory=lambda: [0.6, 0.0, 3.0])
    rpy_deg: list[float] = field(default_factory=lambda: [180.0, 0.0, 90.0])
    depth_range_m: list[float] = field(default_factory=lambda: [0.3, 10.0])
    depth_noise: bool = False


@dataclass
class PerceptionConfig:
    """How the planner learns where the fruit is."""

    # True: the planner is handed the fruit's true launch state (the paper's solver study).
    oracle: bool = True
    method: str = "sphere"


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
    check(perception.method in DETECTOR_NAMES, "perception.method", f"one of {', '.join(DETECTOR_NAMES)}",
          perception.method)
