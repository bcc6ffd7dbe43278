"""The dojo's D415-like RGB-D camera: intrinsics, pose, the VTK renderer and the depth-noise model.

Frames: W world (z up), C the camera's optical frame (Drake's convention: +z along the optical axis,
+x image right, +y image down). Metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from fruitninja.perception.config import CameraConfig

RENDERER_NAME = "fruitninja_vtk"
"""Name of the VTK render engine the camera draws with."""

BACKGROUND_RGB = (0.8, 0.9, 1.0)
"""Sky colour behind the dojo (0–1): pale, so it never passes the fruit's saturation threshold."""


PRINCIPAL_POINT_OFFSET_PX = -0.5
"""Calibration of Drake 1.51's VTK camera: the ray through pixel (u, v) meets the image plane at
((u − cx − offset)/fx, ...) with (cx, cy) from ``CameraInfo``. Measured on rendered spheres (without it,
centres come out half a pixel off, 4 mm at 4 m); like calibrating a real camera's principal point."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an image: focal lengths and principal point in pixels, size in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def from_config(config: CameraConfig) -> Intrinsics:
        """The intrinsics of the images the configured camera renders (calibrated, see
        ``PRINCIPAL_POINT_OFFSET_PX``)."""
        info = camera_info(config)
        return Intrinsics(info.width(), info.height(), info.focal_x(), info.focal_y(),
                          info.center_x() + PRINCIPAL_POINT_OFFSET_PX,
                          info.center_y() + PRINCIPAL_POINT_OFFSET_PX)


def camera_info(config: CameraConfig) -> CameraInfo:
    """Drake ``CameraInfo`` of the configured resolution and vertical field of view."""
    return CameraInfo(config.width, config.height, np.deg2rad(config.fov_y_deg))


def camera_pose_W(config: CameraConfig) -> RigidTransform:
    """Pose X_WC of the camera's optical frame in W."""
    return RigidTransform(RollPitchYaw(np.deg2rad(config.rpy_deg)), np.asarray(config.position_W, float))


def add_renderer(scene_graph: SceneGraph) -> None:
    """Give ``scene_graph`` the VTK render engine, once.

    Geometries registered earlier with the perception role (every SDF visual) are registered with the
    new engine too, so this may run after the dojo was parsed.
    """
    if scene_graph.HasRenderer(RENDERER_NAME):
        return
    params = RenderEngineVtkParams(default_clear_color=list(BACKGROUND_RGB))
    scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(params))


def add_rgbd_camera(builder: DiagramBuilder, scene_graph: SceneGraph, config: CameraConfig,
                    name: str = "camera") -> RgbdSensor:
    """Add a fixed RGB-D camera (colour ImageRgba8U and depth ImageDepth32F in m) posed in W.

    The sensor renders whenever its outputs are evaluated; the perception system samples it at the
    camera rate. Its query input is connected to ``scene_graph``.
    """
    add_renderer(scene_graph)
    core = RenderCameraCore(RENDERER_NAME, camera_info(config),
                            ClippingRange(0.5 * config.depth_range_m[0], 2.0 * config.depth_range_m[1]),
                            RigidTransform())
    sensor = builder.AddNamedSystem(name, RgbdSensor(
        scene_graph.world_frame_id(), camera_pose_W(config), ColorRenderCamera(core, False),
        DepthRenderCamera(core, DepthRange(*config.depth_range_m))))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def depth_noise_rms(depth_m: np.ndarray, intrinsics: Intrinsics, config: CameraConfig) -> np.ndarray:
    """RMS depth error (m) of a D415-like stereo camera at depth ``depth_m`` (m): Z² · s / (f_px · B)."""
    return depth_m**2 * config.depth_noise_subpixel / (intrinsics.fx * config.stereo_baseline_m)


def add_depth_noise(depth_m: np.ndarray, intrinsics: Intrinsics, config: CameraConfig,
                    rng: np.random.Generator) -> np.ndarray:
    """A copy of ``depth_m`` with independent Gaussian noise of ``depth_noise_rms`` on every finite pixel."""
    noisy = np.array(depth_m, dtype=np.float32, copy=True)
    finite = np.isfinite(noisy)
    z = noisy[finite]
    noise = rng.standard_normal(z.shape) * depth_noise_rms(z, intrinsics, config)
    noisy[finite] = z + noise.astype(np.float32)
    return noisy
