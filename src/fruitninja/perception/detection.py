"""What every detector shares: the ``Detection`` it reports, the ``Detector`` interface, the object kinds it
may see (``KindModel``) and the pixel rays of an image.

A detector is called as ``detector(rgb, depth, intrinsics, X_WC) -> list[Detection]`` with ``rgb`` an
(H, W, 3 or 4) uint8 image (Drake renders RGBA), ``depth`` an (H, W) float32 image in metres along the
optical axis (inf where nothing is seen), the image's ``Intrinsics`` (possibly a window of a larger image)
and the camera's pose ``X_WC`` in W. Frames: W world (z up), C the camera's optical frame (+z along the
optical axis, +x image right, +y image down). Metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import MISSING, dataclass, field, fields
from typing import Protocol

import numpy as np
from pydrake.math import RigidTransform

from fruitninja.perception.camera import Intrinsics


@dataclass(frozen=True)
class KindModel:
    """An object kind as a detector knows it: its name (a catalogue kind), radius (m), the hues of its skin
    (degrees, 0–360; empty when any colour will do) and whether it is a bomb (dark and unsaturated)."""

    name: str
    radius_m: float
    hues_deg: tuple[float, ...] = ()
    is_bomb: bool = False


@dataclass(frozen=True, slots=True)
class Detection:
    """One object seen in one image.

    ``center_W``: estimated centre in W (m); ``covariance_W``: its 3×3 covariance in W (m²), from the fit's
    residuals and geometry (the depth noise lies along the viewing ray, so the covariance is long along it);
    ``pixels``: blob size; ``coverage``: pixels over the pixels of a whole object's disc at that distance
    (about 1 for a fully visible object, less when partly hidden or cut); ``rms_m``: RMS distance of the
    blob's points from the fitted sphere (m); ``on_border``: the blob touches the image border (partly out
    of view). ``kind`` (a ``KindModel`` name, "" when unknown), ``is_bomb`` and ``radius_m`` (the radius the
    centre was fitted with, m) say what the blob was classified as, and ``kind_confidence`` (0–1) how much
    the blob's size says about its kind (low when it is partly hidden or out of view). ``ray_W`` is the unit
    viewing ray from the camera through the centre (W): fitting another radius r' moves the centre by about
    (r' − ``radius_m``) along it. ``camera`` is the index of the camera that saw it.
    """

    center_W: np.ndarray
    covariance_W: np.ndarray
    pixels: int
    coverage: float
    rms_m: float
    on_border: bool
    kind: str = ""
    is_bomb: bool = False
    radius_m: float = math.nan
    kind_confidence: float = 0.0
    ray_W: np.ndarray = field(default_factory=lambda: np.zeros(3))
    camera: int = 0

    @property
    def sigma_m(self) -> float:
        """Standard deviation per axis (m): root of the covariance's mean diagonal."""
        return float(math.sqrt(max(np.trace(self.covariance_W) / 3.0, 0.0)))

    def centre_for_radius(self, radius_m: float) -> np.ndarray:
        """The centre (W, m) a fit with radius ``radius_m`` (m) would have given: the visible cap stays, so the
        centre moves along the viewing ray by the difference of the radii."""
        if not math.isfinite(self.radius_m) or radius_m == self.radius_m:
            return self.center_W
        return self.center_W + (radius_m - self.radius_m) * self.ray_W


_DETECTION_FIELDS = tuple(fields(Detection))
_DETECTION_SETTERS = {f.name: getattr(Detection, f.name).__set__ for f in _DETECTION_FIELDS}
"""Each field's slot setter: a frozen dataclass's ``__init__`` sets its fields through ``object.__setattr__``
one keyword at a time, about 2.5 µs per ``Detection``; the slots' own setters, field by field over a batch,
take a third of that."""


def detections_from_columns(count: int, **columns: Sequence) -> list[Detection]:
    """``count`` detections from one sequence per field (``columns[name][i]`` is detection i's ``name``),
    equal to calling ``Detection(...)`` for each: a detector reporting dozens of objects per image builds
    them this way at a third of the cost. Fields left out take their defaults."""
    unknown = set(columns) - set(_DETECTION_SETTERS)
    if unknown:
        raise TypeError(f"Detection has no field {sorted(unknown)[0]!r}")
    made = [object.__new__(Detection) for _ in range(count)]
    for f in _DETECTION_FIELDS:
        if f.name in columns:
            values = columns[f.name]
            if len(values) != count:
                raise ValueError(f"{len(values)} values of {f.name!r} for {count} detections")
        elif f.default is not MISSING:
            values = [f.default] * count
        elif f.default_factory is not MISSING:
            values = [f.default_factory() for _ in range(count)]
        else:
            raise TypeError(f"detections_from_columns() needs {f.name!r}")
        for _ in map(_DETECTION_SETTERS[f.name], made, values):  # (the setters return None)
            pass
    return made


def isotropic_detection(center_W: Sequence[float], sigma_m: float, **fields) -> Detection:
    """A ``Detection`` at ``center_W`` (m) with standard deviation ``sigma_m`` (m) on every axis; defaults for a
    whole, fully visible fruit unless ``fields`` say otherwise (for tests and synthetic studies)."""
    values = {"pixels": 200, "coverage": 1.0, "rms_m": 0.001, "on_border": False, **fields}
    return Detection(center_W=np.asarray(center_W, float), covariance_W=sigma_m**2 * np.eye(3), **values)


class Detector(Protocol):
    """The detector interface (see the module docstring)."""

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                 X_WC: RigidTransform) -> list[Detection]: ...


class PixelRays:
    """Normalised image coordinates ((u − cx)/fx, (v − cy)/fy) of every column u and row v, cached per
    intrinsics: the ray through pixel (u, v) is (xn[u], yn[v], 1) in C."""

    def __init__(self) -> None:
        self._key: Intrinsics | None = None
        self._xn = self._yn = np.zeros(0)

    def get(self, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """(xn, yn) for the image ``k`` describes (float64)."""
        if self._key != k:
            self._xn = ((np.arange(k.width) - k.cx) / k.fx).astype(np.float64)
            self._yn = ((np.arange(k.height) - k.cy) / k.fy).astype(np.float64)
            self._key = k
        return self._xn, self._yn


def rotate_covariances(covariances_C: np.ndarray, X_WC: RigidTransform) -> np.ndarray:
    """Covariances (n, 3, 3) in C expressed in W: R Σ Rᵀ with R = R_WC."""
    R = X_WC.rotation().matrix()
    return R @ covariances_C @ R.T  # (a three-operand einsum is several times slower)


def hue_deg(rgb: Sequence[float]) -> float:
    """Hue (degrees, 0–360) of an RGB colour (components 0–1), as OpenCV's HSV conversion computes it."""
    r, g, b = (float(c) for c in rgb[:3])
    high, low = max(r, g, b), min(r, g, b)
    if high - low <= 1e-9:
        return 0.0
    if high == r:
        sector = (g - b) / (high - low) % 6.0
    elif high == g:
        sector = (b - r) / (high - low) + 2.0
    else:
        sector = (r - g) / (high - low) + 4.0
    return 60.0 * sector % 360.0
