"""The perception system: camera frames in, ballistic predictions of every tracked object out.

``PerceptionSystem`` has one input ``frame_<i>`` per camera of the rig (a ``CameraFrame``) and an input
``cut_events`` (the ``CutLog``'s), and outputs ``predictions`` (list of ``FruitPrediction`` in W,
``fruit_id`` = track id). Every camera period (1 / ``rate_hz`` s, first at t = 0) an unrestricted update
reads that camera's frame, detects the objects in it and folds them into the one ``BallisticTracker`` all
cameras share; the cut events since the last frame are folded in first, so pieces are known as pieces.

Perception takes simulated time too: the predictions made from a frame taken at t are published at
t + ``perception.latency_s`` (a fixed budget), or, opted in, at t plus the measured wall-clock time of
detection and tracking. Everything lives in the Context (``PerceptionState``, immutable): the tracker, every
publication, and the per-camera costs that ``report`` turns into the episode's figures.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, State

from fruitninja.perception.camera import CameraFrame, CameraView, Intrinsics, camera_pose_W, depth_noise_per_m2
from fruitninja.perception.config import CameraConfig, PerceptionConfig
from fruitninja.perception.detection import Detector, KindModel
from fruitninja.perception.detectors import make_detector
from fruitninja.perception.tracker import BallisticTracker
from fruitninja.planning.types import FruitPrediction
from fruitninja.resources import CollectableLeafSystem


@dataclass(frozen=True)
class Publication:
    """The predictions made from camera ``camera``'s frame at ``frame_time_s``, published at ``available_s``
    (sim times, s)."""

    frame_time_s: float
    available_s: float
    camera: int
    predictions: tuple[FruitPrediction, ...]


@dataclass(frozen=True)
class CameraCost:
    """What one camera's frames cost so far: frames taken and rendered (a frame with no object in view
    renders nothing), pixels rendered, and the wall times (s) of rendering each rendered frame, of deciding
    that the other frames show nothing (in all), and of detection and tracking per frame."""

    frames: int = 0
    rendered: int = 0
    pixels: int = 0
    render_s: tuple[float, ...] = ()
    empty_s: float = 0.0
    detect_s: tuple[float, ...] = ()

    def added(self, frame: CameraFrame, detect_s: float) -> CameraCost:
        if frame.empty:
            return replace(self, frames=self.frames + 1, empty_s=self.empty_s + frame.render_s,
                           detect_s=(*self.detect_s, detect_s))
        return replace(self, frames=self.frames + 1, rendered=self.rendered + 1, pixels=self.pixels + frame.pixels,
                       render_s=(*self.render_s, frame.render_s), detect_s=(*self.detect_s, detect_s))


@dataclass(frozen=True)
class PerceptionState:
    """The perception system's state: the tracker, every publication so far (time order) and each camera's
    cost. Immutable by convention (Drake copies abstract state on every update, and sharing is safe)."""

    tracker: BallisticTracker
    publications: tuple[Publication, ...] = ()
    costs: tuple[CameraCost, ...] = ()

    def __deepcopy__(self, memo):
        return self

    def published_at(self, t: float) -> tuple[FruitPrediction, ...]:
        """The predictions available at sim time ``t`` (s): the latest frame's whose publication is due."""
        best = None
        for publication in reversed(self.publications):
            if publication.available_s <= t + 1e-12 and (best is None or publication.frame_time_s > best.frame_time_s):
                best = publication
            if best is not None and publication.frame_time_s < best.frame_time_s - 1.0:
                break
        return () if best is None else best.predictions


class PerceptionSystem(CollectableLeafSystem):
    """Inputs ``frame_0`` … ``frame_<n-1>`` (``CameraFrame``) and ``cut_events`` (tuple of ``CutEvent``; may be
    left unconnected); output ``predictions`` (see the module docstring).

    ``cameras``: the rig's settings; ``kinds``: the object kinds the images may show (``KindModel``);
    ``colors_rgb``: the fruit colours (0–1), for the paper's detector.
    """

    def __init__(self, cameras: list[CameraConfig], perception: PerceptionConfig, kinds: list[KindModel],
                 colors_rgb: list[tuple[float, ...]] = ()):
        super().__init__()
        self._cameras = list(cameras)
        self._config = perception
        self._detectors: list[Detector] = [
            make_detector(perception.method, kinds, perception, colors_rgb,
                          depth_noise_per_m2(Intrinsics.from_config(camera), camera))
            for camera in cameras]
        self._X_WC = [camera_pose_W(camera) for camera in cameras]
        self._views = [CameraView.from_config(camera) for camera in cameras]
        self._frame_ports = [self.DeclareAbstractInputPort(f"frame_{index}", AbstractValue.Make(object()))
                             for index in range(len(cameras))]
        self._cuts_port = self.DeclareAbstractInputPort("cut_events", AbstractValue.Make(()))
        initial = PerceptionState(BallisticTracker(perception, tuple(kinds)),
                                  costs=tuple(CameraCost() for _ in cameras))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclareAbstractOutputPort(
            "predictions", lambda: AbstractValue.Make([]), self._calc_predictions,
            prerequisites_of_calc={self.time_ticket(), self.abstract_state_ticket(self._state_index)})
        for index, camera in enumerate(cameras):
            self.DeclarePeriodicUnrestrictedUpdateEvent(
                1.0 / camera.rate_hz, 0.0, lambda context, state, index=index: self._update(context, state, index))

    @property
    def cameras(self) -> list[CameraConfig]:
        """The rig's settings."""
        return list(self._cameras)

    def perception_state(self, context: Context) -> PerceptionState:
        """The state held in ``context`` (this system's; read only)."""
        return context.get_abstract_state(self._state_index).get_value()

    def tracker(self, context: Context) -> BallisticTracker:
        """The tracker held in ``context`` (this system's; read only)."""
        return self.perception_state(context).tracker

    def _calc_predictions(self, context: Context, output: AbstractValue) -> None:
        output.set_value(list(self.perception_state(context).published_at(context.get_time())))

    def _update(self, context: Context, state: State, index: int) -> None:
        # Several cameras may take a frame at the same instant: each update starts from what the previous
        # one left in ``state``, not from the context.
        value = state.get_mutable_abstract_state(self._state_index)
        current: PerceptionState = value.get_value()
        frame: CameraFrame = self._frame_ports[index].Eval(context)
        t = frame.time_s  # the time of the world the frame shows (see ``RigCamera``)
        events = self._cuts_port.Eval(context) if self._cuts_port.HasValue(context) else ()
        started = time.perf_counter()
        tracker = current.tracker.fold_cuts(tuple(events))
        detections = [] if frame.empty else self._detectors[index](frame.rgb, frame.depth, frame.intrinsics,
                                                                    frame.X_WC)
        if index:
            detections = [replace(d, camera=index) for d in detections]
        tracker = tracker.update(t, detections, self._rig_sees)
        predictions = tuple(tracker.predictions())
        elapsed = time.perf_counter() - started
        latency = elapsed if self._config.measured_latency else self._config.latency_s
        costs = list(current.costs)
        costs[index] = costs[index].added(frame, elapsed)
        value.set_value(PerceptionState(
            tracker=tracker, publications=(*current.publications, Publication(t, t + latency, index, predictions)),
            costs=tuple(costs)))

    def _rig_sees(self, centre_W: np.ndarray, radius_m: float) -> bool:
        return any(view.sees_sphere(centre_W, radius_m) for view in self._views)

    def report(self, context: Context) -> dict:
        """What perception cost in the episode so far, per camera: frames taken and rendered, the share of
        the image rendered, rendering time (ms: in all, and the median of the rendered frames) and detection
        and tracking time (ms: in all, and the median per frame)."""
        state = self.perception_state(context)
        cameras = {}
        for camera, cost in zip(self._cameras, state.costs, strict=True):
            full = camera.width * camera.height
            cameras[camera.name] = {
                "frames": cost.frames,
                "frames_rendered": cost.rendered,
                "image_share_rendered": round(cost.pixels / (full * cost.frames), 4) if cost.frames else None,
                "render_ms_total": round(1e3 * (sum(cost.render_s) + cost.empty_s), 1),
                "render_ms_median": _median_ms(cost.render_s),
                "detect_ms_total": round(1e3 * sum(cost.detect_s), 1),
                "detect_ms_median": _median_ms(cost.detect_s),
            }
        over = sum(s > self._config.latency_s for cost in state.costs for s in cost.detect_s)
        return {"cameras": cameras, "latency_s": None if self._config.measured_latency else self._config.latency_s,
                "frames_over_latency_budget": None if self._config.measured_latency else over}


def _median_ms(values: tuple[float, ...]) -> float | None:
    return round(1e3 * float(np.median(values)), 3) if values else None

