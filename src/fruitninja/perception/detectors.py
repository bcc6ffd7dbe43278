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
  (per-blob sums through ``numpy.add.reduceat``). The visible cap's mean lies about 2r/3 in front of the
  centre; the known-radius fit removes that bias.

Speed (``fruitninja bench perception``): only the colour conversion, the saturation threshold and the
listing of the saturated pixels touch the whole image. Everything after works on the listed pixels: the
paint and depth tests, the depth-jump filter (through a bordered depth map), the connected components
(over the pixels' horizontal runs) and the fit, which starts from the algebraic sphere fit and so needs a
single Gauss–Newton pass for most blobs. Per-pixel work arrays are kept between calls.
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
"""Most Gauss–Newton passes of the known-radius sphere fit (and the number of the along-ray refit)."""

CONVERGED_STEP_M = 1e-3
"""A blob's sphere fit stops once its centre moved less than this (m, per axis) in one iteration. Without
noise the points lie on the sphere and Gauss–Newton converges quadratically: after a 1 mm step the next
would be a few µm (measured: 0.5 µm after 0.6 mm); with noisy depth all ``GAUSS_NEWTON_ITERATIONS`` run."""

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


class _Rays:
    """Normalised image coordinates ((u − cx)/fx, (v − cy)/fy) of every column u and row v, cached per
    intrinsics: the ray through pixel (u, v) is (xn[u], yn[v], 1) in C."""

    def __init__(self) -> None:
        self._key: Intrinsics | None = None
        self._xn = self._yn = np.zeros(0)

    def get(self, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        if self._key != k:
            self._xn = ((np.arange(k.width) - k.cx) / k.fx).astype(np.float64)
            self._yn = ((np.arange(k.height) - k.cy) / k.fy).astype(np.float64)
            self._key = k
        return self._xn, self._yn


class _Images:
    """The colour-conversion, threshold and depth-map images, kept from one image to the next: a fresh
    full-size array costs a page fault per 4 KiB on first touch, about as much as the pass that fills it.

    ``depth_map`` (m) is a flat (H + 2) × (W + 2) image, the camera image with a one-pixel border, that is
    all inf between calls: a call writes its pixels' depths and puts inf back in the same places (far
    cheaper than filling the whole map).
    """

    def __init__(self, height: int, width: int):
        self.shape = (height, width)
        self.hsv = np.empty((height, width, 3), np.uint8)
        self.saturated = np.empty((height, width), np.uint8)
        self.depth_map = np.full((height + 2) * (width + 2), np.inf, np.float32)


def _exclusive_cumsum(values: np.ndarray) -> np.ndarray:
    """Sums of the values before each one (0 first)."""
    out = np.zeros(len(values), dtype=np.intp)
    np.cumsum(values[:-1], out=out[1:])
    return out


def _ranges(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The concatenation of ``arange(s, s + n)`` for every start s and length n."""
    return np.arange(int(lengths.sum())) + np.repeat(starts - _exclusive_cumsum(lengths), lengths)


class _Runs:
    """The horizontal runs of a set of pixels given in raster order (maximal sets of consecutive pixels in
    one row) and the pairs of runs in consecutive rows that share a column: the 4-neighbourhood structure
    at the cost of a few passes over the pixels, however large the image.

    Per run: ``start`` (index of its first pixel), ``length``, ``row``, ``first`` and ``last`` column;
    ``upper``, ``lower``: run index pairs, ``upper`` one row above and overlapping ``lower``;
    ``continues`` (per pixel): the pixel's left neighbour is in the set.
    """

    def __init__(self, rows: np.ndarray, cols: np.ndarray, width: int):
        pixels = len(rows)
        self.continues = np.zeros(pixels, dtype=bool)
        np.equal(cols[1:], cols[:-1] + 1, out=self.continues[1:])
        self.continues[1:] &= rows[1:] == rows[:-1]
        self.start = np.flatnonzero(~self.continues)
        self.length = np.diff(np.append(self.start, pixels))
        self.row, self.first = rows[self.start].astype(np.intp), cols[self.start].astype(np.intp)
        self.last = self.first + self.length - 1
        # Runs sorted in raster order have increasing flat indices of their first and last pixels, so the
        # runs one row up that overlap run b are the consecutive ones ending at or after b's first column
        # and starting at or before its last.
        first_flat, last_flat = self.row * width + self.first, self.row * width + self.last
        low = np.searchsorted(last_flat, first_flat - width, side="left")
        overlapping = np.maximum(np.searchsorted(first_flat, last_flat - width, side="right") - low, 0)
        self.lower = np.repeat(np.arange(len(self.start)), overlapping)
        self.upper = _ranges(low, overlapping)

    def components(self) -> tuple[np.ndarray, int]:
        """4-connected component of every run, numbered in raster order of their first pixels, and their
        number. Union–find over the run pairs, vectorised: every round hooks the larger of two roots an
        edge joins to the smaller, then pointer jumping flattens the trees; a few rounds suffice."""
        parent = np.arange(len(self.start))
        a, b = self.upper, self.lower
        while True:
            root_a, root_b = parent[a], parent[b]
            joined = root_a != root_b
            if not joined.any():
                break
            root_a, root_b = root_a[joined], root_b[joined]
            np.minimum.at(parent, np.maximum(root_a, root_b), np.minimum(root_a, root_b))
            while True:
                grand = parent[parent]
                if np.array_equal(grand, parent):
                    break
                parent = grand
        # Every root is the smallest run of its component.
        is_root = parent == np.arange(len(parent))
        return (np.cumsum(is_root) - 1)[parent], int(is_root.sum())


_SYMMETRIC = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])
"""Where the entries of a symmetric 3×3 matrix sit among its six distinct products (xx, xy, xz, yy, yz, zz)."""


class _Workspace:
    """Per-pixel arrays (rows, pixels) kept between calls, one per name, grown as needed.

    Arrays of a few hundred kB made afresh in every pass are mapped and unmapped by the allocator: hundreds
    of page faults per image, as long as the fit itself. A name's array is valid until the next ``get`` of
    that name: never hand one out of the detector.
    """

    def __init__(self) -> None:
        self._arrays: dict[tuple, np.ndarray] = {}

    def get(self, name: str, rows: int, pixels: int, dtype: type = np.float64) -> np.ndarray:
        key = (name, rows, np.dtype(dtype))
        array = self._arrays.get(key)
        if array is None or array.shape[1] < pixels:
            capacity = max(pixels, 0 if array is None else 2 * array.shape[1])
            array = self._arrays[key] = np.empty((rows, capacity), dtype)
        return array[:, :pixels]


def _sort_order(blob: np.ndarray, count: int) -> np.ndarray:
    """Stable order sorting ``blob`` (indices below ``count``); radix sort through 16 bits when it fits."""
    return np.argsort(blob.astype(np.uint16) if count <= 1 << 16 else blob, kind="stable")


class _BlobSums:
    """Per-blob sums over pixels sorted by blob, along the last axis (``numpy.add.reduceat``: one pass for
    many rows). Arrays are laid out (rows, pixels), so every row is contiguous."""

    def __init__(self, counts: np.ndarray, work: _Workspace):
        """``counts[i]`` (> 0) pixels of blob i, consecutive; ``work`` holds the products of the normal
        equations."""
        self.counts = counts
        self.starts = np.concatenate([[0], np.cumsum(counts[:-1])])
        self.pixels = counts.astype(float)
        self._work = work

    @staticmethod
    def of(blob: np.ndarray, count: int, work: _Workspace) -> _BlobSums:
        """Sums for sorted blob indices ``blob``; every index below ``count`` must occur."""
        return _BlobSums(np.bincount(blob, minlength=count), work)

    def subset(self, chosen: np.ndarray) -> _BlobSums:
        """Sums over the pixels of the blobs ``chosen`` (boolean, count) only."""
        return _BlobSums(self.counts[chosen], self._work)

    def __call__(self, values: np.ndarray) -> np.ndarray:
        """(..., pixels) → (..., count), in float64."""
        return np.add.reduceat(values, self.starts, axis=-1).astype(np.float64, copy=False)

    def spread(self, per_blob: np.ndarray) -> np.ndarray:
        """(..., count) → (..., pixels): every pixel gets its blob's value."""
        return np.repeat(per_blob, self.counts, axis=-1)

    def relative(self, points: np.ndarray, origins: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``out`` (3, pixels) = points (3, pixels) minus their blob's origin (count, 3), row by row (no
        (3, pixels) temporary), computed in the points' precision and stored in ``out``'s."""
        origins = origins.astype(points.dtype, copy=False)
        for axis in range(3):
            np.subtract(points[axis], self.spread(origins[:, axis]), out=out[axis])
        return out

    def normal_equations(self, slope: np.ndarray, residual: np.ndarray,
                         weight: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Σ w g gᵀ (count, 3, 3), Σ w g e (count, 3) and Σ w e² (count,) for per-pixel gradients g
        (3, pixels), residuals e (pixels,) and weights w (pixels,) or None for 1."""
        weighted = slope if weight is None else slope * weight
        products = self._work.get("products", 10, slope.shape[1], slope.dtype)
        np.multiply(weighted[0], slope, out=products[0:3])
        np.multiply(weighted[1], slope[1:], out=products[3:5])
        np.multiply(weighted[2], slope[2], out=products[5])
        np.multiply(weighted, residual, out=products[6:9])
        np.multiply(residual if weight is None else weight * residual, residual, out=products[9])
        totals = self(products)
        normal = totals[_SYMMETRIC].transpose(2, 0, 1) + 1e-9 * np.eye(3)
        return normal, totals[6:9].T, totals[9]


def _solve(normal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solutions x (count, 3) of the batched systems normal (count, 3, 3) x = rhs (count, 3)."""
    return np.linalg.solve(normal, rhs[:, :, None])[:, :, 0]


def _norms(vectors: np.ndarray) -> np.ndarray:
    """Euclidean norms of the columns of a (3, n) array."""
    return np.sqrt(np.einsum("ij,ij->j", vectors, vectors))


def _disc_pixels(k: Intrinsics, radius_m: float, depth_m: np.ndarray, cos_off_axis: np.ndarray) -> np.ndarray:
    """Image area (pixels) of a whole sphere of ``radius_m`` whose centre is at depth ``depth_m`` (m)
    and ``cos_off_axis`` off the optical axis: solid angle π r²/D² over cos³θ per unit image area."""
    return np.pi * k.fx * k.fy * radius_m**2 / (depth_m**2 * cos_off_axis)


class _Pixels:
    """Fruit pixels of one image: ``rows``, ``cols`` and depth ``z`` (float32, m)."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, z: np.ndarray):
        self.rows, self.cols, self.z = rows, cols, z

    def take(self, selection: np.ndarray) -> _Pixels:
        return _Pixels(self.rows[selection], self.cols[selection], self.z[selection])


class SphereDetector:
    """The default detector: colour-agnostic segmentation and a vectorised known-radius sphere fit.

    ``radius_m`` is the fruit radius (m). ``depth_sigma_per_m2`` (1/m) describes the depth noise the
    images carry, σ(Z) = k·Z² (0 for exact depth): it widens the depth-discontinuity threshold and the
    accepted fit residual, and switches the fit to the noise-robust path (pushed-back start, along-ray
    refit).

    The detector keeps work arrays between calls, so one instance must not be called from two threads
    at once.
    """

    def __init__(self, radius_m: float, config: PerceptionConfig, depth_sigma_per_m2: float = 0.0):
        self.radius_m = float(radius_m)
        self.config = config
        self.depth_sigma_per_m2 = float(depth_sigma_per_m2)
        self._rays = _Rays()
        self._images: _Images | None = None
        self._work = _Workspace()
        # OpenCV's 8-bit hue is degrees / 2, over [0, 180); 8-bit thresholds are rounded as cv2.inRange does.
        self._saturated_low = (0, 255.0 * config.min_saturation, 255.0 * config.min_value)
        tolerance = config.robot_hue_tolerance_deg / 2.0
        self._paint_hues = [(float(np.rint(h / 2.0 - tolerance)), float(np.rint(h / 2.0 + tolerance)))
                            for h in config.robot_hues_deg]

    # -- segmentation ------------------------------------------------------------------------------
    def _fruit_pixels(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[_Pixels, _Runs]:
        """Pixels that may be fruit, in raster order, and their runs: saturated, lit, finite depth, not the
        arm's paint, and not on the far side of a depth jump (where one fruit hides part of another)."""
        height, width = depth.shape
        if self._images is None or self._images.shape != (height, width):
            self._images = _Images(height, width)
        # RGB2HSV reads RGB or RGBA (the alpha channel is ignored).
        hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV, dst=self._images.hsv)
        saturated = cv2.inRange(hsv, self._saturated_low, (180, 255, 255), dst=self._images.saturated)
        found = cv2.findNonZero(saturated)  # (x, y) in raster order
        if found is None:
            pixels = _Pixels(np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32))
            return pixels, _Runs(pixels.rows, pixels.cols, width)
        found = found.reshape(-1, 2)
        cols, rows = found[:, 0], found[:, 1]
        flat = rows.astype(np.intp) * width + cols
        z = depth.reshape(-1)[flat]
        seen = z < np.inf
        hue = hsv.reshape(-1, 3)[flat, 0]
        for low, high in self._paint_hues:  # one test per paint colour of the arm (one by default)
            seen &= (hue < low) | (hue > high)
        z[~seen] = np.inf
        seen &= ~self._behind_depth_jump(rows, cols, z)
        pixels = _Pixels(rows, cols, z).take(np.flatnonzero(seen))
        return pixels, _Runs(pixels.rows, pixels.cols, width)

    def _behind_depth_jump(self, rows: np.ndarray, cols: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels (boolean) with a 4-neighbour nearer than themselves by more than the radius, for pixels
        at ``rows``, ``cols`` with depths ``z`` (m; inf: not in the set).

        Inside one sphere, neighbouring depths differ by less than its radius (even at the limb, for
        pixels much smaller than the fruit); a larger jump is an occluding edge, and the far side's pixels
        belong to the fruit behind. With depth noise the threshold widens by 4σ(Z). The depths go into the
        bordered depth map, and the neighbours are read through shifted views of it, so that one index
        array serves all four.
        """
        z_map = self._images.depth_map
        stride = self._images.shape[1] + 2
        above = rows.astype(np.intp) * stride + (cols + 1)  # each pixel's upper neighbour in the map
        centre = z_map[stride:]
        try:
            centre[above] = z
            nearest = np.minimum(z_map[above], centre[above - 1])
            np.minimum(nearest, centre[above + 1], out=nearest)
            np.minimum(nearest, z_map[2 * stride:][above], out=nearest)
        finally:
            centre[above] = np.inf
        threshold = np.float32(self.radius_m)
        if self.depth_sigma_per_m2 > 0.0:
            threshold = threshold + np.float32(4.0 * self.depth_sigma_per_m2) * z**2
        with np.errstate(invalid="ignore"):  # inf − inf off the set
            return z - nearest > threshold

    def fruit_mask(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Boolean (H, W) mask of the pixels that may be fruit (see ``_fruit_pixels``); ``depth`` in m."""
        depth = np.asarray(depth, dtype=np.float32).reshape(rgb.shape[0], rgb.shape[1])
        pixels, _ = self._fruit_pixels(rgb, depth)
        mask = np.zeros(depth.shape, dtype=bool)
        mask[pixels.rows, pixels.cols] = True
        return mask

    # -- detection -----------------------------------------------------------------------------------
    def __call__(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                 X_WC: RigidTransform) -> list[Detection]:
        """Fruit centres in W seen in one RGB-D image (see the module docstring)."""
        height, width = rgb.shape[0], rgb.shape[1]
        depth = np.asarray(depth, dtype=np.float32).reshape(height, width)
        pixels, runs = self._fruit_pixels(rgb, depth)
        if len(pixels.z) < self.config.min_blob_pixels:
            return []
        component, count = runs.components()
        areas = np.bincount(component, runs.length, count)
        keep = areas >= self.config.min_blob_pixels
        if not keep.any():
            return []
        touches = (runs.row == 0) | (runs.row == height - 1) | (runs.first == 0) | (runs.last == width - 1)
        border = (np.bincount(component, touches, count) > 0.0)[keep]
        # Pixels sorted by blob (blobs in raster order of their first pixel), each blob's in raster order.
        kept = np.flatnonzero(keep[component])
        run_order = kept[np.argsort(component[kept], kind="stable")]
        pixels = pixels.take(_ranges(runs.start[run_order], runs.length[run_order]))
        counts = areas[keep].astype(np.intp)
        blob = np.repeat(np.arange(len(counts)), counts)
        sums = _BlobSums(counts, self._work)

        xn, yn = self._rays.get(intrinsics)
        z = pixels.z.astype(np.float64)
        points_C = self._work.get("points", 3, len(z))  # (3, pixels), m
        np.multiply(xn[pixels.cols], z, out=points_C[0])
        np.multiply(yn[pixels.rows], z, out=points_C[1])
        points_C[2] = z
        split, border = self._split_crowded(blob, border, points_C, sums, pixels, intrinsics)
        if split is not blob:
            blob, sums = split, None
        centres, rms, sigma, npix = self._fit(points_C, blob, len(border), sums)
        centres, rms, sigma, npix, border = self._merge_fragments(points_C, blob, centres, rms, sigma, npix,
                                                                  border)
        distance = np.linalg.norm(centres, axis=1)
        coverage = npix / _disc_pixels(intrinsics, self.radius_m, np.maximum(centres[:, 2], 1e-6),
                                       centres[:, 2] / np.maximum(distance, 1e-9))
        # A sphere's points lie on it; anything else (a cut half's face edge, a stray patch) does not.
        noise = self.depth_sigma_per_m2 * distance**2
        good = (rms <= 0.12 * self.radius_m + 1.5 * noise) & np.isfinite(centres).all(axis=1)
        good &= (coverage >= MIN_COVERAGE) | border
        centres_W = X_WC.multiply(centres[good].T).T
        return [Detection(center_W=c, sigma_m=s, pixels=int(n), coverage=f, rms_m=e, on_border=b)
                for c, s, n, f, e, b in zip(centres_W, sigma[good].tolist(), npix[good].tolist(),
                                            coverage[good].tolist(), rms[good].tolist(), border[good].tolist(),
                                            strict=True)]

    def _fit(self, points_C: np.ndarray, blob: np.ndarray, count: int,
             sums: _BlobSums | None = None) -> tuple[np.ndarray, ...]:
        """Known-radius least-squares sphere per blob: centres (count, 3) in C (m), RMS residuals (m),
        centre standard deviations (m) and pixel counts, for points (3, pixels) in C (m).

        Every blob index below ``count`` must occur. ``sums`` may be given when ``blob`` is sorted.
        """
        r = self.radius_m
        if sums is None:
            if np.any(blob[1:] < blob[:-1]):
                order = _sort_order(blob, count)
                points_C, blob = points_C[:, order], blob[order]
            sums = _BlobSums.of(blob, count, self._work)
        pixels = sums.pixels
        mean = sums(points_C) / pixels  # (3, count)
        # Work relative to each blob's mean: small numbers (a fruit's size), well-conditioned sums, and
        # float32 is precise to 10 nm.
        local = sums.relative(points_C, mean.T, self._work.get("local", 3, points_C.shape[1], np.float32))
        if self.depth_sigma_per_m2 > 0.0:
            # Noise hides the cap's curvature: start from the pushed-back mean, fit radially, then along rays.
            offset_to_centre = self._pushed_back(mean)
            self._gauss_newton(local, sums, offset_to_centre, 0.0)
            centres, normal = self._refine_along_rays(points_C, sums, mean.T + offset_to_centre)
            residual = _norms(points_C - sums.spread(centres.T)) - r
            rms = np.sqrt(sums(residual * residual) / pixels)
        else:
            offset_to_centre = self._algebraic_fit(local, sums, mean)
            normal, rms = self._gauss_newton(local, sums, offset_to_centre, CONVERGED_STEP_M)
            centres = mean.T + offset_to_centre
        variance = np.trace(np.linalg.inv(normal), axis1=1, axis2=2) / 3.0 * rms**2
        sigma = np.maximum(np.sqrt(variance), CENTRE_SIGMA_FLOOR_M)
        return centres, rms, sigma, pixels

    def _gauss_newton(self, local: np.ndarray, sums: _BlobSums, offset_to_centre: np.ndarray,
                      tolerance_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Known-radius geometric fit by Gauss–Newton, at most ``GAUSS_NEWTON_ITERATIONS`` passes over the
        pixels; a blob whose step fell below ``tolerance_m`` (m, per axis) leaves the later passes.

        ``local``: points (3, pixels) relative to their blob's mean, sorted by blob as ``sums``;
        ``offset_to_centre`` (count, 3): centres relative to the means (m), updated in place. Returns each
        blob's normal matrix (count, 3, 3) of its last pass and the RMS residual (m) after its last step,
        to first order (Σe² − bᵀ N⁻¹ b; exact once converged).
        """
        r = self.radius_m
        count = len(offset_to_centre)
        normal, rms = np.empty((count, 3, 3)), np.empty(count)
        active, active_local, active_sums = np.arange(count), local, sums
        for _ in range(GAUSS_NEWTON_ITERATIONS):
            offset = active_sums.relative(active_local, offset_to_centre[active],
                                          self._work.get("offset", 3, active_local.shape[1], np.float32))
            length = _norms(offset)
            offset /= np.maximum(length, 1e-9)  # the unit vector from the centre: d length / d point
            normal[active], gradient, squares = active_sums.normal_equations(offset, length - r, None)
            step = _solve(normal[active], gradient)
            offset_to_centre[active] += step
            rms[active] = np.sqrt(np.maximum(squares - np.einsum("ij,ij->i", step, gradient), 0.0)
                                  / active_sums.pixels)
            moving = np.abs(step).max(axis=1) > tolerance_m  # (NaN stops too)
            if not moving.any():
                break
            if not moving.all():
                active, active_local = active[moving], active_local[:, active_sums.spread(moving)]
                active_sums = active_sums.subset(moving)
        return normal, rms

    def _pushed_back(self, mean: np.ndarray) -> np.ndarray:
        """Centres relative to the blob means (count, 3), m, for means (3, count) in C: the mean of a visible
        cap sits about 2r/3 in front of the centre, along the viewing ray."""
        return ((2.0 * self.radius_m / 3.0) * mean / _norms(mean)).T

    def _algebraic_fit(self, local: np.ndarray, sums: _BlobSums, mean: np.ndarray) -> np.ndarray:
        """First guess of the centres relative to the blob means (count, 3), m, from each blob's moments
        (one pass over the pixels). ``local``: points (3, pixels) relative to their blob's mean ``mean``
        (3, count) in C, sorted by blob as ``sums``.

        The free-radius algebraic fit: |q|² = 2 q·a + β is linear in the centre a and β = ρ² − |a|², and
        with q measured from the mean (Σq = 0) it decouples to a = ½ (Σ q qᵀ)⁻¹ Σ |q|² q. Exact for points
        on a sphere; on the rendered meshes it lands about 0.6 mm from the known-radius fit, so one
        Gauss–Newton pass finishes (the next step would be about 1 µm). Where its radius ρ or centre is
        implausible (a flat patch, a partly hidden fruit), the guess is the pushed-back mean.
        """
        r, n = self.radius_m, sums.pixels
        scatter, moment, _ = sums.normal_equations(local, np.einsum("ij,ij->j", local, local), None)
        centre = 0.5 * _solve(scatter, moment)
        radius = np.sqrt(np.trace(scatter, axis1=1, axis2=2) / n + np.einsum("ij,ij->i", centre, centre))
        pushed = self._pushed_back(mean)
        plausible = (np.abs(radius - r) < 0.2 * r) & (np.linalg.norm(centre - pushed, axis=1) < 0.5 * r)
        return np.where(plausible[:, None], centre, pushed)

    def _refine_along_rays(self, points_C: np.ndarray, sums: _BlobSums,
                           centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Refit with residuals along each pixel's ray (stereo depth noise lies along the ray).

        With noisy depth the radial residual of the plain fit is biased: a point pushed along a ray that
        grazes the sphere lands outside it by about σ² sin²φ / 2r, and the fit pulls the centre towards
        the camera (3 cm at 4 m with the D415 model). Here the residual is measured range minus the
        range where the ray meets the sphere, s = d·c − sqrt(r² − |c|² + (d·c)²); rays near the limb,
        where s is ill-defined, are down-weighted. Points (3, pixels) in C (m), sorted by blob as
        ``sums``; returns centres (count, 3) in C (m) and the normal matrices.
        """
        r = self.radius_m
        ranges = _norms(points_C)
        rays = points_C / ranges
        normal = np.zeros((len(centres), 3, 3))
        for _ in range(GAUSS_NEWTON_ITERATIONS):
            c = sums.spread(centres.T)
            along = np.einsum("ij,ij->j", rays, c)
            q_squared = r * r - sums.spread(np.einsum("ij,ij->i", centres, centres)) + along**2
            q = np.sqrt(np.maximum(q_squared, (0.2 * r) ** 2))
            weight = np.clip(q_squared / (0.5 * r) ** 2, 0.0, 1.0)
            slope = rays + (c - along * rays) / q  # d s / d c
            normal, gradient, _ = sums.normal_equations(slope, ranges - (along - q), weight)
            centres = centres + _solve(normal, gradient)
        return centres, normal

    def _split_crowded(self, blob: np.ndarray, border: np.ndarray, points_C: np.ndarray, sums: _BlobSums,
                       pixels: _Pixels, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Split blobs much larger than one fruit's disc (touching fruit at one depth) by k-means on their
        pixel coordinates. ``blob`` is sorted (as ``sums``); it is returned unchanged (the same object)
        when no blob is crowded, else a relabelled copy with the new parts numbered from ``len(border)``.

        Rare: only the oversized blobs are visited, each once.
        """
        count = len(border)
        mean = (sums(points_C) / sums.pixels).T
        depth = mean[:, 2] + self.radius_m / 3.0
        disc = _disc_pixels(k, self.radius_m, np.maximum(depth, 1e-6),
                            mean[:, 2] / np.maximum(np.linalg.norm(mean, axis=1), 1e-9))
        crowded = np.flatnonzero(sums.pixels > SPLIT_AREA_RATIO * disc)
        if len(crowded) == 0:
            return blob, border
        blob = blob.copy()
        extra_border = []
        for index in crowded:
            members = slice(sums.starts[index], sums.starts[index] + sums.counts[index])
            parts = int(min(max(round(sums.pixels[index] / disc[index]), 2), 8))
            samples = np.column_stack([pixels.cols[members], pixels.rows[members]]).astype(np.float32)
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
        # Squared distances between all centres, axis by axis (a (n, n, 3) difference is slow).
        squared = sum((column[:, None] - column[None, :]) ** 2 for column in centres.T)
        close = squared < self.radius_m**2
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
        refit = self._fit(points_C[:, chosen], pixel_group[chosen], len(changed))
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
