"""Primitive detection measured against the exact B-Rep of family parts.

Truth: every planar and cylindrical B-Rep face of a family part's solid,
merged into surfaces (faces on one plane, or one cylinder, are one surface:
OCCT splits cylinders at seams). Points are sampled uniformly by area on the
per-face triangulation, so each point knows its face and surface.

A detection (``paramcad.primitives.detect_primitives``) is assigned to the
surface holding most of its inliers; it is a true positive when that surface
is of the same kind and holds at least half of the inliers, else a false
one. A truth surface is "found" when a true positive is assigned to it; only
surfaces large enough to be detectable (expected points >= ``min_support``)
count as truth. Errors of true positives: plane normal angle (deg), cylinder
axis angle (deg), radius (mm), and the axis position (distance between the
axis lines at the surface's centroid, mm); cylinders with radius <= 0.1 x part
length are reported as holes/bosses (centre and radius), the others as
cylinders.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["TruthSurface", "PrimitiveScore", "truth_surfaces", "sample_faces", "score_detections"]


@dataclass(frozen=True)
class TruthSurface:
    """kind "plane"/"cylinder"; axis (3,) unit (plane normal / cylinder axis); point (3,) mm; radius mm (cylinders); area mm^2."""

    kind: str
    axis: np.ndarray
    point: np.ndarray
    radius: float
    area: float


@dataclass(frozen=True)
class PrimitiveScore:
    """Counts and errors of one part at one point count (errors: lists, one per true positive)."""

    n_truth: int
    n_found: int
    n_detected: int
    n_false: int
    plane_normal_deg: list[float] = field(default_factory=list)
    cylinder_axis_deg: list[float] = field(default_factory=list)
    cylinder_radius_mm: list[float] = field(default_factory=list)
    hole_centre_mm: list[float] = field(default_factory=list)
    hole_radius_mm: list[float] = field(default_factory=list)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b))))))


def _face_surface(face: Any) -> tuple[str, np.ndarray, np.ndarray, float] | None:
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_Cylinder, GeomAbs_Plane

    s = BRepAdaptor_Surface(face)
    t = s.GetType()
    if t == GeomAbs_Plane:
        ax = s.Plane().Axis()
        kind, r = "plane", 0.0
    elif t == GeomAbs_Cylinder:
        cyl = s.Cylinder()
        ax, kind, r = cyl.Axis(), "cylinder", float(cyl.Radius())
    else:
        return None
    d, p = ax.Direction(), ax.Location()
    return kind, np.array([d.X(), d.Y(), d.Z()]), np.array([p.X(), p.Y(), p.Z()]), r


def truth_surfaces(solid: Any) -> tuple[list[TruthSurface], list[Any], np.ndarray]:
    """Merged analytic surfaces of a solid, its face meshes and each face's surface index (-1: free-form)."""
    from paramcad.sampling import tessellate_faces

    faces = tessellate_faces(solid)
    surfaces: list[TruthSurface] = []
    owner = np.full(len(faces), -1)
    for fi, fm in enumerate(faces):
        info = _face_surface(fm.face)
        tri = fm.nodes[fm.triangles]
        area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
        if info is None:
            continue
        kind, axis, point, r = info
        for si, s in enumerate(surfaces):
            if s.kind != kind or _angle(s.axis, axis) > 0.5:
                continue
            v = point - s.point
            if kind == "plane" and abs(float(v @ s.axis)) < 1e-3:
                same = True
            elif kind == "cylinder" and abs(s.radius - r) < 1e-3:
                same = float(np.linalg.norm(v - (v @ s.axis) * s.axis)) < 1e-3
            else:
                same = False
            if same:
                surfaces[si] = TruthSurface(kind, s.axis, s.point, s.radius, s.area + area)
                owner[fi] = si
                break
        else:
            surfaces.append(TruthSurface(kind, axis / np.linalg.norm(axis), point, r, area))
            owner[fi] = len(surfaces) - 1
    return surfaces, faces, owner


def sample_faces(faces: list[Any], owner: np.ndarray, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n points uniform by area on the face meshes: points (n, 3) mm, outward normals (n, 3), surface index (n,)."""
    tris, own = [], []
    for fm, o in zip(faces, owner):
        t = fm.nodes[fm.triangles]
        tris.append(t)
        own.append(np.full(len(t), o))
    tri = np.concatenate(tris)
    sid = np.concatenate(own)
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(tri), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    nrm = cr[pick] / np.maximum(np.linalg.norm(cr[pick], axis=1, keepdims=True), 1e-300)
    return pts, nrm, sid[pick]


def _foot(c: np.ndarray, p0: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Foot of the perpendicular from c onto the line p0 + t a."""
    return p0 + ((c - p0) @ a) * a


def score_detections(detections: list[Any], surfaces: list[TruthSurface], point_surface: np.ndarray,
                     points: np.ndarray, min_support: float, part_length: float) -> PrimitiveScore:
    """Match detections to truth surfaces by inlier majority (module docstring)."""
    counts = np.bincount(point_surface[point_surface >= 0], minlength=len(surfaces))
    detectable = {i for i, c in enumerate(counts) if c >= min_support}
    found: set[int] = set()
    out = PrimitiveScore(len(detectable), 0, len(detections), 0)  # error lists filled below
    n_false = 0
    for d in detections:
        own = point_surface[d.inliers]
        own = own[own >= 0]
        if len(own) == 0:
            n_false += 1
            continue
        si = int(np.bincount(own).argmax())
        s = surfaces[si]
        if s.kind != d.kind or (own == si).sum() < 0.5 * len(d.inliers):
            n_false += 1
            continue
        found.add(si)
        if d.kind == "plane":
            out.plane_normal_deg.append(_angle(d.model.normal, s.axis))
            continue
        axis_err = _angle(d.model.direction, s.axis)
        c = points[d.inliers].mean(axis=0)
        # distance between the axis lines, at the inliers' centroid
        centre = float(np.linalg.norm(_foot(c, d.model.point, d.model.direction) - _foot(c, s.point, s.axis)))
        rad = abs(float(d.model.radius) - s.radius)
        if s.radius <= 0.1 * part_length:
            out.hole_centre_mm.append(centre)
            out.hole_radius_mm.append(rad)
        else:
            out.cylinder_axis_deg.append(axis_err)
            out.cylinder_radius_mm.append(rad)
    return PrimitiveScore(len(detectable), len(found & detectable), len(detections), n_false,
                          out.plane_normal_deg, out.cylinder_axis_deg, out.cylinder_radius_mm,
                          out.hole_centre_mm, out.hole_radius_mm)
