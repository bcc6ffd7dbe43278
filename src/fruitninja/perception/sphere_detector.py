"""The default detector: colour-agnostic segmentation, each blob classified (fruit kind or bomb), and a
vectorised known-radius sphere fit of every blob with its kind's radius.

* Pixels: a fruit pixel is saturated and lit and not the arm's paint; a bomb pixel is dark and unsaturated
  (bombs are black). Either must have a depth and not lie just behind a nearer neighbour (an occluding
  edge, where one object hides part of another). Connected components of each class give blobs.
* Classes: a bomb blob is a bomb. Among fruit kinds (when the scenario mixes them), a blob's kind is the
  one whose radius its silhouette's size implies at its distance, and whose skin hues hold its mean hue.
* Fit: a sphere of the kind's radius is fitted to each blob's 3-D points by Gauss–Newton, all blobs at
  once (per-blob sums through ``numpy.add.reduceat``). The visible cap's mean lies about 2r/3 in front of
  the centre; the known-radius fit removes that bias. With depth noise the fit starts from the pushed-back
  mean and is refined with residuals along the viewing rays (the noise's direction). Each centre comes
  with its covariance, from the fit's residuals and geometry.
* Touching objects: blobs much larger than one disc are split by k-means; blobs whose centres lie within
  one radius (a fruit split by the blade in front of it) are fitted together.

Speed (``fruitninja bench perception``): only the listing of the pixels with a depth touches the whole image
(and the camera renders only the window where objects can be); the sky has no depth, so the colour
conversion and thresholds run on the listed pixels alone, a few percent of the image. Everything after
works on the listed pixels: both classes are labelled in one pass, and the fit starts from the algebraic
sphere fit and so needs a single Gauss–Newton pass for most blobs. Per-blob sums are fused: one
``reduceat`` gives every moment the classification needs (means, roundness, hues), and one per fit step
every product of its normal equations (with the covariance's, on the last step). Per-pixel work arrays are
kept between calls (a fresh array of a few hundred kB costs a page fault per 4 KiB) and updated in place,
and 2-D per-pixel arrays are indexed with ``np.take`` / ``np.compress`` (NumPy's ``[:, index]`` is several
times slower). Past a few dozen objects the reports themselves count: the detections are built from
columns (``detections_from_columns``), not one frozen dataclass constructor call each.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from pydrake.math import RigidTransform

from fruitninja.perception.blobs import BlobSums, PixelRuns, Workspace, norms, ranges, solve, sort_order
from fruitninja.perception.camera import Intrinsics
from fruitninja.perception.config import PerceptionConfig
from fruitninja.perception.detection import Detection, KindModel, PixelRays, detections_from_columns

GAUSS_NEWTON_ITERATIONS = 4
"""Most Gauss–Newton passes of the known-radius sphere fit of exact depth."""

RAY_REFIT_ITERATIONS = 2
"""Steps of the along-ray fit with noisy depth, from the pushed-back mean. Rendered fruit under the D415
model: two steps land where four do (median error 6.3 mm)."""

MIN_RAY_WEIGHT_SHARE = 0.3
"""A blob's along-ray fit must give at least this share of its pixels their weight (the rays meeting its
sphere away from the limb), or the blob is no detection. A cap at the far end of the depth range, or a blob
half hidden, can pull a noisy fit off to where no ray meets the sphere: in one wave episode 9% of the blobs,
16 of them passed as detections with about 1 mm sigma, 0.2–0.3 m from any object, where a newly launched
fruit's track picked one up and drifted off its fruit."""

CONVERGED_STEP_M = 1e-3
"""A blob's sphere fit stops once its centre moved less than this (m, per axis) in one iteration. Without
noise the points lie on the sphere and Gauss–Newton converges quadratically: after a 1 mm step the next
would be a few µm (measured: 0.5 µm after 0.6 mm); with noisy depth all ``GAUSS_NEWTON_ITERATIONS`` run."""

SPLIT_AREA_RATIO = 1.6
"""A blob this many times larger than the largest kind's disc at its distance holds several objects."""

MIN_COVERAGE = 0.2
"""Blobs showing less of an object than this (and not cut by the image border) are not trusted: slivers
beside the katana, stray patches on the arm."""

MIN_BORDER_COVERAGE = 0.3
"""A blob cut by the image border must still show this much of its disc: a sliver's fit says little."""

PARTIAL_COVERAGE = 0.7
"""Below this coverage a detection's covariance grows by (this / coverage)²: rendered fruit cut by the image
border under the D415 model, whose fits are biased by the missing part, then match their errors (squared
Mahalanobis distance 2.7–4 at coverage 0.45–0.83, 10 at 0.2 without it)."""

MIN_BOMB_COVERAGE = 0.45
"""A dark blob must show at least this much of a bomb's disc (unless cut by the image border): the darkest
rim of a shaded fruit is a thin dark ring, never that full."""

MIN_ROUNDNESS = 0.15
"""Least ratio of the smaller to the larger spread (second moment) of a blob's pixels, unless it is cut by
the image border: a whole disc has 1, half a disc 0.28, the katana's handle seen from above 0.02."""

BOMB_MIN_VALUE_8BIT = 5
"""Darkest value (0–255) a bomb pixel may have: below it, 8-bit rounding makes every colour grey (a
fruit's limb would pass for a bomb's)."""

CENTRE_SIGMA_FLOOR_M, CENTRE_SIGMA_FLOOR_PER_RADIUS = 3e-4, 0.007
"""Least standard deviation given to a detected centre on each axis: the larger of 0.3 mm and 0.7% of the
radius (mesh facets, pixel quantisation and the fit's model error, which grow with the object: rendered
0.4 m fruit under the D415 model are 1.5 mm off along the ray where thousands of pixels claim 0.4 mm)."""

SIZE_SIGMA_LOG = 0.12
"""Spread of the log of a whole blob's silhouette radius about its kind's (pixel quantisation of small
discs); kinds are told apart by size within a few of these."""

SILHOUETTE_SIGMA_PX, SILHOUETTE_SIGMA_PER_RADIUS = 0.45, 0.06
"""Standard deviation (per image axis) of the middle of a whole object's silhouette about the image of its
centre, which the fit takes as a prior on the centre's direction: the larger of 0.45 px and 6% of the
disc's radius in pixels. Rendered fruit at 2.5–8 m: 0.15 m fruit (5–15 px radii) 0.43 px as launched
(unturned), RMS 0.67 px along u and 0.50 px along v turned at random; 0.4 m fruit (12–39 px) 1.3–1.8 px."""

SILHOUETTE_EXTENT_TOLERANCE_PX = 2.0
"""A blob is whole when its extent along each image axis is within this (pixels) of the whole ellipse's
(rendered fruit: +0.6 ± 0.6 px along u, +0.8 ± 1.0 px along v)."""

SILHOUETTE_MIN_COVERAGE, SILHOUETTE_MAX_COVERAGE = 0.8, 1.25
"""A blob's silhouette is used for its centre's direction only when it shows this much of a whole disc."""

HUE_TOLERANCE_DEG = 20.0
"""A blob's mean hue matches a kind's skin colour within this (degrees; shading keeps the hue)."""

HUE_MISMATCH_PENALTY = 9.0
"""Score (in squared size sigmas) a kind loses when the blob's hue is none of its skin colours."""


_HUE_ANGLE = np.deg2rad(2.0 * np.arange(256.0))
_HUE_SINE_COSINE = np.stack([np.sin(_HUE_ANGLE), np.cos(_HUE_ANGLE)])
"""Sine and cosine (2, 256) of every 8-bit OpenCV hue (degrees / 2): one table look-up per pixel instead of
both functions."""


def disc_pixels(k: Intrinsics, radius_m: np.ndarray | float, depth_m: np.ndarray,
                cos_off_axis: np.ndarray) -> np.ndarray:
    """Image area (pixels) of a whole sphere of ``radius_m`` whose centre is at depth ``depth_m`` (m)
    and ``cos_off_axis`` off the optical axis: solid angle π r²/D² over cos³θ per unit image area."""
    return np.pi * k.fx * k.fy * np.asarray(radius_m) ** 2 / (depth_m**2 * cos_off_axis)


class _Images:
    """The full-size work images, kept from one image to the next: a fresh full-size array costs a page
    fault per 4 KiB on first touch, about as much as the pass that fills it.

    ``seen`` marks the pixels with a depth. ``depth_map`` (m) is a flat (H + 2) × (W + 2) image, the camera
    image with a one-pixel border, that is all inf between calls: a call writes its pixels' depths and puts
    inf back in the same places (far cheaper than filling the whole map).
    """

    def __init__(self, height: int, width: int):
        self.shape = (height, width)
        self.seen = np.empty((height, width), bool)
        self.depth_map = np.full((height + 2) * (width + 2), np.inf, np.float32)


class _Pixels:
    """Pixels of one class in one image: ``rows``, ``cols``, depth ``z`` (float32, m) and ``hue`` (OpenCV's
    8-bit hue, degrees / 2)."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, z: np.ndarray, hue: np.ndarray):
        self.rows, self.cols, self.z, self.hue = rows, cols, z, hue

    @staticmethod
    def none() -> _Pixels:
        return _Pixels(np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32),
                       np.zeros(0, np.uint8))

    def take(self, selection: np.ndarray) -> _Pixels:
        return _Pixels(self.rows[selection], self.cols[selection], self.z[selection], self.hue[selection])


class _Blobs:
    """The blobs of one image, their pixels sorted by blob: per blob its pixel ``counts``, ``border`` (touches
    the full image's border), ``bomb`` (of the bomb class) and the ``pixels`` themselves."""

    def __init__(self, pixels: _Pixels, counts: np.ndarray, border: np.ndarray, bomb: np.ndarray):
        self.pixels, self.counts, self.border, self.bomb = pixels, counts, border, bomb


class SphereDetector:
    """The default detector (see the module docstring).

    ``kinds`` are the object kinds the images may show (at least one fruit kind; a bomb kind when bombs may
    fly). ``depth_sigma_per_m2`` (1/m) describes the depth noise the images carry, σ(Z) = k·Z² (0 for exact
    depth): it widens the depth-discontinuity threshold and the accepted fit residual, and switches the fit
    to the noise-robust path (pushed-back start, along-ray refit).

    The detector keeps work arrays between calls, so one instance must not be called from two threads
    at once.
    """

    def __init__(self, kinds: Sequence[KindModel], config: PerceptionConfig, depth_sigma_per_m2: float = 0.0):
        self.fruit_kinds = [kind for kind in kinds if not kind.is_bomb]
        bombs = [kind for kind in kinds if kind.is_bomb]
        if not self.fruit_kinds:
            raise ValueError("the sphere detector needs at least one fruit kind")
        self.bomb_kind = bombs[0] if bombs else None
        self.config = config
        self.depth_sigma_per_m2 = float(depth_sigma_per_m2)
        self._fruit_radii = np.array([kind.radius_m for kind in self.fruit_kinds])
        # The skin hues (degrees) of the fruit kinds that have any, kind after kind, where each kind's start.
        self._skinned = np.array([i for i, kind in enumerate(self.fruit_kinds) if kind.hues_deg], dtype=np.intp)
        skins = [np.asarray(self.fruit_kinds[i].hues_deg, dtype=float) for i in self._skinned]
        self._skin_hues = np.concatenate(skins) if skins else np.zeros(0)
        self._skin_hue_starts = np.cumsum([0] + [len(hues) for hues in skins[:-1]]).astype(np.intp)
        radii = [kind.radius_m for kind in kinds]
        self._largest_radius, self._smallest_radius = max(radii), min(radii)
        self._rays = PixelRays()
        self._images: _Images | None = None
        self._work = Workspace()
        # OpenCV's 8-bit hue is degrees / 2, over [0, 180).
        # 8-bit thresholds (HSV channels 0–255, hue unbounded), rounded to whole levels.
        self._saturated_low = (0, int(np.rint(255.0 * config.min_saturation)), int(np.rint(255.0 * config.min_value)))
        self._dark_high = (180, int(np.rint(255.0 * config.bomb_max_saturation)),
                           int(np.rint(255.0 * config.bomb_max_value)))
        tolerance = config.robot_hue_tolerance_deg / 2.0
        self._paint_hues = [(float(np.rint(h / 2.0 - tolerance)), float(np.rint(h / 2.0 + tolerance)))
                            for h in config.robot_hues_deg]

    @property
    def radius_m(self) -> float:
        """The fruit radius (m) when the images show one fruit kind (the first kind's otherwise)."""
        return float(self._fruit_radii[0])

    # -- segmentation ------------------------------------------------------------------------------
    def _class_pixels(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[_Pixels, int]:
        """The fruit pixels in raster order, then the bomb pixels in raster order (see the module docstring),
        and the number of fruit pixels.

        Every object pixel has a depth and the sky has none (inf), so the pixels with a depth are listed
        first (one pass over the depth image) and only their colours are converted to HSV: a few percent
        of the image, where converting and thresholding the whole image cost most of the detector's time
        with few objects in view. The listed pixels are sorted into the two classes by their own hue,
        saturation and value, and the depth jumps are found among all of them at once (a fruit behind a
        bomb is occluded as behind a fruit).
        """
        height, width = depth.shape
        if self._images is None or self._images.shape != (height, width):
            self._images = _Images(height, width)
        seen = np.less(depth, np.inf, out=self._images.seen)  # NaN and inf: no depth
        found = cv2.findNonZero(seen.view(np.uint8))  # (x, y) in raster order
        if found is None:
            return _Pixels.none(), 0
        found = found.reshape(-1, 2)
        cols, rows = found[:, 0], found[:, 1]
        flat = rows.astype(np.intp) * width + cols
        z = depth.reshape(-1)[flat]
        # The listed colours as one image row (a column image costs OpenCV a call per pixel); RGB2HSV reads
        # RGB or RGBA (the alpha channel is ignored) and converts each pixel on its own, as in the full image.
        rgb = np.ascontiguousarray(rgb).reshape(-1, rgb.shape[2])
        colours = rgb.view(np.uint32)[:, 0][flat].view(np.uint8) if rgb.shape[1] == 4 else rgb[flat]
        values = cv2.cvtColor(colours.reshape(1, -1, rgb.shape[1]), cv2.COLOR_RGB2HSV).reshape(-1, 3)
        hue, saturation, value = values[:, 0], values[:, 1], values[:, 2]
        fruit = (saturation >= self._saturated_low[1]) & (value >= self._saturated_low[2])
        for low, high in self._paint_hues:  # one test per paint colour of the arm (one by default)
            fruit &= (hue < low) | (hue > high)
        bomb = np.zeros_like(fruit)
        if self.bomb_kind is not None:
            bomb = (~fruit & (saturation <= self._dark_high[1]) & (value <= self._dark_high[2])
                    & (value >= BOMB_MIN_VALUE_8BIT))
        z[~(fruit | bomb)] = np.inf
        seen = (z < np.inf) & ~self._behind_depth_jump(rows, cols, z)
        fruit_pixels = np.flatnonzero(seen & fruit)
        chosen = np.concatenate([fruit_pixels, np.flatnonzero(seen & bomb)])
        return _Pixels(rows, cols, z, hue).take(chosen), len(fruit_pixels)

    def _behind_depth_jump(self, rows: np.ndarray, cols: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels (boolean) with a 4-neighbour nearer than themselves by more than the smallest radius, for
        pixels at ``rows``, ``cols`` with depths ``z`` (m; inf: not in the set).

        Inside one sphere, neighbouring depths differ by less than its radius (even at the limb, for
        pixels much smaller than the object); a larger jump is an occluding edge, and the far side's pixels
        belong to the object behind. With depth noise the threshold widens by 4σ(Z). The depths go into the
        bordered depth map, and the neighbours are read through shifted views of it, so that one index
        array serves all four.
        """
        z_map = self._images.depth_map
        stride = self._images.shape[1] + 2
        above = rows.astype(np.intp) * stride + (cols + 1)  # each pixel's upper neighbour in the map
        centre = z_map[stride:]
        try:
            centre[above] = z
            nearest = np.minimum(z_map[above], z_map[stride - 1:][above])  # above, left
            np.minimum(nearest, z_map[stride + 1:][above], out=nearest)  # right
            np.minimum(nearest, z_map[2 * stride:][above], out=nearest)  # below
        finally:
            centre[above] = np.inf
        threshold = np.float32(self._smallest_radius)
        if self.depth_sigma_per_m2 > 0.0:
            threshold = threshold + np.float32(4.0 * self.depth_sigma_per_m2) * z**2
        with np.errstate(invalid="ignore"):  # inf − inf off the set
            return z - nearest > threshold

    def fruit_mask(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Boolean (H, W) mask of the pixels that may be fruit or bomb; ``depth`` in m."""
        depth = np.asarray(depth, dtype=np.float32).reshape(rgb.shape[0], rgb.shape[1])
        mask = np.zeros(depth.shape, dtype=bool)
        pixels, _ = self._class_pixels(rgb, depth)
        mask[pixels.rows, pixels.cols] = True
        return mask

    def _blobs(self, pixels: _Pixels, fruit_pixels: int, intrinsics: Intrinsics) -> _Blobs:
        """Connected blobs of each class with at least ``min_blob_pixels`` pixels, for the pixels of
        ``_class_pixels`` (its first ``fruit_pixels`` are fruit, the rest bombs), sorted by blob: the fruit
        blobs, then the bomb blobs, each class's blobs in raster order of their first pixel and each blob's
        pixels in raster order.

        Both classes are labelled in one pass: the bomb pixels are moved below the image by its height and one
        empty row, so that no bomb pixel neighbours a fruit pixel and the listed pixels stay in raster order.
        """
        height = self._images.shape[0]  # of the image the pixels came from
        if len(pixels.z) < self.config.min_blob_pixels:
            return _Blobs(_Pixels.none(), np.zeros(0, np.intp), np.zeros(0, bool), np.zeros(0, bool))
        rows = pixels.rows.copy()
        rows[fruit_pixels:] += height + 1
        runs = PixelRuns(rows, pixels.cols, intrinsics.width)
        component, count = runs.components()
        areas = np.bincount(component, runs.length, count)
        keep = areas >= self.config.min_blob_pixels
        bomb_run = runs.row > height
        row = runs.row - np.where(bomb_run, height + 1, 0)
        k = intrinsics
        touches = ((row + k.v0 == 0) | (row + k.v0 == k.image_height - 1)
                   | (runs.first + k.u0 == 0) | (runs.last + k.u0 == k.image_width - 1))
        border = (np.bincount(component, touches, count) > 0.0)[keep]
        bomb = (np.bincount(component, bomb_run, count) > 0.0)[keep]
        kept = np.flatnonzero(keep[component])
        run_order = kept[np.argsort(component[kept], kind="stable")]
        chosen = pixels.take(ranges(runs.start[run_order], runs.length[run_order]))
        counts = areas[keep].astype(np.intp)
        return _Blobs(chosen, counts, border, bomb)

    # -- detection -----------------------------------------------------------------------------------
    def __call__(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                 X_WC: RigidTransform) -> list[Detection]:
        """Object centres in W seen in one RGB-D image (see the module docstring)."""
        height, width = rgb.shape[0], rgb.shape[1]
        if height == 0 or width == 0:
            return []
        depth = np.asarray(depth, dtype=np.float32).reshape(height, width)
        blobs = self._blobs(*self._class_pixels(rgb, depth), intrinsics)
        pixels, counts, border, bomb = blobs.pixels, blobs.counts, blobs.border, blobs.bomb
        if len(counts) == 0:
            return []
        blob = np.repeat(np.arange(len(counts)), counts)
        sums = BlobSums(counts, self._work)

        # Every per-blob sum the classification needs in one pass: the points (3 rows, for the means), the
        # pixel coordinates and their products (5, for the roundness) and, when kinds are told apart, the
        # hues' sine and cosine (2).
        xn, yn = self._rays.get(intrinsics)
        moments = self._work.get("moments", 10 if len(self.fruit_kinds) > 1 else 8, len(pixels.z))
        points_C = moments[:3]  # (3, pixels), m
        u, v = moments[3], moments[4]
        u[:], v[:] = pixels.cols, pixels.rows
        np.multiply(np.take(xn, pixels.cols), pixels.z, out=points_C[0])
        np.multiply(np.take(yn, pixels.rows), pixels.z, out=points_C[1])
        points_C[2] = pixels.z
        np.multiply(u, u, out=moments[5])
        np.multiply(u, v, out=moments[6])
        np.multiply(v, v, out=moments[7])
        if len(moments) > 8:
            np.take(_HUE_SINE_COSINE, pixels.hue, axis=1, out=moments[8:], mode="clip")
        totals = sums(moments)
        mean = totals[:3] / sums.pixels  # (3, count): each blob's mean point in C (m), for all that follow
        roundness = _roundness(totals[3:8], sums.pixels)
        kind, confidence = self._classify(mean, totals[8:], sums, border, bomb, intrinsics)
        radius = self._radius_of(kind, bomb)
        split, border, bomb, kind, confidence, roundness = self._split_crowded(
            blob, border, bomb, kind, confidence, roundness, mean, sums, pixels, intrinsics)
        if split is not blob:
            blob, sums, mean = split, None, None
            radius = self._radius_of(kind, bomb)
        centres, rms, covariance, npix = self._fit(points_C, blob, radius, border, intrinsics, sums, mean)
        merged = self._merge_fragments(points_C, blob, centres, rms, covariance, npix, border, bomb, kind,
                                       confidence, radius, roundness, intrinsics)
        centres, rms, covariance, npix, border, bomb, kind, confidence, radius, roundness = merged
        distance = np.linalg.norm(centres, axis=1)
        coverage = npix / disc_pixels(intrinsics, radius, np.maximum(centres[:, 2], 1e-6),
                                      np.maximum(centres[:, 2] / np.maximum(distance, 1e-9), 1e-6))
        # A sphere's points lie on it; anything else (a cut half's face edge, a stray patch) does not.
        noise = self.depth_sigma_per_m2 * distance**2
        good = (rms <= 0.12 * radius + 1.5 * noise) & np.isfinite(centres).all(axis=1)
        good &= np.isfinite(covariance).all(axis=(1, 2))
        good &= ((coverage >= np.where(bomb, MIN_BOMB_COVERAGE, MIN_COVERAGE)) & (roundness >= MIN_ROUNDNESS)) | (
            border & (coverage >= MIN_BORDER_COVERAGE))
        # A partial cap's fit is biased by what hides the rest (the image border, the blade): beyond its
        # noise, its centre is as uncertain as the missing share of the disc makes it.
        covariance = covariance * np.maximum(1.0, (PARTIAL_COVERAGE / np.maximum(coverage, 1e-3)) ** 2)[:, None, None]
        # The pose as plain matrices: Drake's multiply costs more per call than the product of 50 points.
        R_WC, p_WC = X_WC.rotation().matrix(), X_WC.translation()
        centres_C = centres[good]
        rays_C = centres_C / np.maximum(distance[good], 1e-9)[:, None]
        bomb_good, kind_good = bomb[good].tolist(), kind[good].tolist()
        names = [self.bomb_kind.name if b else self.fruit_kinds[k].name
                 for b, k in zip(bomb_good, kind_good, strict=True)]
        return detections_from_columns(
            len(names), center_W=list(centres_C @ R_WC.T + p_WC), covariance_W=list(
                R_WC @ covariance[good] @ R_WC.T), pixels=npix[good].astype(int).tolist(),
            coverage=coverage[good].tolist(), rms_m=rms[good].tolist(), on_border=border[good].tolist(), kind=names,
            is_bomb=bomb_good, radius_m=radius[good].tolist(), kind_confidence=confidence[good].tolist(),
            ray_W=list(rays_C @ R_WC.T))

    def _radius_of(self, kind: np.ndarray, bomb: np.ndarray) -> np.ndarray:
        """Radius (m) of each blob's class: its fruit kind's, or the bomb's."""
        radius = self._fruit_radii[np.minimum(kind, len(self._fruit_radii) - 1)]
        if self.bomb_kind is not None:
            radius = np.where(bomb, self.bomb_kind.radius_m, radius)
        return radius

    def _classify(self, mean: np.ndarray, hue_sums: np.ndarray, sums: BlobSums, border: np.ndarray,
                  bomb: np.ndarray, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Each blob's fruit kind (index into ``fruit_kinds``; 0 for bombs) and how sure its size makes it
        (0–1; 1 for bombs and when only one fruit kind may fly), for the blobs' mean points ``mean`` (3, count)
        in C (m) and the sums of their pixels' hues' sines and cosines ``hue_sums`` (2, count; unused with
        one fruit kind).

        The silhouette's area A at the centre's distance gives the radius: a whole sphere of radius r whose
        centre is at depth Z, θ off the axis, covers A = π fx fy r² / (Z² cos θ), and the visible cap's mean
        lies 2r/3 in front of the centre, so with ρ = sqrt(A cos θ / (π fx fy)) and the mean's distance m,
        r = ρ m cos θ / (1 − 2ρ cos θ / 3). The kind scores by the log of its radius against that, and loses
        when the blob's mean hue is none of its skin colours.
        """
        count = len(sums.counts)
        kind = np.zeros(count, dtype=np.intp)
        confidence = np.ones(count)
        if len(self.fruit_kinds) == 1:
            return kind, confidence
        distance = norms(mean)
        cos_off_axis = mean[2] / np.maximum(distance, 1e-9)
        rho = np.sqrt(sums.pixels * cos_off_axis / (np.pi * k.fx * k.fy))
        estimate = rho * distance * cos_off_axis / np.maximum(1.0 - 2.0 * rho * cos_off_axis / 3.0, 1e-3)
        size = (np.log(estimate[:, None] / self._fruit_radii[None, :]) / SIZE_SIGMA_LOG) ** 2
        sine, cosine = hue_sums
        mean_hue = np.rad2deg(np.arctan2(sine, cosine)) % 360.0
        penalty = np.zeros_like(size)
        if len(self._skin_hues):  # every kind's skin hues at once; a kind's gap is the least of its hues'
            gaps = np.abs((mean_hue[:, None] - self._skin_hues[None, :] + 180.0) % 360.0 - 180.0)
            gap = np.minimum.reduceat(gaps, self._skin_hue_starts, axis=1)
            penalty[:, self._skinned] = np.where(gap <= HUE_TOLERANCE_DEG, 0.0, HUE_MISMATCH_PENALTY)
        score = size + penalty
        kind = np.argmin(score, axis=1)
        best = score[np.arange(count), kind]
        confidence = np.exp(-0.5 * size[np.arange(count), kind]) * np.where(border, 0.2, 1.0)
        confidence = np.where(np.isfinite(best), confidence, 0.0)
        return np.where(bomb, 0, kind), np.where(bomb, 1.0, confidence)

    def _fit(self, points_C: np.ndarray, blob: np.ndarray, radius: np.ndarray, border: np.ndarray,
             k: Intrinsics, sums: BlobSums | None = None, mean: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """Least-squares sphere of radius ``radius[i]`` (m) per blob i: centres (count, 3) in C (m), RMS
        residuals (m), centre covariances (count, 3, 3) in C (m²) and pixel counts, for points (3, pixels)
        in C (m) of the image ``k`` describes; ``border`` (count,) flags blobs cut by the image border.

        Every blob index below ``len(radius)`` must occur. ``sums`` may be given when ``blob`` is sorted, and
        with it the blobs' mean points ``mean`` (3, count) in C (m).
        """
        count = len(radius)
        if sums is None:
            if np.any(blob[1:] < blob[:-1]):
                order = sort_order(blob, count)
                points_C, blob = np.take(points_C, order, axis=1), blob[order]
            sums = BlobSums.of(blob, count, self._work)
        pixels = sums.pixels
        if mean is None:
            mean = sums(points_C) / pixels  # (3, count)
        if self.depth_sigma_per_m2 > 0.0:
            # Noise hides the cap's curvature: start from the pushed-back mean and fit along the rays, with the
            # silhouette's middle as a prior on the centre's direction.
            prior = self._silhouette_prior(points_C, sums, mean, radius, border, k)
            centres, covariance, rms = self._refine_along_rays(
                points_C, sums, mean.T + self._pushed_back(mean, radius), radius, prior)
        else:
            # Work relative to each blob's mean: small numbers (a fruit's size), well-conditioned sums, and
            # float32 is precise to 10 nm.
            local = sums.relative(points_C, mean.T, self._work.get("local", 3, points_C.shape[1], np.float32))
            offset_to_centre = self._algebraic_fit(local, sums, mean, radius)
            normal, rms = self._gauss_newton(local, sums, offset_to_centre, CONVERGED_STEP_M, radius)
            centres = mean.T + offset_to_centre
            # σ² (JᵀJ)⁻¹ with σ² from the residuals (n − 3 degrees of freedom).
            dof = np.maximum(pixels - 3.0, 1.0)
            covariance = np.linalg.inv(normal) * (rms**2 * pixels / dof)[:, None, None]
        floor = np.maximum(CENTRE_SIGMA_FLOOR_M, CENTRE_SIGMA_FLOOR_PER_RADIUS * radius)
        covariance = covariance + (floor**2)[:, None, None] * np.eye(3)
        return centres, rms, covariance, pixels

    def _gauss_newton(self, local: np.ndarray, sums: BlobSums, offset_to_centre: np.ndarray,
                      tolerance_m: float, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Known-radius geometric fit by Gauss–Newton, at most ``GAUSS_NEWTON_ITERATIONS`` passes over the
        pixels; a blob whose step fell below ``tolerance_m`` (m, per axis) leaves the later passes.

        ``local``: points (3, pixels) relative to their blob's mean, sorted by blob as ``sums``;
        ``offset_to_centre`` (count, 3): centres relative to the means (m), updated in place; ``radius``
        (count,) m. Returns each blob's normal matrix (count, 3, 3) of its last pass and the RMS residual (m)
        after its last step, to first order (Σe² − bᵀ N⁻¹ b; exact once converged).
        """
        count = len(offset_to_centre)
        normal, rms = np.empty((count, 3, 3)), np.empty(count)
        active, active_local, active_sums = np.arange(count), local, sums
        for _ in range(GAUSS_NEWTON_ITERATIONS):
            offset = active_sums.relative(active_local, offset_to_centre[active],
                                          self._work.get("offset", 3, active_local.shape[1], np.float32))
            length = norms(offset)
            offset /= np.maximum(length, 1e-9)  # the unit vector from the centre: d length / d point
            residual = length - active_sums.spread(radius[active].astype(np.float32))
            normal[active], gradient, squares = active_sums.normal_equations(offset, residual, None)
            step = solve(normal[active], gradient)
            offset_to_centre[active] += step
            rms[active] = np.sqrt(np.maximum(squares - np.einsum("ij,ij->i", step, gradient), 0.0)
                                  / active_sums.pixels)
            moving = np.abs(step).max(axis=1) > tolerance_m  # (NaN stops too)
            if not moving.any():
                break
            if not moving.all():
                active = active[moving]
                active_local = np.compress(active_sums.spread(moving), active_local, axis=1)
                active_sums = active_sums.subset(moving)
        return normal, rms

    @staticmethod
    def _pushed_back(mean: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """Centres relative to the blob means (count, 3), m, for means (3, count) in C: the mean of a visible
        cap sits about 2r/3 in front of the centre, along the viewing ray."""
        return ((2.0 * radius / 3.0) * mean / norms(mean)).T

    def _algebraic_fit(self, local: np.ndarray, sums: BlobSums, mean: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """First guess of the centres relative to the blob means (count, 3), m, from each blob's moments
        (one pass over the pixels). ``local``: points (3, pixels) relative to their blob's mean ``mean``
        (3, count) in C, sorted by blob as ``sums``.

        The free-radius algebraic fit: |q|² = 2 q·a + β is linear in the centre a and β = ρ² − |a|², and
        with q measured from the mean (Σq = 0) it decouples to a = ½ (Σ q qᵀ)⁻¹ Σ |q|² q. Exact for points
        on a sphere; on the rendered meshes it lands about 0.6 mm from the known-radius fit, so one
        Gauss–Newton pass finishes (the next step would be about 1 µm). Where its radius ρ or centre is
        implausible (a flat patch, a partly hidden fruit), the guess is the pushed-back mean.
        """
        n = sums.pixels
        scatter, moment, _ = sums.normal_equations(local, np.einsum("ij,ij->j", local, local), None)
        centre = 0.5 * solve(scatter, moment)
        fitted = np.sqrt(np.trace(scatter, axis1=1, axis2=2) / n + np.einsum("ij,ij->i", centre, centre))
        pushed = self._pushed_back(mean, radius)
        plausible = (np.abs(fitted - radius) < 0.2 * radius) & (np.linalg.norm(centre - pushed, axis=1) < 0.5 * radius)
        return np.where(plausible[:, None], centre, pushed)

    @staticmethod
    def _silhouette_prior(points_C: np.ndarray, sums: BlobSums, mean: np.ndarray, radius: np.ndarray,
                          border: np.ndarray, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Where each whole blob's silhouette says its centre lies: the unit ray (count, 3) in C through the
        middle of its extent in the image, and the information (count,) in 1/m² of the centre's offset across
        that ray (0 for blobs cut by the border or partly hidden).

        The image of a sphere is an ellipse whose middle is the image of the centre (to (r/Z)², negligible),
        and the colour image is exact where the depth is noisy: across the ray, the silhouette knows the
        centre to a fraction of a pixel, far better than a noisy cap's shape does. A blob counts as
        whole when its extent along each image axis is that of the whole ellipse (within
        ``SILHOUETTE_EXTENT_TOLERANCE_PX``; the blade or another object in front shortens it) and it covers
        the ellipse; its extremes, not its mean, place the middle, so a thin occluder across the disc (the
        blade) does not move it.
        """
        normalised = points_C[:2] / points_C[2]  # (xn, yn) per pixel
        (low_x, low_y), (high_x, high_y) = (np.minimum.reduceat(normalised, sums.starts, axis=1),
                                            np.maximum.reduceat(normalised, sums.starts, axis=1))
        middle_x, middle_y = 0.5 * (low_x + high_x), 0.5 * (low_y + high_y)
        extent_x, extent_y = (high_x - low_x) * k.fx + 1.0, (high_y - low_y) * k.fy + 1.0
        ray = np.stack([middle_x, middle_y, np.ones_like(middle_x)], axis=1)
        ray /= np.linalg.norm(ray, axis=1)[:, None]
        distance = norms(mean) + 2.0 * radius / 3.0
        cos_off_axis = ray[:, 2]
        # The ellipse: semi-axis R/cos θ along the image direction away from the principal point, R across it.
        semi = k.fx * radius / np.sqrt(np.maximum(distance**2 - radius**2, 1e-12))
        phi = np.arctan2(middle_y * k.fy, middle_x * k.fx)
        long_axis = semi / cos_off_axis
        expected_x = 2.0 * np.sqrt((long_axis * np.cos(phi)) ** 2 + (semi * np.sin(phi)) ** 2)
        expected_y = 2.0 * np.sqrt((long_axis * np.sin(phi)) ** 2 + (semi * np.cos(phi)) ** 2)
        coverage = sums.pixels / disc_pixels(k, radius, distance * cos_off_axis, cos_off_axis)
        whole = (~border & (coverage > SILHOUETTE_MIN_COVERAGE) & (coverage < SILHOUETTE_MAX_COVERAGE)
                 & (np.abs(extent_x - expected_x) <= SILHOUETTE_EXTENT_TOLERANCE_PX)
                 & (np.abs(extent_y - expected_y) <= SILHOUETTE_EXTENT_TOLERANCE_PX))
        sigma_px = np.maximum(SILHOUETTE_SIGMA_PX, SILHOUETTE_SIGMA_PER_RADIUS * semi)
        sigma_m = sigma_px * distance / np.sqrt(k.fx * k.fy)
        return ray, np.where(whole, 1.0 / sigma_m**2, 0.0)

    def _refine_along_rays(self, points_C: np.ndarray, sums: BlobSums, centres: np.ndarray, radius: np.ndarray,
                           prior: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Refit with residuals along each pixel's ray (stereo depth noise lies along the ray).

        With noisy depth the radial residual of the plain fit is biased: a point pushed along a ray that
        grazes the sphere lands outside it by about σ² sin²φ / 2r, and the fit pulls the centre towards
        the camera (3 cm at 4 m with the D415 model). Here the residual is measured range minus the
        range where the ray meets the sphere, s = d·c − sqrt(r² − |c|² + (d·c)²); rays near the limb,
        where s is ill-defined, are down-weighted. ``prior`` (silhouette ray u and information p per blob)
        adds p·|(I − u uᵀ) c|² to each blob's least squares. Points (3, pixels) in C (m), sorted by blob as
        ``sums``; returns centres (count, 3) in C (m), their covariances (count, 3, 3) and the weighted RMS
        range residual (m). The covariance is the weighted fit's sandwich N⁻¹ (σ² Σ w² g gᵀ + P) N⁻¹, σ² the
        weighted mean square of the range residuals and P the prior's information, taken at the last step's
        start (the step is far smaller than the covariance).
        """
        ray, information = prior
        across = information[:, None, None] * (np.eye(3) - ray[:, :, None] * ray[:, None, :])  # P = p (I − u uᵀ)
        # The per-pixel arrays live in the workspace and are updated in place: made afresh, each (3, pixels)
        # array would cost ~50 page faults, and every temporary is one more pass over memory.
        pixels = points_C.shape[1]
        work = self._work
        owner = sums.spread(np.arange(len(centres)))  # each pixel's blob
        ranges_m = norms(points_C)
        rays = np.divide(points_C, ranges_m, out=work.get("rays", 3, pixels))
        slope, scratch = work.get("slope", 3, pixels), work.get("scratch", 3, pixels)
        along, q_squared, q, weight, residual = work.get("ray_fit", 5, pixels)
        # Per-blob terms are computed per blob and then spread (the same numbers, fewer passes).
        limb = sums.spread((0.2 * radius) ** 2)
        weight_scale = sums.spread(4.0 / (radius * radius))
        for iteration in range(RAY_REFIT_ITERATIONS):
            last = iteration == RAY_REFIT_ITERATIONS - 1
            c = np.take(centres.T, owner, axis=1, out=slope, mode="clip")  # (a "raise" take buffers its out)
            np.einsum("ij,ij->j", rays, c, out=along)
            np.multiply(along, along, out=q_squared)
            q_squared += sums.spread(radius * radius - np.einsum("ij,ij->i", centres, centres))
            np.sqrt(np.maximum(q_squared, limb, out=q), out=q)
            np.clip(np.multiply(q_squared, weight_scale, out=weight), 0.0, 1.0, out=weight)
            c -= np.multiply(along, rays, out=scratch)
            c /= q
            c += rays  # d s / d c
            np.subtract(ranges_m, np.subtract(along, q, out=residual), out=residual)
            sums_of_products = sums.normal_equations(slope, residual, weight, with_spread=last)
            normal, gradient, squares = sums_of_products[:3]
            gradient = gradient - np.einsum("nij,nj->ni", across, centres)
            if last:
                # The covariance needs the inverse anyway: one inversion serves the step too.
                squared_weights, weights = sums_of_products[3:]
                inverse = np.linalg.inv(normal + across)
                centres = centres + np.einsum("nij,nj->ni", inverse, gradient)
            else:
                centres = centres + solve(normal + across, gradient)
        variance = squares / np.maximum(weights - 3.0, 1.0)
        covariance = inverse @ (squared_weights * variance[:, None, None] + across) @ inverse
        rms = np.sqrt(squares / np.maximum(weights, 1e-9))
        # A fit most of whose rays miss its sphere or graze its limb measured nothing: its residuals and
        # covariance would come out near zero, and such a detection would outweigh every good one in a track.
        rms[weights < MIN_RAY_WEIGHT_SHARE * sums.pixels] = np.inf
        return centres, covariance, rms

    def _split_crowded(self, blob: np.ndarray, border: np.ndarray, bomb: np.ndarray, kind: np.ndarray,
                       confidence: np.ndarray, roundness: np.ndarray, mean: np.ndarray, sums: BlobSums,
                       pixels: _Pixels, k: Intrinsics) -> tuple[np.ndarray, ...]:
        """Split blobs much larger than the largest kind's disc (touching objects at one depth) by k-means
        on their pixel coordinates; ``mean`` (3, count): the blobs' mean points in C (m). ``blob`` is sorted
        (as ``sums``); it is returned unchanged (the same
        object) when no blob is crowded, else a relabelled copy with the new parts numbered from
        ``len(border)``; the parts inherit their blob's flags.

        Rare: only the oversized blobs are visited, each once.
        """
        count = len(border)
        mean = mean.T
        r = self._largest_radius
        depth = mean[:, 2] + r / 3.0
        cos_off_axis = np.maximum(mean[:, 2] / np.maximum(np.linalg.norm(mean, axis=1), 1e-9), 1e-6)
        disc = disc_pixels(k, r, np.maximum(depth, 1e-6), cos_off_axis)
        crowded = np.flatnonzero(sums.pixels > SPLIT_AREA_RATIO * disc)
        if len(crowded) == 0:
            return blob, border, bomb, kind, confidence, roundness
        blob = blob.copy()
        parent = []
        for index in crowded:
            members = slice(sums.starts[index], sums.starts[index] + sums.counts[index])
            parts = int(min(max(round(sums.pixels[index] / disc[index]), 2), 8))
            samples = np.column_stack([pixels.cols[members], pixels.rows[members]]).astype(np.float32)
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
            cv2.setRNGSeed(0)  # k-means seeds its initial centres: keep reruns identical
            _, assignment, _ = cv2.kmeans(samples, parts, None, criteria, 2, cv2.KMEANS_PP_CENTERS)
            new_labels = np.concatenate([[index], count + len(parent) + np.arange(parts - 1)])
            blob[members] = new_labels[assignment[:, 0]]
            parent.extend([index] * (parts - 1))
        parent = np.asarray(parent, dtype=np.intp)
        # The parts of a crowded blob are taken as round (their k-means cells are compact).
        roundness = np.concatenate([np.where(np.isin(np.arange(count), crowded), 1.0, roundness),
                                    np.ones(len(parent))])
        return (blob, *(np.concatenate([flags, flags[parent]]) for flags in (border, bomb, kind, confidence)),
                roundness)

    def _merge_fragments(self, points_C, blob, centres, rms, covariance, pixels, border, bomb, kind, confidence,
                         radius, roundness, k):
        """Blobs of one class whose fitted centres lie within the smaller radius are pieces of one object
        (split by the katana in front of it): refit them together with the biggest piece's kind (a merged
        group counts as round). Two whole objects cannot be that close."""
        flags = (border, bomb, kind, confidence, radius, roundness)
        if len(centres) < 2:
            return centres, rms, covariance, pixels, *flags
        # Squared distances between all centres, axis by axis (a (n, n, 3) difference is slow).
        squared = sum((column[:, None] - column[None, :]) ** 2 for column in centres.T)
        close = (squared < np.minimum(radius[:, None], radius[None, :]) ** 2) & (bomb[:, None] == bomb[None, :])
        if close.sum() == len(centres):  # only the diagonal
            return centres, rms, covariance, pixels, *flags
        # Each blob joins the biggest blob near it.
        owner = np.argmax(np.where(close, pixels[None, :], -1.0), axis=1)
        groups, group_of = np.unique(owner, return_inverse=True)
        merged_border = np.bincount(group_of, border.astype(float), len(groups)) > 0
        # Keep the fits of untouched blobs; refit only the groups that gained a piece.
        members = np.bincount(group_of, minlength=len(groups))
        kept = np.flatnonzero(members[group_of] == 1)
        changed = np.flatnonzero(members > 1)
        if len(changed) == 0:  # nothing to merge after all (a failed fit is close to nothing, not even itself)
            return centres, rms, covariance, pixels, *flags
        relabel = np.full(len(groups), -1)
        relabel[changed] = np.arange(len(changed))
        pixel_group = relabel[group_of[blob]]
        chosen = pixel_group >= 0
        refit = self._fit(np.compress(chosen, points_C, axis=1), pixel_group[chosen], radius[groups[changed]],
                          merged_border[changed], k)
        order = np.argsort(np.concatenate([group_of[kept], changed]))
        fits = [np.concatenate([a[kept], b])[order] for a, b in zip((centres, rms, covariance, pixels), refit,
                                                                      strict=True)]
        merged_roundness = np.where(members > 1, 1.0, roundness[groups])
        return (*fits, merged_border, *(f[groups] for f in (bomb, kind, confidence, radius)), merged_roundness)



def _roundness(coordinate_sums: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Per blob: the smaller over the larger eigenvalue of its pixels' 2-D second moments (1: a disc), from
    the sums (5, count) of u, v, u², uv and v² over its ``pixels`` (count,) pixels (u, v: column, row).

    The moments scaled by n², n Σu² − (Σu)² and the like, are whole numbers below 2⁵³ for any blob of an
    image (sums of whole numbers in float64), so they are exact, and the ratio does not depend on the scale.
    """
    su, sv, suu, suv, svv = coordinate_sums
    a, b, c = pixels * suu - su * su, pixels * suv - su * sv, pixels * svv - sv * sv
    half_gap = np.sqrt(0.25 * (a - c) ** 2 + b * b)
    larger, smaller = 0.5 * (a + c) + half_gap, 0.5 * (a + c) - half_gap
    return np.where(larger > 0, smaller / np.maximum(larger, 1e-12), 1.0)
