"""Pieces of a cut fruit: convex solids cut from a sphere by planes, their mass properties and meshes.

A ``ConvexPiece`` is the part of a fruit's sphere that lies on one side of every plane it was cut by,
expressed in the piece's own frame B (origin at its centre of mass, axes those of the body it was cut
from). Its surface is a closed triangle mesh whose triangles are labelled skin (on the sphere) or flesh
(on a cut face). Cutting a piece by a plane gives two pieces and the ``Section`` of the cut: the area of
the cut face, the part of it that lies in the rind and the length of its rim on the skin.

A whole sphere cut once gives two spherical caps, whose mass properties have a closed form
(``cap_mass_properties``); a piece cut again is a general convex solid, whose mass properties come from
its mesh (Drake's ``CalcSpatialInertia`` of a closed triangle mesh). Metres, kilograms, kg·m².
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.polynomial import Polynomial
from pydrake.geometry import SurfaceTriangle, TriangleSurfaceMesh
from pydrake.multibody.tree import CalcSpatialInertia
from scipy.spatial import ConvexHull

ICOSPHERE_SUBDIVISIONS = 3
"""Subdivisions of the icosahedron that approximates a fruit's sphere (642 vertices, 1280 triangles)."""

MIN_SLICE_FRACTION = 0.1
"""The thinnest slice a cut makes, as a fraction of the piece's width across the cut."""



@dataclass(frozen=True)
class MassProperties:
    """Mass (kg), centre of mass (m, in the frame the solid is given in) and the rotational inertia about the
    centre of mass (kg·m², same axes)."""

    mass_kg: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class Section:
    """The cut face a plane makes through a piece: ``area_m2`` in all, ``rind_area_m2`` of it within the
    rind (the sphere's outer shell), and ``skin_rim_m``, the length of its boundary on the skin (m)."""

    area_m2: float
    rind_area_m2: float
    skin_rim_m: float

    @property
    def flesh_area_m2(self) -> float:
        """The part of the section inside the rind (m²)."""
        return self.area_m2 - self.rind_area_m2


@functools.cache
def unit_sphere_mesh(subdivisions: int = ICOSPHERE_SUBDIVISIONS) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere ``(vertices (N, 3), triangles (M, 3))`` wound outwards, its vertices pushed out a
    little so that its volume is exactly that of the unit sphere, 4π/3."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    vertices = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
                (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
             (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    points = [np.array(v, dtype=float) / np.linalg.norm(v) for v in vertices]
    def middle(midpoints: dict[tuple[int, int], int], a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in midpoints:
            m = points[a] + points[b]
            points.append(m / np.linalg.norm(m))
            midpoints[key] = len(points) - 1
        return midpoints[key]

    for _ in range(subdivisions):
        midpoints: dict[tuple[int, int], int] = {}
        refined = []
        for a, b, c in faces:
            ab, bc, ca = middle(midpoints, a, b), middle(midpoints, b, c), middle(midpoints, c, a)
            refined += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = refined
    V = np.array(points)
    T = np.array(faces, dtype=int)
    volume = _signed_volume(V, T)
    V *= (4.0 * math.pi / 3.0 / volume) ** (1.0 / 3.0)
    V.setflags(write=False)
    T.setflags(write=False)
    return V, T


def _signed_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def cap_mass_properties(radius_m: float, distance_m: float, density_kg_m3: float) -> MassProperties:
    """Closed form for the spherical cap beyond a plane at signed distance ``distance_m`` from the centre of a
    sphere of radius ``radius_m``, in a frame at the sphere's centre with z along the plane's normal
    (the cap is z ∈ [distance_m, radius_m]). Exact polynomial integrals over discs of radius² R² − z²."""
    R, z0 = float(radius_m), float(np.clip(distance_m, -radius_m, radius_m))
    disc = Polynomial([R * R, 0.0, -1.0])        # a²(z) = R² − z²
    z = Polynomial([0.0, 1.0])

    def over_cap(p: Polynomial) -> float:
        antiderivative = p.integ()
        return float(antiderivative(R) - antiderivative(z0))

    volume = math.pi * over_cap(disc)
    mass = density_kg_m3 * volume
    if volume <= 0.0:
        return MassProperties(0.0, np.array([0.0, 0.0, R]), np.zeros((3, 3)))
    z_com = math.pi * over_cap(z * disc) / volume
    axial = density_kg_m3 * math.pi * over_cap(disc * disc) / 2.0
    transverse_about_centre = density_kg_m3 * math.pi * over_cap(disc * disc / 4.0 + z * z * disc)
    transverse = transverse_about_centre - mass * z_com**2
    return MassProperties(mass, np.array([0.0, 0.0, z_com]), np.diag([transverse, transverse, axial]))


def cap_volume_m3(radius_m: float, height_m: float) -> float:
    """Volume (m³) of a spherical cap of height ``height_m`` on a sphere of radius ``radius_m``: πh²(3R − h)/3."""
    return math.pi * height_m**2 * (3.0 * radius_m - height_m) / 3.0


@dataclass(frozen=True)
class ConvexPiece:
    """A convex piece of a fruit's sphere, in its own frame B (metres).

    ``sphere_centre`` is the original sphere's centre in B, ``radius_m`` its radius; ``halfspaces`` the cut
    planes that bound it, each (unit normal n, offset d) keeping n·x ≤ d. ``vertices`` (N, 3) and
    ``triangles`` (M, 3) make a closed mesh wound outwards; ``flesh[i]`` is True for a triangle on a cut
    face. ``mass`` holds its mass properties in B (the centre of mass at B's origin).
    """

    radius_m: float
    sphere_centre: np.ndarray
    halfspaces: tuple[tuple[np.ndarray, float], ...]
    vertices: np.ndarray
    triangles: np.ndarray
    flesh: np.ndarray
    mass: MassProperties

    @staticmethod
    def whole(radius_m: float, mass_kg: float) -> ConvexPiece:
        """A whole sphere of ``radius_m`` and ``mass_kg``, its frame at its centre."""
        unit_vertices, triangles = unit_sphere_mesh()
        inertia = 0.4 * mass_kg * radius_m**2 * np.eye(3)
        return ConvexPiece(radius_m, np.zeros(3), (), radius_m * unit_vertices, np.array(triangles),
                           np.zeros(len(triangles), dtype=bool), MassProperties(mass_kg, np.zeros(3), inertia))

    @property
    def volume_m3(self) -> float:
        """Volume of the mesh (m³)."""
        return _signed_volume(self.vertices, self.triangles)

    @cached_property
    def bounding_radius_m(self) -> float:
        """Distance (m) from B's origin to the farthest vertex."""
        return float(np.max(np.linalg.norm(self.vertices, axis=1)))

    @cached_property
    def edges(self) -> np.ndarray:
        """The mesh's edges (K, 2), each once."""
        return _unique_edges(self.triangles)

    def plane_distance_m(self, normal: np.ndarray, point: np.ndarray) -> float:
        """Signed distance (m) of the original sphere's centre from the plane through ``point`` with
        ``normal`` (both in B): n·(c − p)."""
        return float(np.asarray(normal) @ (self.sphere_centre - np.asarray(point)))

    def section(self, normal: np.ndarray, point: np.ndarray, rind_thickness_m: float) -> Section:
        """The cut face the plane through ``point`` with unit ``normal`` (B) makes, with its rind part for a
        rind ``rind_thickness_m`` thick (m). Exact for a whole sphere; for a piece, from its mesh."""
        n = np.asarray(normal, float) / np.linalg.norm(normal)
        d_centre = abs(self.plane_distance_m(n, point))
        R = self.radius_m
        inner = max(R - rind_thickness_m, 0.0)
        inner_disc_sq = max(inner**2 - d_centre**2, 0.0)
        if not self.halfspaces:
            outer_sq = max(R * R - d_centre**2, 0.0)
            return Section(math.pi * outer_sq, math.pi * (outer_sq - inner_disc_sq),
                           2.0 * math.pi * math.sqrt(outer_sq))
        polygon, on_skin = self._section_polygon(n, point)
        if len(polygon) < 3:
            return Section(0.0, 0.0, 0.0)
        e1, e2 = _plane_basis(n)
        origin = np.asarray(point, float)
        flat = np.column_stack([(polygon - origin) @ e1, (polygon - origin) @ e2])
        area = _polygon_area(flat)
        centre = self.sphere_centre - n * (n @ (self.sphere_centre - origin))
        centre_2d = np.array([(centre - origin) @ e1, (centre - origin) @ e2])
        flesh_area = _disc_overlap_area(flat - centre_2d, math.sqrt(inner_disc_sq)) if inner_disc_sq > 0.0 else 0.0
        edges = np.roll(flat, -1, axis=0) - flat
        rim = float(np.sum(np.linalg.norm(edges, axis=1)[on_skin]))
        return Section(area, max(area - flesh_area, 0.0), rim)

    def _section_polygon(self, n: np.ndarray, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cut face's corners in order around it (B) and, per side, whether it runs on the skin."""
        d = float(n @ point)
        side = self.vertices @ n - d
        a, b = self.edges[:, 0], self.edges[:, 1]
        crossing = (side[a] < 0.0) != (side[b] < 0.0)
        t = side[a[crossing]] / (side[a[crossing]] - side[b[crossing]])
        start, end = self.vertices[a[crossing]], self.vertices[b[crossing]]
        points = start + t[:, None] * (end - start)
        if len(points) < 3:
            return points, np.zeros(len(points), dtype=bool)
        e1, e2 = _plane_basis(n)
        middle = points.mean(axis=0)
        order = np.argsort(np.arctan2((points - middle) @ e2, (points - middle) @ e1))
        polygon = _dedupe(points[order], 1e-9 * self.radius_m)
        # A side of the face runs on a previous cut face when both its ends lie on that plane.
        on_skin = np.ones(len(polygon), dtype=bool)
        following = np.roll(polygon, -1, axis=0)
        for normal, offset in self.halfspaces:
            tolerance = 1e-7 * self.radius_m
            on_plane = ((np.abs(polygon @ normal - offset) < tolerance)
                        & (np.abs(following @ normal - offset) < tolerance))
            on_skin &= ~on_plane
        return polygon, on_skin

    def split(self, normal: np.ndarray, point: np.ndarray) -> tuple[tuple[ConvexPiece, np.ndarray], ...]:
        """The two pieces the plane through ``point`` with ``normal`` (B) cuts this one into, each with the
        position of its own frame's origin (its centre of mass) in B, m: first the side the normal points
        away from (n·x ≤ n·p), then the side it points to. A piece's frame has B's axes."""
        n = np.asarray(normal, float) / np.linalg.norm(normal)
        d = self.split_offset(n, point)
        below = self._clip(n, d)
        above = self._clip(-n, -d)
        if not self.halfspaces:
            # Spherical caps: closed-form mass properties (the mesh only gives the shape).
            density = self.mass.mass_kg / (4.0 / 3.0 * math.pi * self.radius_m**3)
            distance = d - float(n @ self.sphere_centre)
            caps = (cap_mass_properties(self.radius_m, -distance, density),
                    cap_mass_properties(self.radius_m, distance, density))
            axes = (-n, n)
            properties = [_cap_in_frame(cap, axis, self.sphere_centre) for cap, axis in zip(caps, axes, strict=True)]
        else:
            properties = [_mesh_mass_properties(v, t) for v, t, _ in (below, above)]
            total_volume = sum(p.mass_kg for p in properties)  # unit density: masses are volumes
            properties = [MassProperties(self.mass.mass_kg * p.mass_kg / total_volume, p.com,
                                         p.inertia * self.mass.mass_kg / total_volume) for p in properties]
        pieces = []
        for (vertices, triangles, flesh), props, (hn, hd) in zip((below, above), properties,
                                                                 ((n, d), (-n, -d)), strict=True):
            shift = props.com
            planes = tuple((pn, po - float(pn @ shift)) for pn, po in (*self.halfspaces, (hn, hd)))
            pieces.append((ConvexPiece(self.radius_m, self.sphere_centre - shift, planes, vertices - shift,
                                       triangles, flesh, MassProperties(props.mass_kg, np.zeros(3), props.inertia)),
                           shift.copy()))
        return pieces[0], pieces[1]

    def split_offset(self, normal: np.ndarray, point: np.ndarray) -> float:
        """Where ``split`` puts the plane through ``point`` with unit ``normal``: its offset n·x (m), moved
        into the piece when it would leave a side thinner than ``MIN_SLICE_FRACTION`` of the piece's width
        along the normal (a graze still shaves a slice; a plane that misses the piece cuts its edge)."""
        projections = self.vertices @ normal
        low, high = float(projections.min()), float(projections.max())
        margin = MIN_SLICE_FRACTION * (high - low)
        return float(np.clip(normal @ np.asarray(point, float), low + margin, high - margin))

    def _clip(self, n: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The mesh of this piece's part with n·x ≤ d: (vertices, outward triangles, flesh labels)."""
        side = self.vertices @ n - d
        keep = self.vertices[side <= 0.0]
        a, b = self.edges[:, 0], self.edges[:, 1]
        crossing = (side[a] < 0.0) != (side[b] < 0.0)
        t = side[a[crossing]] / (side[a[crossing]] - side[b[crossing]])
        start, end = self.vertices[a[crossing]], self.vertices[b[crossing]]
        cut = start + t[:, None] * (end - start)
        points = _dedupe(np.vstack([keep, cut]), 1e-9 * self.radius_m)
        hull = ConvexHull(points)
        triangles = hull.simplices.copy()
        outward = hull.equations[:, :3]
        p0, p1, p2 = (points[triangles[:, k]] for k in range(3))
        flip = np.einsum("ij,ij->i", np.cross(p1 - p0, p2 - p0), outward) < 0.0
        triangles[flip] = triangles[flip][:, [0, 2, 1]]
        flesh = np.zeros(len(triangles), dtype=bool)
        for normal, offset in (*self.halfspaces, (n, d)):
            flesh |= ((outward @ normal > 1.0 - 1e-6)
                      & (np.abs(-hull.equations[:, 3] - offset) < 1e-6 * self.radius_m))
        used = np.unique(triangles)
        remap = np.full(len(points), -1)
        remap[used] = np.arange(len(used))
        return points[used], remap[triangles], flesh

    def obj_text(self, which: str = "all") -> str:
        """Wavefront OBJ text of the mesh (m, B) with normals: ``all`` triangles, only the ``skin`` (smooth,
        normals from the sphere's centre) or only the ``flesh`` (flat, each triangle's own normal)."""
        mask = {"all": np.ones(len(self.triangles), dtype=bool), "skin": ~self.flesh, "flesh": self.flesh}[which]
        triangles = self.triangles[mask]
        used = np.unique(triangles)
        remap = np.full(len(self.vertices), -1)
        remap[used] = np.arange(len(used))
        vertices = self.vertices[used]
        faces = remap[triangles]
        if which == "skin":
            radial = vertices - self.sphere_centre
            normals = radial / np.linalg.norm(radial, axis=1, keepdims=True)
            normal_of = faces
        else:
            a, b, c = (vertices[faces[:, k]] for k in range(3))
            normals = np.cross(b - a, c - a)
            normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
            normal_of = np.repeat(np.arange(len(faces))[:, None], 3, axis=1)
        # One format operation per block (a piece has hundreds of triangles; a line at a time is slow).
        corners = np.stack([faces + 1, normal_of + 1], axis=-1).reshape(len(faces), -1)
        return (("v %.7g %.7g %.7g\n" * len(vertices)) % tuple(vertices.ravel().tolist())
                + ("vn %.6f %.6f %.6f\n" * len(normals)) % tuple(normals.ravel().tolist())
                + ("f %d//%d %d//%d %d//%d\n" * len(faces)) % tuple(corners.ravel().tolist()))


def _cap_in_frame(cap: MassProperties, axis: np.ndarray, centre: np.ndarray) -> MassProperties:
    """A cap's mass properties (computed with z along ``axis`` from the sphere's centre) in the piece's axes."""
    u = axis / np.linalg.norm(axis)
    transverse, axial = cap.inertia[0, 0], cap.inertia[2, 2]
    inertia = transverse * (np.eye(3) - np.outer(u, u)) + axial * np.outer(u, u)
    return MassProperties(cap.mass_kg, centre + u * cap.com[2], inertia)


def _mesh_mass_properties(vertices: np.ndarray, triangles: np.ndarray) -> MassProperties:
    """Volume (as ``mass_kg``, unit density), centroid and inertia about it of a closed outward mesh."""
    mesh = TriangleSurfaceMesh([SurfaceTriangle(*map(int, t)) for t in triangles], list(vertices))
    spatial = CalcSpatialInertia(mesh, 1.0)
    com = spatial.get_com()
    inertia = spatial.Shift(com).CalcRotationalInertia().CopyToFullMatrix3()
    return MassProperties(float(spatial.get_mass()), np.asarray(com), inertia)


def _unique_edges(triangles: np.ndarray) -> np.ndarray:
    edges = np.vstack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(edges, axis=1), axis=0)


def _dedupe(points: np.ndarray, tolerance: float) -> np.ndarray:
    """``points`` without near-duplicates (first of each kept, order kept)."""
    keys = np.round(points / tolerance).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _polygon_area(points: np.ndarray) -> float:
    if len(points) < 3:
        return 0.0
    x, y = points[:, 0], points[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2.0)


def _disc_overlap_area(polygon: np.ndarray, radius: float) -> float:
    """Area of the overlap of a polygon (2-D vertices in order, the disc's centre at the origin) with the disc
    of ``radius``: the sum over the edges of the signed overlap of the triangle (centre, edge) with the disc,
    each edge split where it crosses the circle into chords (triangles) and arcs (sectors)."""
    p, q = polygon, np.roll(polygon, -1, axis=0)
    d = q - p
    a = np.einsum("ij,ij->i", d, d)
    b = 2.0 * np.einsum("ij,ij->i", p, d)
    c = np.einsum("ij,ij->i", p, p) - radius * radius
    disc = b * b - 4.0 * a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    safe = np.maximum(a, 1e-300)
    t1 = np.where(disc > 0.0, np.clip((-b - root) / (2.0 * safe), 0.0, 1.0), 0.0)
    t2 = np.where(disc > 0.0, np.clip((-b + root) / (2.0 * safe), 0.0, 1.0), 0.0)
    x1, x2 = p + t1[:, None] * d, p + t2[:, None] * d

    def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

    def sector(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return 0.5 * radius * radius * np.arctan2(cross(u, v), np.einsum("ij,ij->i", u, v))

    total = sector(p, x1) + 0.5 * cross(x1, x2) + sector(x2, q)
    return float(abs(np.sum(total)))
