"""Snapping a mesh's planar and cylindrical regions onto their primitives (ours, not in the paper).

Why. A screened-Poisson surface of a flat face is not flat: it wiggles by
a few hundredths of a mm (median 0.02 mm, P90 0.1 mm over 2 mm balls on a
25,000-point mounting bracket), more than the B-Rep stage's analytic band
(0.03 mm for its 0.05 mm tolerance). There no plane is found, every face
becomes a B-spline and the patch count runs into thousands (the bracket's 23
true faces gave 1,983 free-form patches, none analytic). The part's faces
are planes and cylinders; the wiggle is reconstruction noise.

What (:func:`snap_to_primitives`).

1. Vertex normals: trimesh's area-weighted ones, averaged over about
   ``normal_radius`` mm of surface, never across a crease (the face-to-face
   wiggle of Poisson normals otherwise fails the angle test).
2. RANSAC planes and cylinders (:func:`paramcad.primitives.detect_primitives`)
   on the vertices, weighted by vertex area, with the band ``distance`` mm
   and ``angle_deg``; a model needs ``min_area`` of the mesh's area, a
   cylinder a radius of at most half the bounding-box diagonal.
3. A vertex snaps to its primitive when it is an inlier, lies within
   ``distance`` of it, and every one of its neighbours is an inlier of the
   same primitive: the ring at a region's rim stays where Poisson put it,
   so fillets and creases between two regions are not pulled onto either.
4. Snapped vertices are projected onto the primitive (a move of at most
   ``distance``).

The move is reported (``info["max_move"]``, mm); the caller's checks then
verify that the mesh is still watertight, manifold and free of
self-intersections. Pure numpy/scipy/trimesh.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.sparse import coo_matrix

from paramcad.errors import GeometryError
from paramcad.primitives import detect_primitives

__all__ = ["averaged_vertex_normals", "snap_to_primitives"]


def averaged_vertex_normals(mesh: trimesh.Trimesh, radius: float = 2.0, crease_deg: float = 30.0) -> np.ndarray:
    """(V, 3) unit vertex normals averaged over about ``radius`` mm, never across a crease.

    Start: trimesh's area-weighted vertex normals. Then ``ceil((radius / mean
    edge)^2)`` rounds (a diffusion's reach grows as the square root of its
    rounds) of n_i <- n_i + sum of the 1-ring n_j that lie within ``crease_deg``
    of n_i, normalised. radius 0 returns the start.
    """
    n = np.asarray(mesh.vertex_normals, dtype=np.float64)
    e = np.asarray(mesh.edges_unique)
    if radius <= 0 or len(e) == 0:
        return n
    edge = float(np.asarray(mesh.edges_unique_length).mean())
    rounds = int(np.ceil((radius / max(edge, 1e-12)) ** 2))
    V = len(mesh.vertices)
    i, j = np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]]
    cos_max = np.cos(np.radians(crease_deg))
    for _ in range(rounds):
        w = (np.einsum("ij,ij->i", n[i], n[j]) > cos_max).astype(np.float64)
        n = n + coo_matrix((w, (i, j)), shape=(V, V)).tocsr() @ n
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return n


def snap_to_primitives(
    vertices: object,
    faces: object,
    distance: float = 0.2,
    angle_deg: float = 10.0,
    min_area: float = 0.01,
    normal_radius: float = 2.0,
    kinds: tuple[str, ...] = ("plane", "cylinder"),
    seed: int = 0,
) -> tuple[np.ndarray, dict]:
    """Move the vertices inside planar and cylindrical regions onto their primitive.

    vertices : (V, 3) float, mm; faces : (F, 3) int (a closed mesh is not required).
    distance : band of the detection and largest move, mm; angle_deg : normal threshold;
    min_area : least area of a region, share of the mesh's area; normal_radius : mm,
    see :func:`averaged_vertex_normals`.
    Returns ((V, 3) vertices, info) with info keys ``primitives`` (kinds in the order
    found), ``snapped`` (share of vertices moved), ``max_move`` and ``mean_move`` (mm).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or not np.all(np.isfinite(v)):
        raise GeometryError(f"snap: vertices must be a non-empty finite (V, 3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
        raise GeometryError(f"snap: faces must be a non-empty (F, 3) array of vertex ids, got shape {f.shape}")
    if not (distance > 0 and 0 < angle_deg < 90 and 0 < min_area < 1):
        raise GeometryError(f"snap: need distance > 0 mm, 0 < angle_deg < 90 and 0 < min_area < 1, got "
                            f"{distance}, {angle_deg}, {min_area}")
    mesh = trimesh.Trimesh(v, f, process=False)
    nrm = averaged_vertex_normals(mesh, normal_radius)
    area = np.zeros(len(v))
    np.add.at(area, f.reshape(-1), np.repeat(mesh.area_faces / 3.0, 3))
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))  # a flat face also fits a huge cylinder: cap the radius
    dets = detect_primitives(v, nrm, weights=area, kinds=kinds, distance_threshold=distance,
                             angle_threshold_deg=angle_deg, min_support=min_area * float(area.sum()),
                             radius_range=(0.0, 0.5 * diag), seed=seed)
    label = np.full(len(v), -1, dtype=np.int64)
    for i, d in enumerate(dets):
        label[d.inliers] = i
    e = np.asarray(mesh.edges_unique)
    mixed = label[e[:, 0]] != label[e[:, 1]]
    rim = np.zeros(len(v), dtype=bool)
    rim[e[mixed].ravel()] = True
    out = v.copy()
    moved = np.zeros(len(v))
    for i, d in enumerate(dets):
        s = np.flatnonzero((label == i) & ~rim)
        if len(s) == 0:
            continue
        s = s[np.abs(d.model.signed_distance(v[s])) <= distance]
        p = d.model.project(v[s])
        moved[s] = np.linalg.norm(p - v[s], axis=1)
        out[s] = p
    snapped = moved > 0
    return out, {
        "primitives": [d.kind for d in dets],
        "snapped": float(snapped.mean()),
        "max_move": float(moved.max(initial=0.0)),
        "mean_move": float(moved[snapped].mean()) if snapped.any() else 0.0,
    }
