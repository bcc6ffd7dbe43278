"""Scenario sections for the cameras and the perception pipeline.

Each field declares what it accepts beside it (``fruitninja.validation.setting``); ``validate_perception``
adds the checks that relate several fields (the rig's size, unique camera names).
"""


from collections.abc import Callable
from dataclasses import dataclass

from fruitninja.validation import setting

DETECTOR_NAMES = ("sphere", "paper")

MAX_CAMERAS = 8
"""Most cameras one rig may have (each renders every frame)."""


@dataclass
class CameraConfig:
    """A D415-like RGB-D camera (pose in W: metres, degrees roll-pitch-yaw).

    The default is the paper's camera: straight down from 5 m above the launch line. The fruit rises from
    z = -3 m (8 m from the camera) to a peak that may reach 4 m, so the camera must sit above every flight's
    apex. Image right is +y of W (the 65° axis covers the launches' ±2 m spread), image down is +x.

    Depth carries the D415's stereo noise unless ``ideal``: RMS(Z) = Z² · subpixel / (f_px · baseline),
    independent per pixel, drawn from the scenario's seed.
    """

    # Names the camera in results (unique within the rig).
    name: str = "top"
    width: int = setting(640, "[16, 4096]")
    height: int = setting(480, "[16, 4096]")
    rate_hz: float = setting(30.0, "[0.5, 240]")
    # Vertical field of view (deg); with 640×480 this gives the D415's 65° horizontal depth field of view.
    fov_y_deg: float = setting(50.0, "[5, 150]")
    position_W: list[float] = setting([0.9, 0.0, 5.0], "[-20, 20]", length=3)
    rpy_deg: list[float] = setting([180.0, 0.0, 90.0], "[-360, 360]", length=3)
    # Nearest and farthest depth the camera measures (m).
    depth_range_m: list[float] = setting([0.3, 10.0], "(0, 100]", strict_pair=True)
    # True: exact depth, no stereo noise (a camera no real D415 matches).
    ideal: bool = False
    depth_noise_subpixel: float = setting(0.08, "(0, 2]")
    stereo_baseline_m: float = setting(0.055, "[0.005, 1]")
    # True: render every pixel of every frame. False: render only the window of the image where a launched
    # object can appear (it always holds the image centre, as Drake's cameras require); the rest shows only
    # the arm and the sky, which the detector never reports. Same detections, a fraction of the rendering.
    full_frame: bool = False


def default_cameras() -> list[CameraConfig]:
    """The default rig: the paper's top camera alone."""
    return [CameraConfig()]


@dataclass
class PerceptionConfig:
    """How the planner learns where the fruit is, and the detector's and tracker's knobs."""

    # True: the planner is handed the fruit's true launch state (the paper's solver study).
    oracle: bool = False
    method: str = setting("sphere", choices=DETECTOR_NAMES)
    # Sphere detector: a pixel is fruit when saturated and bright enough and not the arm's orange paint.
    min_saturation: float = setting(0.35, "[0, 1)")
    min_value: float = setting(0.12, "[0, 1)")
    robot_hues_deg: list[float] = setting([24.0], "[0, 360]", max_length=36)
    robot_hue_tolerance_deg: float = setting(4.0, "[0, 90]")
    # A pixel may be a bomb's when this dark (value, 0–1) and unsaturated (saturation below the second).
    bomb_max_value: float = setting(0.15, "[0, 1)")
    bomb_max_saturation: float = setting(0.45, "[0, 1)")
    # Blobs with fewer pixels are ignored (too little surface for a fit).
    min_blob_pixels: int = setting(12, "[3, 100000]")
    # Paper detector: per-channel RGB half-width of the colour window (0–255).
    paper_threshold_rgb: list[float] = setting([50.0, 50.0, 50.0], "[0, 255]", length=3)
    # Tracker: published after this many observations; dropped after this long unseen (s).
    min_observations: int = setting(3, "[3, 1000]")
    max_coast_s: float = setting(0.3, "(0, 10]")
    # A track whose prediction lies outside every camera's view (a fruit rising above the top camera's
    # field) cannot be seen there: unseen, it coasts on that prediction, still published, up to this long
    # (s); only the frames that could have seen it count towards ``max_coast_s``.
    max_coast_out_of_view_s: float = setting(1.5, "(0, 10]")
    # Association gate around a track's predicted position (m), widened by its uncertainty, and the
    # fastest fruit a new track's second observation may imply (m/s).
    gate_m: float = setting(0.1, "(0, 5]")
    max_speed_mps: float = setting(20.0, "(0, 100]")
    # The flight fit leaves out an observation farther than this many standard deviations from it (a blob
    # half hidden by the blade, a wrong association), so one bad frame cannot throw a track off.
    outlier_sigmas: float = setting(4.0, "[2, 100]")
    # A prediction from a frame taken at sim time t is available at t + latency_s: a fixed budget for
    # detection and tracking charged in simulated time, so results do not depend on machine load.
    latency_s: float = setting(0.02, "[0, 1]")
    # Opt-in: charge each frame's measured wall-clock detection and tracking time instead.
    measured_latency: bool = False
    # After a cut, the tracks of the pieces are not published as fruit to plan for unless this is true.
    cut_pieces: bool = False


def validate_perception(cameras: list[CameraConfig], perception: PerceptionConfig,
                        check: Callable[[bool, str, str, object], None]) -> None:
    """The checks that relate fields: the rig's size and unique, non-empty camera names.

    ``check(ok, field, accepted, value)`` raises. Each field's own range is declared beside it.
    """
    check(1 <= len(cameras) <= MAX_CAMERAS, "cameras", f"a list of 1 to {MAX_CAMERAS} cameras",
          f"{len(cameras)} cameras")
    names = [camera.name for camera in cameras]
    for index, camera in enumerate(cameras):
        check(bool(camera.name.strip()) and len(camera.name) <= 40, f"cameras[{index}].name",
              "a name of 1 to 40 characters", camera.name)
        check(camera.name not in names[:index], f"cameras[{index}].name",
              "unique within the rig (give each camera its own name)", camera.name)
