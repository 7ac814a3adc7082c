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

__all__ = ["TruthSurface", "PrimitiveScore", "truth_surfaces", "sample_faces", "score_detections",
           "BLEND_PARAMETERS", "blend_values", "face_radii", "BlendScore", "score_blends"]

# Family parameters that are blend radii (mm): fillets, rounded corners, bends, profile arcs.
BLEND_PARAMETERS: tuple[str, ...] = ("corner_radius", "top_fillet", "rear_edge_radius", "flange_fillet", "top_blend",
                                     "boss_blend", "bend_radius", "plate_corner_radius", "boss_fillet", "crown_blend",
                                     "shoulder_blend", "recess_blend")
_WALL_PARAMETERS: tuple[str, ...] = ("wall", "thickness")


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


def blend_values(params: Any) -> tuple[float, ...]:
    """The blend radii (mm) a family part's faces can have: every ``BLEND_PARAMETERS`` value r > 0
    and its offsets r - w, r + w by the wall (``wall`` or ``thickness``): the inner and outer sides
    of a filleted shell or a bent sheet."""
    vals = [float(getattr(params, n)) for n in BLEND_PARAMETERS if hasattr(params, n)]
    walls = [float(getattr(params, n)) for n in _WALL_PARAMETERS if hasattr(params, n)]
    out = {round(v + s * w, 6) for v in vals if v > 0 for w in (walls or [0.0]) for s in (-1, 0, 1)}
    return tuple(sorted(v for v in out if v > 1e-6))


def face_radii(faces: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    """Per face: kind (F,) int and radius (F,) mm.

    kind: 0 other, 1 cylinder, 2 torus, 3 revolved circular arc, 4 extruded circular
    arc (radius: cylinder radius, torus minor radius, the arc's radius), 5 revolved or
    extruded other profile (the G2 blends of the generators: no constant radius, 0)."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.GeomAbs import (GeomAbs_Circle, GeomAbs_Cylinder, GeomAbs_SurfaceOfExtrusion,
                             GeomAbs_SurfaceOfRevolution, GeomAbs_Torus)

    kind = np.zeros(len(faces), dtype=np.int64)
    radius = np.zeros(len(faces))
    for i, fm in enumerate(faces):
        s = BRepAdaptor_Surface(fm.face)
        t = s.GetType()
        if t == GeomAbs_Cylinder:
            kind[i], radius[i] = 1, float(s.Cylinder().Radius())
        elif t == GeomAbs_Torus:
            kind[i], radius[i] = 2, float(s.Torus().MinorRadius())
        elif t in (GeomAbs_SurfaceOfRevolution, GeomAbs_SurfaceOfExtrusion):
            c = s.BasisCurve()
            if c.GetType() == GeomAbs_Circle:
                kind[i] = 3 if t == GeomAbs_SurfaceOfRevolution else 4
                radius[i] = float(c.Circle().Radius())
            else:
                kind[i] = 5
    return kind, radius


@dataclass(frozen=True)
class BlendScore:
    """Blend fits of one part.

    n_truth : true blend faces with >= min_points samples; n_found : those matched;
    n_fitted : fits; n_false : fits on no blend face; n_g2 : fits on G2 blend faces
    (kind 5 of ``face_radii``: no constant radius, scored against the nearest nominal
    value in ``g2_relative``). Per true positive: radius error (mm), true radius (mm),
    face kind.
    """

    n_truth: int
    n_found: int
    n_fitted: int
    n_false: int
    n_g2: int = 0
    radius_error_mm: list[float] = field(default_factory=list)
    true_radius_mm: list[float] = field(default_factory=list)
    face_kind: list[int] = field(default_factory=list)
    g2_relative: list[float] = field(default_factory=list)


def score_blends(blends: list[Any], point_face: np.ndarray, kind: np.ndarray, radius: np.ndarray,
                 values: tuple[float, ...], min_points: int, tol: float = 1e-3) -> BlendScore:
    """Match blend fits to true blend faces by inlier majority.

    A true blend face: a face of kind 1-4 (``face_radii``) whose radius is one of
    ``values`` (``blend_values``, within ``tol`` mm). A fit is a true positive when the
    face holding most of its inliers is a true blend face and holds at least half of them.
    """
    is_blend = (kind >= 1) & (kind <= 4) & np.array([any(abs(r - v) <= tol for v in values) for r in radius],
                                                      dtype=bool)
    counts = np.bincount(point_face, minlength=len(kind))
    truth = {int(f) for f in np.flatnonzero(is_blend & (counts >= min_points))}
    found: set[int] = set()
    err, true_r, fk, g2 = [], [], [], []
    n_false = n_g2 = 0
    for b in blends:
        own = point_face[b.inliers]
        f = int(np.bincount(own).argmax())
        if (own == f).sum() >= 0.5 * len(b.inliers) and kind[f] == 5 and values:
            n_g2 += 1
            g2.append(min(abs(b.radius - v) / v for v in values))
            continue
        if not is_blend[f] or (own == f).sum() < 0.5 * len(b.inliers):
            n_false += 1
            continue
        found.add(f)
        err.append(abs(float(b.radius) - float(radius[f])))
        true_r.append(float(radius[f]))
        fk.append(int(kind[f]))
    return BlendScore(len(truth), len(found & truth), len(blends), n_false, n_g2, err, true_r, fk, g2)
