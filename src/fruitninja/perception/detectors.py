"""Fruit detectors: from one RGB-D image to fruit centres in W.

A detector is called as ``detector(rgb, depth, intrinsics, X_WC) -> list[Detection]`` with ``rgb`` an
(H, W, 3 or 4) uint8 image, ``depth`` an (H, W) float32 image in metres along the optical axis (inf where
nothing is seen), the camera's ``Intrinsics`` and its pose ``X_WC`` in W. Two methods:

The colour image may be RGB or RGBA (what Drake renders).

* ``paper`` (§III.5–III.6 of the paper): one RGB window per fruit colour; x, y of the centre are the
  mean of the window's points, z is the height of the point with the largest depth (on a sphere seen
  from above, the silhouette lies at the centre's height). Needs a unique colour per fruit.
* ``sphere`` (default): every saturated pixel that is not the arm's paint is fruit; depth
  discontinuities and an area test separate touching fruit, connected components give blobs, and a
  sphere of the known radius is fitted to each blob's 3-D points by Gauss–Newton, all blobs at once
  (per-blob sums through ``numpy.bincount``). The visible cap's mean lies about 2r/3 in front of the
  centre; the known-radius fit removes that bias.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from pydrake.math import RigidTransform

from fruitninja.perception.camera import Intrinsics
from fruitninja.perception.config import PerceptionConfig

GAUSS_NEWTON_ITERATIONS = 4
"""Iterations of the known-radius sphere fit; it starts within a few mm, so four are plenty."""

SPLIT_AREA_RATIO = 1.6
"""A blob this many times larger than one fruit's disc at its distance holds several fruit."""

MIN_COVERAGE = 0.2
"""Blobs showing less of a fruit than this (and not cut by the image border) are not trusted: slivers
beside the katana, stray patches on the arm."""

CENTRE_SIGMA_FLOOR_M = 3e-4
"""Least standard deviation given to a detected centre (m): mesh facets and pixel quantisation."""


@dataclass(frozen=True)
class Detection:
    """One fruit seen in one image.

    ``center_W``: estimated centre in W (m); ``sigma_m``: its standard deviation per axis (m);
    ``pixels``: blob size; ``coverage``: pixels over the pixels of a whole fruit's disc at that
    distance (about 1 for a fully visible fruit, less when partly hidden or cut); ``rms_m``: RMS
    distance of the blob's points from the fitted sphere (m); ``on_border``: the blob touches the
    image border (partly out of view).
    """

    center_W: np.ndarray
    sigma_m: float
    pixels: int
    coverage: float
    rms_m: float
    on_border: bool


Detector = Callable[[np.ndarray, np.ndarray, Intrinsics, RigidTransform], list[Detection]]


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


class _Rays:
    """Normalised image coordinates ((u − cx)/fx, (v − cy)/fy) of every pixel, cached per intrinsics."""

    def __init__(self) -> None:
        self._key: Intrinsics | None = None
        self._xn = self._yn = np.zeros(0)

    def get(self, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        if self._key != k:
            self._xn = ((np.arange(k.width) - k.cx) / k.fx).astype(np.float64)
            self._yn = ((np.arange(k.height) - k.cy) / k.fy).astype(np.float64)
            self._key = k
        return self._xn, self._yn


_PAIR_ROWS = np.array([0, 0, 0, 1, 1, 2])
_PAIR_COLS = np.array([0, 1, 2, 1, 2, 2])


class _BlobSums:
    """Per-blob sums over pixels sorted by blob (``numpy.add.reduceat``: one pass for many columns)."""

    _PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))

    def __init__(self, blob: np.ndarray, count: int):
        self.starts = np.searchsorted(blob, np.arange(count))
        self.pixels = np.diff(np.append(self.starts, len(blob))).astype(float)

    def __call__(self, values: np.ndarray) -> np.ndarray:
        return np.add.reduceat(values, self.starts, axis=0)

    def normal_equations(self, slope: np.ndarray, residual: np.ndarray,
                         weight: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Σ w g gᵀ (count, 3, 3) and Σ w g e (count, 3) for per-pixel gradients g and residuals e."""
        weighted = slope if weight is None else slope * weight[:, None]
        products = np.concatenate(
            [weighted[:, _PAIR_ROWS] * slope[:, _PAIR_COLS], weighted * residual[:, None]], axis=1)
        totals = self(products)
        normal = np.empty((len(totals), 3, 3))
        for index, (i, j) in enumerate(self._PAIRS):
            normal[:, i, j] = normal[:, j, i] = totals[:, index]
        return normal + 1e-9 * np.eye(3), totals[:, 6:]


def _disc_pixels(k: Intrinsics, radius_m: float, depth_m: np.ndarray, cos_off_axis: np.ndarray) -> np.ndarray:
    """Image area (pixels) of a whole sphere of ``radius_m`` whose centre is at depth ``depth_m`` (m)
    and ``cos_off_axis`` off the optical axis: solid angle π r²/D² over cos³θ per unit image area."""
    return np.pi * k.fx * k.fy * radius_m**2 / (depth_m**2 * cos_off_axis)


def _border_flags(stats: np.ndarray, width: int, height: int) -> np.ndarray:
    x, y = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    w, h = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    return (x == 0) | (y == 0) | (x + w >= width) | (y + h >= height)


class SphereDetector:
    """The default detector: colour-agnostic segmentation and a vectorised known-radius sphere fit.

    ``radius_m`` is the fruit radius (m). ``depth_sigma_per_m2`` (1/m) describes the depth noise the
    images carry, σ(Z) = k·Z² (0 for exact depth): it widens the depth-discontinuity threshold and the
    accepted fit residual.
    """

    def __init__(self, radius_m: float, config: PerceptionConfig, depth_sigma_per_m2: float = 0.0):
        self.radius_m = float(radius_m)
        self.config = config
        self.depth_sigma_per_m2 = float(depth_sigma_per_m2)
        self._rays = _Rays()
        # OpenCV's 8-bit hue is degrees / 2, over [0, 180).
        self._robot_hues = np.asarray(config.robot_hues_deg, float) / 2.0
        self._robot_tolerance = config.robot_hue_tolerance_deg / 2.0

    # -- segmentation ------------------------------------------------------------------------------
    def fruit_mask(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Boolean (H, W) mask of pixels that may be fruit: saturated, lit, finite depth, not the arm,
        and not on the far side of a depth jump (where one fruit hides part of another)."""
        rgb = np.ascontiguousarray(rgb)
        rgb = rgb if rgb.shape[2] == 3 else cv2.cvtColor(rgb, cv2.COLOR_RGBA2RGB)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        mask = cv2.inRange(hsv, (0, 255.0 * self.config.min_saturation, 255.0 * self.config.min_value),
                           (180, 255, 255))
        for robot_hue in self._robot_hues:  # one pass per paint colour of the arm (one by default)
            paint = cv2.inRange(hsv, (robot_hue - self._robot_tolerance, 0, 0),
                                (robot_hue + self._robot_tolerance, 255, 255))
            mask = cv2.bitwise_and(mask, cv2.bitwise_not(paint))
        seen = mask.view(bool) & (depth < np.inf)
        # Inside one sphere, neighbouring depths differ by less than its radius (even at the limb, for
        # pixels much smaller than the fruit); a larger jump is an occluding edge. The minimum filter
        # finds each pixel's nearest neighbour in depth.
        z = np.where(seen, depth, np.float32(np.inf))
        nearest = cv2.erode(z, _CROSS)
        threshold = self.radius_m
        if self.depth_sigma_per_m2 > 0.0:
            threshold = self.radius_m + 4.0 * self.depth_sigma_per_m2 * np.where(seen, depth, 0.0) ** 2
        with np.errstate(invalid="ignore"):
            return seen & ~(z - nearest > threshold)

    # -- detection -----------------------------------------------------------------------------------
    def __call__(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                 X_WC: RigidTransform) -> list[Detection]:
        """Fruit centres in W seen in one RGB-D image (see the module docstring)."""
        depth = np.asarray(depth, dtype=np.float32).reshape(rgb.shape[0], rgb.shape[1])
        mask = self.fruit_mask(rgb, depth)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=4)
        areas = stats[:, cv2.CC_STAT_AREA]
        keep = areas >= self.config.min_blob_pixels
        keep[0] = False  # component 0 is the background
        if not keep.any():
            return []
        compact = np.full(count, -1, dtype=np.int64)
        compact[keep] = np.arange(int(keep.sum()))
        border = _border_flags(stats[keep], rgb.shape[1], rgb.shape[0])

        rows, cols = np.nonzero(mask)
        blob = compact[labels[rows, cols]]
        kept = blob >= 0
        rows, cols, blob = rows[kept], cols[kept], blob[kept]
        xn, yn = self._rays.get(intrinsics)
        z = depth[rows, cols].astype(np.float64)
        points_C = np.column_stack([z * xn[cols], z * yn[rows], z])
        blob, border = self._split_crowded(blob, border, points_C, rows, cols, intrinsics)
        centres, rms, sigma, pixels = self._fit(points_C, blob, len(border))
        centres, rms, sigma, pixels, border = self._merge_fragments(points_C, blob, centres, rms, sigma,
                                                                    pixels, border)
        distance = np.linalg.norm(centres, axis=1)
        coverage = pixels / _disc_pixels(intrinsics, self.radius_m, np.maximum(centres[:, 2], 1e-6),
                                         centres[:, 2] / np.maximum(distance, 1e-9))
        # A sphere's points lie on it; anything else (a cut half's face edge, a stray patch) does not.
        noise = self.depth_sigma_per_m2 * distance**2
        good = (rms <= 0.12 * self.radius_m + 1.5 * noise) & np.isfinite(centres).all(axis=1)
        good &= (coverage >= MIN_COVERAGE) | border
        centres_W = X_WC.multiply(centres[good].T).T
        return [Detection(center_W=c, sigma_m=float(s), pixels=int(n), coverage=float(f), rms_m=float(e),
                          on_border=bool(b))
                for c, s, n, f, e, b in zip(centres_W, sigma[good], pixels[good], coverage[good], rms[good],
                                            border[good], strict=True)]

    def _fit(self, points_C: np.ndarray, blob: np.ndarray, count: int) -> tuple[np.ndarray, ...]:
        """Known-radius least-squares sphere per blob: centres (count, 3) in C (m), RMS residuals (m),
        centre standard deviations (m) and pixel counts. Every blob index below ``count`` must occur."""
        r = self.radius_m
        if np.any(blob[1:] < blob[:-1]):
            order = np.argsort(blob, kind="stable")
            points_C, blob = points_C[order], blob[order]
        sums = _BlobSums(blob, count)
        pixels = sums.pixels
        mean = sums(points_C) / pixels[:, None]
        # The mean of a visible cap sits about 2r/3 in front of the centre, along the viewing ray.
        centres = mean + (2.0 * r / 3.0) * mean / np.linalg.norm(mean, axis=1, keepdims=True)
        for _ in range(GAUSS_NEWTON_ITERATIONS):
            offset = points_C - centres[blob]
            length = np.sqrt(np.einsum("ij,ij->i", offset, offset))
            unit = offset / np.maximum(length, 1e-9)[:, None]
            normal, gradient = sums.normal_equations(unit, length - r, None)
            centres = centres + np.linalg.solve(normal, gradient[:, :, None])[:, :, 0]
        if self.depth_sigma_per_m2 > 0.0:
            centres, normal = self._refine_along_rays(points_C, blob, sums, centres)
        offset = points_C - centres[blob]
        residual = np.sqrt(np.einsum("ij,ij->i", offset, offset)) - r
        rms = np.sqrt(sums(residual * residual) / pixels)
        variance = np.trace(np.linalg.inv(normal), axis1=1, axis2=2) / 3.0 * rms**2
        sigma = np.maximum(np.sqrt(variance), CENTRE_SIGMA_FLOOR_M)
        return centres, rms, sigma, pixels

    def _refine_along_rays(self, points_C: np.ndarray, blob: np.ndarray, sums: _BlobSums,
                           centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Refit with residuals along each pixel's ray (stereo depth noise lies along the ray).

        With noisy depth the radial residual of the plain fit is biased: a point pushed along a ray that
        grazes the sphere lands outside it by about σ² sin²φ / 2r, and the fit pulls the centre towards
        the camera (3 cm at 4 m with the D415 model). Here the residual is measured range minus the
        range where the ray meets the sphere, s = d·c − sqrt(r² − |c|² + (d·c)²); rays near the limb,
        where s is ill-defined, are down-weighted. Returns centres and the normal matrices.
        """
        r = self.radius_m
        ranges = np.linalg.norm(points_C, axis=1)
        rays = points_C / ranges[:, None]
        normal = np.zeros((len(centres), 3, 3))
        for _ in range(GAUSS_NEWTON_ITERATIONS):
            c = centres[blob]
            along = np.einsum("ij,ij->i", rays, c)
            q_squared = r * r - np.einsum("ij,ij->i", c, c) + along**2
            q = np.sqrt(np.maximum(q_squared, (0.2 * r) ** 2))
            weight = np.clip(q_squared / (0.5 * r) ** 2, 0.0, 1.0)
            slope = rays + (c - along[:, None] * rays) / q[:, None]  # d s / d c
            normal, gradient = sums.normal_equations(slope, ranges - (along - q), weight)
            centres = centres + np.linalg.solve(normal, gradient[:, :, None])[:, :, 0]
        return centres, normal

    def _split_crowded(self, blob: np.ndarray, border: np.ndarray, points_C: np.ndarray, rows: np.ndarray,
                       cols: np.ndarray, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Split blobs much larger than one fruit's disc (touching fruit at one depth) by k-means.

        Rare: only the oversized blobs are visited, each once.
        """
        count = len(border)
        pixels = np.bincount(blob, minlength=count).astype(float)
        mean = np.column_stack([np.bincount(blob, points_C[:, i], count) for i in range(3)])
        mean /= np.maximum(pixels, 1.0)[:, None]
        depth = mean[:, 2] + self.radius_m / 3.0
        disc = _disc_pixels(k, self.radius_m, np.maximum(depth, 1e-6),
                            mean[:, 2] / np.maximum(np.linalg.norm(mean, axis=1), 1e-9))
        crowded = np.flatnonzero(pixels > SPLIT_AREA_RATIO * disc)
        if len(crowded) == 0:
            return blob, border
        blob = blob.copy()
        extra_border = []
        for index in crowded:
            members = np.flatnonzero(blob == index)
            parts = int(min(max(round(pixels[index] / disc[index]), 2), 8))
            samples = np.column_stack([cols[members], rows[members]]).astype(np.float32)
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
            cv2.setRNGSeed(0)  # k-means seeds its initial centres: keep reruns identical
            _, assignment, _ = cv2.kmeans(samples, parts, None, criteria, 2, cv2.KMEANS_PP_CENTERS)
            assignment = assignment[:, 0]
            new_labels = np.concatenate([[index], count + len(extra_border) + np.arange(parts - 1)])
            blob[members] = new_labels[assignment]
            extra_border.extend([border[index]] * (parts - 1))
        return blob, np.concatenate([border, np.asarray(extra_border, dtype=bool)])

    def _merge_fragments(self, points_C, blob, centres, rms, sigma, pixels, border):
        """Blobs whose fitted centres lie within one radius are pieces of one fruit (split by the
        katana in front of it): refit them together. Two whole fruit cannot be that close."""
        if len(centres) < 2:
            return centres, rms, sigma, pixels, border
        distance = np.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=2)
        close = distance < self.radius_m
        if close.sum() == len(centres):  # only the diagonal
            return centres, rms, sigma, pixels, border
        # Each blob joins the biggest blob near it.
        owner = np.argmax(np.where(close, pixels[None, :], -1.0), axis=1)
        groups, group_of = np.unique(owner, return_inverse=True)
        merged_border = np.bincount(group_of, border.astype(float), len(groups)) > 0
        # Keep the fits of untouched blobs; refit only the groups that gained a piece.
        members = np.bincount(group_of, minlength=len(groups))
        kept = np.flatnonzero(members[group_of] == 1)
        out = [a[kept] for a in (centres, rms, sigma, pixels)]
        changed = np.flatnonzero(members > 1)
        relabel = np.full(len(groups), -1)
        relabel[changed] = np.arange(len(changed))
        pixel_group = relabel[group_of[blob]]
        chosen = pixel_group >= 0
        refit = self._fit(points_C[chosen], pixel_group[chosen], len(changed))
        order = np.concatenate([group_of[kept], changed])
        merged = [np.concatenate([a, b])[np.argsort(order)] for a, b in zip(out, refit, strict=True)]
        return (*merged, merged_border)


class PaperDetector:
    """The paper's detector (§III.5–III.6): per-colour RGB windows, centroid of the window's points,
    height from the largest depth. ``colors_rgb`` are the fruit colours (0–1), one per fruit."""

    def __init__(self, radius_m: float, config: PerceptionConfig, colors_rgb: Sequence[Sequence[float]]):
        self.radius_m = float(radius_m)
        self.config = config
        self.colors = np.asarray([c[:3] for c in colors_rgb], dtype=float) * 255.0
        self.threshold = np.asarray(config.paper_threshold_rgb, dtype=float)
        self._rays = _Rays()

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                 X_WC: RigidTransform) -> list[Detection]:
        """One detection per colour whose window holds enough pixels (see the module docstring)."""
        depth = np.asarray(depth, dtype=np.float32).reshape(rgb.shape[0], rgb.shape[1])
        image = rgb[..., :3].astype(np.int16)
        finite = np.isfinite(depth)
        xn, yn = self._rays.get(intrinsics)
        detections = []
        for color in self.colors:  # the paper filters the point cloud once per fruit colour
            low, high = color - self.threshold, color + self.threshold
            inside = finite & np.all((image >= low) & (image <= high), axis=2)
            rows, cols = np.nonzero(inside)
            if len(rows) < self.config.min_blob_pixels:
                continue
            z = depth[rows, cols].astype(np.float64)
            points_W = X_WC.multiply(np.vstack([z * xn[cols], z * yn[rows], z])).T
            deepest = int(np.argmax(z))
            centre = np.array([points_W[:, 0].mean(), points_W[:, 1].mean(), points_W[deepest, 2]])
            detections.append(Detection(center_W=centre, sigma_m=0.02, pixels=len(rows),
                                        coverage=float("nan"), rms_m=float("nan"), on_border=False))
        return detections


def make_detector(method: str, radius_m: float, config: PerceptionConfig,
                  colors_rgb: Sequence[Sequence[float]] = (), depth_sigma_per_m2: float = 0.0) -> Detector:
    """The detector named ``method`` ("sphere" or "paper") for fruit of ``radius_m`` (m)."""
    if method == "sphere":
        return SphereDetector(radius_m, config, depth_sigma_per_m2)
    if method == "paper":
        return PaperDetector(radius_m, config, colors_rgb)
    raise ValueError(f"unknown detector {method!r}")
