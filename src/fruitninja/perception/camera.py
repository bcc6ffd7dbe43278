"""The dojo's D415-like RGB-D cameras: intrinsics, poses, the VTK renderer, the depth-noise model, and the
``RigCamera`` system that renders one camera's frames for perception.

Frames: W world (z up), C the camera's optical frame (Drake's convention: +z along the optical axis,
+x image right, +y image down). Metres, seconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    FrameId,
    MakeRenderEngineVtk,
    QueryObject,
    RenderCameraCore,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import Context, DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from fruitninja.perception.config import CameraConfig
from fruitninja.resources import CollectableLeafSystem
from fruitninja.world import held_state_time

RENDERER_NAME = "fruitninja_vtk"
"""Name of the VTK render engine the cameras draw with."""

BACKGROUND_RGB = (0.8, 0.9, 1.0)
"""Sky colour behind the dojo (0–1): pale, so it never passes the fruit's saturation threshold."""

BACKGROUND_RGBA8 = np.array([round(255 * c) for c in BACKGROUND_RGB] + [255], dtype=np.uint8)
"""The sky colour as Drake's VTK renderer writes it into a colour image (RGBA, 0–255)."""

PRINCIPAL_POINT_OFFSET_PX = -0.5
"""Calibration of Drake 1.51's VTK camera: the ray through pixel (u, v) meets the image plane at
((u − cx − offset)/fx, ...) with (cx, cy) from ``CameraInfo``. Measured on rendered spheres (without it,
centres come out half a pixel off, 4 mm at 4 m); like calibrating a real camera's principal point."""

WINDOW_MARGIN_PX = 4
"""Pixels kept around every object's image when a camera renders a window: the renderer's anti-aliasing
reads a pixel's neighbours, so an object's pixels match the full image's only this far from the window's
edge."""

WINDOW_STEP_PX = 32
"""Window sizes are multiples of this (pixels), so that the renderer seldom resizes its buffers."""

FULL_FRAME_SHARE = 0.6
"""A window larger than this share of the image is rendered as the full image (no cheaper)."""

NOISE_STREAM = 0x5EED_CA3E
"""Added to the scenario seed for the depth-noise streams, so they never replay the launch draws."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an image: focal lengths and principal point in pixels, size in pixels.

    An image may be a window of a camera's full image: its pixel (0, 0) is the full image's pixel
    (``u0``, ``v0``), and the full image is ``full_width`` × ``full_height`` (0: this image is the full one).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    u0: int = 0
    v0: int = 0
    full_width: int = 0
    full_height: int = 0

    @staticmethod
    def from_config(config: CameraConfig) -> Intrinsics:
        """The intrinsics of the full images the configured camera renders (calibrated, see
        ``PRINCIPAL_POINT_OFFSET_PX``)."""
        info = camera_info(config)
        return Intrinsics(info.width(), info.height(), info.focal_x(), info.focal_y(),
                          info.center_x() + PRINCIPAL_POINT_OFFSET_PX,
                          info.center_y() + PRINCIPAL_POINT_OFFSET_PX)

    @property
    def image_width(self) -> int:
        """Width of the full image (pixels)."""
        return self.full_width or self.width

    @property
    def image_height(self) -> int:
        """Height of the full image (pixels)."""
        return self.full_height or self.height

    def window(self, u0: int, v0: int, width: int, height: int) -> Intrinsics:
        """The intrinsics of the ``width`` × ``height`` window of this (full) image starting at (u0, v0)."""
        return Intrinsics(width, height, self.fx, self.fy, self.cx - u0, self.cy - v0, u0, v0,
                          self.image_width, self.image_height)


def camera_info(config: CameraConfig) -> CameraInfo:
    """Drake ``CameraInfo`` of the configured resolution and vertical field of view."""
    return CameraInfo(config.width, config.height, np.deg2rad(config.fov_y_deg))


def camera_pose_W(config: CameraConfig) -> RigidTransform:
    """Pose X_WC of the camera's optical frame in W."""
    return RigidTransform(RollPitchYaw(np.deg2rad(config.rpy_deg)), np.asarray(config.position_W, float))


@dataclass(frozen=True)
class CameraView:
    """What one camera of the rig can see: its full image's intrinsics, its pose X_CW (W in the camera's
    optical frame) and its depth range (m)."""

    intrinsics: Intrinsics
    X_CW: RigidTransform
    depth_range_m: tuple[float, float]

    @staticmethod
    def from_config(config: CameraConfig) -> CameraView:
        """The view of the configured camera."""
        return CameraView(Intrinsics.from_config(config), camera_pose_W(config).inverse(),
                          (float(config.depth_range_m[0]), float(config.depth_range_m[1])))

    def image_box(self, centre_W: np.ndarray, radius_m: float) -> tuple[float, float, float, float] | None:
        """Pixel box (u_min, v_min, u_max, v_max) of the full image that holds the image of a sphere (centre
        in W, radius, m): None when the sphere lies out of the depth range, unbounded (±inf) when it reaches
        the camera's plane (no simple bound)."""
        x, y, z = self.X_CW.multiply(np.asarray(centre_W, dtype=float))
        r = radius_m
        near, far = self.depth_range_m
        if z + r < near or z - r > far:
            return None  # nothing of it is measured
        if z - r <= 0.05:
            return -math.inf, -math.inf, math.inf, math.inf
        # X/Z and Y/Z over the sphere's bounding box are extreme at its corners.
        xs = [(x + sx * r) / (z + sz * r) for sx in (-1, 1) for sz in (-1, 1)]
        ys = [(y + sy * r) / (z + sz * r) for sy in (-1, 1) for sz in (-1, 1)]
        k = self.intrinsics
        return k.fx * min(xs) + k.cx, k.fy * min(ys) + k.cy, k.fx * max(xs) + k.cx, k.fy * max(ys) + k.cy

    def overlaps_image(self, box: tuple[float, float, float, float]) -> bool:
        """Whether a pixel box (u_min, v_min, u_max, v_max) reaches into the full image."""
        k = self.intrinsics
        return box[2] >= 0 and box[3] >= 0 and box[0] <= k.width - 1 and box[1] <= k.height - 1

    def sees_sphere(self, centre_W: np.ndarray, radius_m: float) -> bool:
        """Whether any of a sphere (centre in W, radius, m) lies within the image and the depth range: what
        the camera could show of it, occlusion aside."""
        box = self.image_box(centre_W, radius_m)
        return box is not None and self.overlaps_image(box)


def add_renderer(scene_graph: SceneGraph) -> None:
    """Give ``scene_graph`` the VTK render engine, once.

    Geometries registered earlier with the perception role (every SDF visual) are registered with the
    new engine too, so this may run after the dojo was parsed.
    """
    if scene_graph.HasRenderer(RENDERER_NAME):
        return
    params = RenderEngineVtkParams(default_clear_color=list(BACKGROUND_RGB))
    scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(params))


def render_cameras(config: CameraConfig, info: CameraInfo | None = None) -> tuple[ColorRenderCamera,
                                                                                    DepthRenderCamera]:
    """Drake's colour and depth render cameras for ``config`` (or for the image ``info`` describes)."""
    core = RenderCameraCore(RENDERER_NAME, info or camera_info(config),
                            ClippingRange(0.5 * config.depth_range_m[0], 2.0 * config.depth_range_m[1]),
                            RigidTransform())
    return ColorRenderCamera(core, False), DepthRenderCamera(core, DepthRange(*config.depth_range_m))


def add_rgbd_camera(builder: DiagramBuilder, scene_graph: SceneGraph, config: CameraConfig,
                    name: str = "camera") -> RgbdSensor:
    """Add a fixed RGB-D camera (colour ImageRgba8U and depth ImageDepth32F in m, exact) posed in W, whose
    full images render whenever its outputs are evaluated: for images to look at. Its query input is
    connected to ``scene_graph``. (Perception uses ``RigCamera``, which adds the depth noise.)"""
    add_renderer(scene_graph)
    color, depth = render_cameras(config)
    sensor = builder.AddNamedSystem(name, RgbdSensor(scene_graph.world_frame_id(), camera_pose_W(config),
                                                     color, depth))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def depth_noise_rms(depth_m: np.ndarray | float, intrinsics: Intrinsics, config: CameraConfig) -> np.ndarray:
    """RMS depth error (m) of a D415-like stereo camera at depth ``depth_m`` (m): Z² · s / (f_px · B)."""
    return np.asarray(depth_m) ** 2 * config.depth_noise_subpixel / (intrinsics.fx * config.stereo_baseline_m)


def depth_noise_per_m2(intrinsics: Intrinsics, config: CameraConfig) -> float:
    """k (1/m) of the camera's depth noise σ(Z) = k·Z² (0 for an ideal camera)."""
    return 0.0 if config.ideal else float(depth_noise_rms(1.0, intrinsics, config))


def add_depth_noise(depth_m: np.ndarray, intrinsics: Intrinsics, config: CameraConfig,
                    rng: np.random.Generator) -> np.ndarray:
    """A copy of ``depth_m`` with independent Gaussian noise of ``depth_noise_rms`` on every finite pixel."""
    noisy = np.array(depth_m, dtype=np.float32, copy=True)
    finite = np.isfinite(noisy)
    z = noisy[finite]
    noise = rng.standard_normal(z.shape) * depth_noise_rms(z, intrinsics, config)
    noisy[finite] = z + noise.astype(np.float32)
    return noisy


@dataclass(frozen=True)
class CameraFrame:
    """One frame of one camera: colour (H, W, 4) RGBA uint8 and depth (H, W) float32 in m (inf: nothing
    seen; noisy unless the camera is ideal) of the window ``intrinsics`` describes, taken at ``time_s`` (s)
    from ``X_WC``. An ``empty`` frame had no object in view and was not rendered (its images are 0 × 0).

    ``depth_sigma_per_m2`` is k of the depth noise σ = k·Z² (1/m, 0 when ideal); ``render_s`` the wall time of
    rendering and noise (s), ``pixels`` the number rendered.
    """

    camera: int
    time_s: float
    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    X_WC: RigidTransform
    depth_sigma_per_m2: float
    empty: bool
    render_s: float
    pixels: int


@dataclass(frozen=True)
class ObjectFrame:
    """A body that can show up in the images: its scene-graph frame and the radius (m) of a sphere about the
    frame's origin that holds all its geometry."""

    frame_id: FrameId
    bound_radius_m: float


class RigCamera(CollectableLeafSystem):
    """One camera of the rig: input ``query_object`` (the scene graph's), output ``frame`` (a ``CameraFrame``
    rendered at the context's time).

    The frame is stamped with the time of the world it shows (``held_state_time``): between the steps of
    a discrete plant that is the next step, not the moment the frame is taken (up to 0.67 ms later at 30 Hz
    on 1 ms steps, 4 mm of a fruit at 6 m/s). ``plant_time_step_s`` is the plant's step (0: continuous).

    Unless ``config.full_frame``, it renders only the window of its image where one of ``objects`` (every
    launched object's bodies, bounded by spheres) can appear, widened to hold the image centre (Drake's
    cameras need their principal point inside the image); with no object in view it renders nothing. The
    depth noise of frame k (at t = k / rate) is drawn from its own stream of (seed, camera, k), so a frame's
    noise does not depend on which frames were rendered before; the seed is a parameter of the Context
    (``set_noise_seed``).
    """

    def __init__(self, config: CameraConfig, index: int, objects: list[ObjectFrame], world_frame: FrameId,
                 seed: int, plant_time_step_s: float = 0.0):
        super().__init__()
        self._config = config
        self._plant_time_step_s = float(plant_time_step_s)
        self._index = index
        self._objects = list(objects)
        self._world_frame = world_frame
        self._intrinsics = Intrinsics.from_config(config)
        self._info = camera_info(config)
        self._X_WC = camera_pose_W(config)
        self._view = CameraView.from_config(config)
        self._k_noise = depth_noise_per_m2(self._intrinsics, config)
        self._full_cameras = render_cameras(config)
        self._seed_index = self.DeclareAbstractParameter(AbstractValue.Make(int(seed)))
        self._query_port = self.DeclareAbstractInputPort("query_object", AbstractValue.Make(QueryObject()))
        self.DeclareAbstractOutputPort("frame", lambda: AbstractValue.Make(self._empty_frame(0.0, 0.0)),
                                       self._calc_frame)

    @property
    def config(self) -> CameraConfig:
        """The camera's settings."""
        return self._config

    @property
    def intrinsics(self) -> Intrinsics:
        """The intrinsics of the camera's full image."""
        return self._intrinsics

    @property
    def X_WC(self) -> RigidTransform:
        """The camera's pose in W."""
        return self._X_WC

    def set_noise_seed(self, context: Context, seed: int) -> None:
        """Draw the depth noise of the frames simulated in ``context`` (this system's) from ``seed``."""
        context.get_mutable_abstract_parameter(self._seed_index).set_value(int(seed))

    def window(self, query: QueryObject) -> tuple[int, int, int, int] | None:
        """(u0, v0, width, height) of the part of the image to render, or None when no object is in view."""
        k = self._intrinsics
        if self._config.full_frame:
            return 0, 0, k.width, k.height
        boxes = []
        for item in self._objects:
            box = self._view.image_box(query.GetPoseInWorld(item.frame_id).translation(), item.bound_radius_m)
            if box is None:
                continue  # out of the depth range: nothing of it is measured
            if not math.isfinite(box[0]):
                return 0, 0, k.width, k.height  # reaches the camera's plane
            if not self._view.overlaps_image(box):
                continue  # out of the field of view
            boxes.append(box)
        if not boxes:
            return None
        boxes = np.array(boxes)
        centre_u, centre_v = self._info.center_x(), self._info.center_y()
        u_lo = max(0, math.floor(min(boxes[:, 0].min(), centre_u - 1)) - WINDOW_MARGIN_PX)
        v_lo = max(0, math.floor(min(boxes[:, 1].min(), centre_v - 1)) - WINDOW_MARGIN_PX)
        u_hi = min(k.width, math.ceil(max(boxes[:, 2].max(), centre_u + 1)) + 1 + WINDOW_MARGIN_PX)
        v_hi = min(k.height, math.ceil(max(boxes[:, 3].max(), centre_v + 1)) + 1 + WINDOW_MARGIN_PX)
        # Sizes rounded up to a step: consecutive frames mostly share one, and the renderer resizes its
        # buffers only when the size changes.
        width = min(k.width, -(-(u_hi - u_lo) // WINDOW_STEP_PX) * WINDOW_STEP_PX)
        height = min(k.height, -(-(v_hi - v_lo) // WINDOW_STEP_PX) * WINDOW_STEP_PX)
        if width * height > FULL_FRAME_SHARE * k.width * k.height:
            return 0, 0, k.width, k.height
        return min(u_lo, k.width - width), min(v_lo, k.height - height), width, height

    def _empty_frame(self, t: float, render_s: float) -> CameraFrame:
        return CameraFrame(camera=self._index, time_s=t, rgb=np.zeros((0, 0, 4), np.uint8),
                           depth=np.zeros((0, 0), np.float32), intrinsics=self._intrinsics.window(0, 0, 0, 0),
                           X_WC=self._X_WC, depth_sigma_per_m2=self._k_noise, empty=True, render_s=render_s,
                           pixels=0)

    def _calc_frame(self, context: Context, output: AbstractValue) -> None:
        started = time.perf_counter()
        taken = context.get_time()
        t = held_state_time(taken, self._plant_time_step_s)
        query = self._query_port.Eval(context)
        window = self.window(query)
        if window is None:
            output.set_value(self._empty_frame(t, time.perf_counter() - started))
            return
        u0, v0, width, height = window
        k = self._intrinsics
        if (width, height) == (k.width, k.height):
            color_camera, depth_camera = self._full_cameras
        else:
            info = CameraInfo(width, height, self._info.focal_x(), self._info.focal_y(),
                              self._info.center_x() - u0, self._info.center_y() - v0)
            color_camera, depth_camera = render_cameras(self._config, info)
        rgb = np.array(query.RenderColorImage(color_camera, self._world_frame, self._X_WC).data)
        depth = np.array(query.RenderDepthImage(depth_camera, self._world_frame, self._X_WC).data)[:, :, 0]
        if not self._config.ideal:
            frame_index = int(round(taken * self._config.rate_hz))
            seed = context.get_abstract_parameter(self._seed_index).get_value()
            rng = np.random.default_rng([seed, NOISE_STREAM, self._index, frame_index])
            depth = add_depth_noise(depth, k, self._config, rng)
        output.set_value(CameraFrame(
            camera=self._index, time_s=t, rgb=rgb, depth=depth, intrinsics=k.window(u0, v0, width, height),
            X_WC=self._X_WC, depth_sigma_per_m2=self._k_noise, empty=False,
            render_s=time.perf_counter() - started, pixels=width * height))


def add_rig_camera(builder: DiagramBuilder, scene_graph: SceneGraph, config: CameraConfig, index: int,
                   objects: list[ObjectFrame], seed: int, plant_time_step_s: float = 0.0) -> RigCamera:
    """Add camera ``index`` of the rig (named ``camera_<name>``), its query input connected to ``scene_graph``;
    ``plant_time_step_s`` is the step (s) of the plant the scene shows (see ``RigCamera``)."""
    add_renderer(scene_graph)
    camera = builder.AddNamedSystem(f"camera_{config.name}", RigCamera(
        config, index, objects, scene_graph.world_frame_id(), seed, plant_time_step_s))
    builder.Connect(scene_graph.get_query_output_port(), camera.GetInputPort("query_object"))
    return camera
