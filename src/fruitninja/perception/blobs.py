"""Blobs of pixels, fast: horizontal runs and 4-connected components of a pixel set, and per-blob sums
over pixels sorted by blob (``numpy.add.reduceat``), with the work arrays kept between images.

Everything works on the listed pixels (never on whole images), so the cost follows the number of object
pixels, not the image size. Arrays are laid out (rows, pixels), so every row is contiguous.
"""

from __future__ import annotations

import numpy as np


def exclusive_cumsum(values: np.ndarray) -> np.ndarray:
    """Sums of the values before each one (0 first)."""
    out = np.zeros(len(values), dtype=np.intp)
    np.cumsum(values[:-1], out=out[1:])
    return out


def ranges(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The concatenation of ``arange(s, s + n)`` for every start s and length n."""
    return np.arange(int(lengths.sum())) + np.repeat(starts - exclusive_cumsum(lengths), lengths)


class PixelRuns:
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
        self.upper = ranges(low, overlapping)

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


SYMMETRIC = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])
"""Where the entries of a symmetric 3×3 matrix sit among its six distinct products (xx, xy, xz, yy, yz, zz)."""


class Workspace:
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


def sort_order(blob: np.ndarray, count: int) -> np.ndarray:
    """Stable order sorting ``blob`` (indices below ``count``); radix sort through 16 bits when it fits."""
    return np.argsort(blob.astype(np.uint16) if count <= 1 << 16 else blob, kind="stable")


class BlobSums:
    """Per-blob sums over pixels sorted by blob, along the last axis (``numpy.add.reduceat``: one pass for
    many rows). Arrays are laid out (rows, pixels), so every row is contiguous."""

    def __init__(self, counts: np.ndarray, work: Workspace):
        """``counts[i]`` (> 0) pixels of blob i, consecutive; ``work`` holds the products of the normal
        equations."""
        self.counts = counts
        self.starts = np.concatenate([[0], np.cumsum(counts[:-1])])
        self.pixels = counts.astype(float)
        self._work = work

    @staticmethod
    def of(blob: np.ndarray, count: int, work: Workspace) -> BlobSums:
        """Sums for sorted blob indices ``blob``; every index below ``count`` must occur."""
        return BlobSums(np.bincount(blob, minlength=count), work)

    def subset(self, chosen: np.ndarray) -> BlobSums:
        """Sums over the pixels of the blobs ``chosen`` (boolean, count) only."""
        return BlobSums(self.counts[chosen], self._work)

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

    def normal_equations(self, slope: np.ndarray, residual: np.ndarray, weight: np.ndarray | None,
                         with_spread: bool = False) -> tuple[np.ndarray, ...]:
        """Σ w g gᵀ (count, 3, 3), Σ w g e (count, 3) and Σ w e² (count,) for per-pixel gradients g
        (3, pixels), residuals e (pixels,) and weights w (pixels,) or None for 1. With ``with_spread`` (and
        weights) also Σ w² g gᵀ (count, 3, 3) and Σ w (count,), what a weighted least-squares fit's
        covariance (its sandwich) needs beside its normal matrix, from the same pass over the pixels.

        All products go into one work array and one ``reduceat`` sums them: each further array or call
        would be another pass over memory for a few dozen numbers per blob.
        """
        pixels = slope.shape[1]
        weighted = slope if weight is None else np.multiply(slope, weight,
                                                            out=self._work.get("weighted", 3, pixels, slope.dtype))
        rows = 17 if with_spread else 10
        products = self._work.get("products", 17, pixels, slope.dtype)[:rows]
        np.multiply(weighted[0], slope, out=products[0:3])
        np.multiply(weighted[1], slope[1:], out=products[3:5])
        np.multiply(weighted[2], slope[2], out=products[5])
        np.multiply(weighted, residual, out=products[6:9])
        np.multiply(residual if weight is None else np.multiply(weight, residual, out=products[9]), residual,
                    out=products[9])
        if with_spread:
            np.multiply(weighted[0], weighted, out=products[10:13])
            np.multiply(weighted[1], weighted[1:], out=products[13:15])
            np.multiply(weighted[2], weighted[2], out=products[15])
            products[16] = weight
        totals = self(products)
        normal = totals[SYMMETRIC].transpose(2, 0, 1) + 1e-9 * np.eye(3)
        result = normal, totals[6:9].T, totals[9]
        if with_spread:
            result += (totals[10:16][SYMMETRIC].transpose(2, 0, 1), totals[16])
        return result


def solve(normal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solutions x (count, 3) of the batched systems normal (count, 3, 3) x = rhs (count, 3)."""
    return np.linalg.solve(normal, rhs[:, :, None])[:, :, 0]


def norms(vectors: np.ndarray) -> np.ndarray:
    """Euclidean norms of the columns of a (3, n) array."""
    return np.sqrt(np.einsum("ij,ij->j", vectors, vectors))


