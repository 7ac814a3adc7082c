"""Analytic regions of a closed triangle mesh: planes and cylinders (step 1 of
:func:`paramcad.brep.segmentation.segment`).

Planes and cylinders are detected by RANSAC on the face centroids and normals
(area weights, :func:`paramcad.primitives.detect_primitives`), each reduced to
its largest edge-connected part, grown over neighbouring faces whose three
vertices lie within the inlier band and whose normal is within
``grow_angle_deg``, refitted by least squares (:func:`_refit_region`) and
peeled until every triangle's 7 barycentric points lie within
``analytic_fraction * tolerance``. Cylinder regions shorter than
``cylinder_min_axial_ratio`` radii or spanning less than
``cylinder_min_span_deg`` are dropped (a band of a sphere fits a cylinder too).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from paramcad.brep.config import BRepConfig
from paramcad.brep.mesh import MeshTopology
from paramcad.primitives import Cylinder, Plane, detect_primitives, fit_cylinder, fit_plane

__all__ = ["analytic_regions", "model_distance"]


def _vertex_areas(topo: MeshTopology) -> np.ndarray:
    va = np.zeros(len(topo.vertices))
    np.add.at(va, topo.faces.reshape(-1), np.repeat(topo.areas / 3.0, 3))
    return va


def model_distance(model: Plane | Cylinder, pts: np.ndarray) -> np.ndarray:
    """Unsigned distance (n,) mm of points (n, 3) to a plane or cylinder."""
    return np.abs(model.signed_distance(pts))


def _model_cos(model: Plane | Cylinder, pts: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    return np.abs(np.einsum("ij,ij->i", model.normal_at(pts), nrm))


_BARY = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [1 / 3, 1 / 3, 1 / 3]])


def _samples(topo: MeshTopology, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """7 barycentric points per triangle (vertices, edge midpoints, centroid) and area weights."""
    tri = topo.vertices[topo.faces[faces]]
    pts = np.einsum("sj,kjd->ksd", _BARY, tri).reshape(-1, 3)
    return pts, np.repeat(topo.areas[faces] / 7.0, 7)


def _refit_region(model: Plane | Cylinder, topo: MeshTopology, faces: np.ndarray, va: np.ndarray) -> Plane | Cylinder:
    """Least-squares refit of a primitive on its region.

    Planes on the 7 surface samples of every triangle (area weights).
    Cylinders on the region's vertices (vertex-area weights): a tessellation's
    vertices lie on the true surface and its facets inside a convex one, so
    fitting the facets would shrink the radius by part of their depth and
    break the tangency with neighbouring planes (fillets), leaving gaps at
    the shared edges. The facets' depth then shows in the deviation.
    """
    if isinstance(model, Plane):
        pts, w = _samples(topo, faces)
        pl = fit_plane(pts, w)
        return pl if pl.normal @ model.normal >= 0 else Plane(-pl.normal, -pl.offset)
    verts = np.unique(topo.faces[faces].reshape(-1))
    try:
        return fit_cylinder(topo.vertices[verts], weights=va[verts], initial=model)
    except Exception:  # degenerate region: keep the RANSAC model
        return model


def _max_sample_distance(model: Plane | Cylinder, topo: MeshTopology, faces: np.ndarray) -> np.ndarray:
    """Largest distance of each face's 7 samples to the model, (len(faces),)."""
    pts, _ = _samples(topo, faces)
    return model_distance(model, pts).reshape(-1, 7).max(axis=1)


def _cylinder_extent_ok(model: Cylinder, pts: np.ndarray, config: BRepConfig) -> bool:
    t, _, radial = model.radial(pts)
    if t.max() - t.min() < config.cylinder_min_axial_ratio * model.radius:
        return False
    e1 = radial[0]
    e2 = np.cross(model.direction, e1)
    ang = np.sort(np.arctan2(radial @ e2, radial @ e1))
    gaps = np.diff(np.concatenate([ang, [ang[0] + 2 * np.pi]]))
    span = 2 * np.pi - gaps.max()
    return bool(np.degrees(span) >= config.cylinder_min_span_deg)


def analytic_regions(
    topo: MeshTopology, config: BRepConfig
) -> tuple[np.ndarray, list[Plane | Cylinder]]:
    """Primitive index per face, region (F,) int (-1: free-form), and the primitives."""
    n = len(topo.faces)
    region = np.full(n, -1, dtype=np.int64)
    if not config.detect_analytic:
        return region, []
    total = float(topo.areas.sum())
    f_all = np.repeat(np.arange(n), 3)
    g_all = topo.twin_face.reshape(-1)
    full = coo_matrix((np.ones(len(f_all)), (f_all, g_all)), shape=(n, n)).tocsr()

    def largest_component(idx: np.ndarray) -> np.ndarray:
        sub = full[idx][:, idx]
        _, comp = connected_components(sub, directed=False)
        area = np.bincount(comp, weights=topo.areas[idx])
        return idx[comp == int(np.argmax(area))]

    lo, hi = topo.vertices.min(axis=0), topo.vertices.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    dist_thr = config.inlier_distance

    def accept(model: Plane | Cylinder, idx: np.ndarray) -> bool:
        if isinstance(model, Plane):
            return True
        verts = np.unique(topo.faces[idx].reshape(-1))
        return _cylinder_extent_ok(model, topo.vertices[verts], config)

    dets = detect_primitives(
        topo.centroids,
        topo.normals,
        weights=topo.areas,
        distance_threshold=dist_thr,
        angle_threshold_deg=config.primitive_angle_deg,
        min_support=config.min_primitive_fraction * total,
        radius_range=(3.0 * topo.mean_edge_length, config.max_cylinder_radius_ratio * diag),
        component=largest_component,
        accept=accept,
        seed=config.seed,
    )
    va = _vertex_areas(topo)
    cos_grow = np.cos(np.radians(config.grow_angle_deg))
    max_dev = config.analytic_fraction * config.tolerance
    models: list[Plane | Cylinder] = []
    for det in dets:
        faces = det.inliers[region[det.inliers] < 0]
        if len(faces) == 0:
            continue
        model = _refit_region(det.model, topo, faces, va)
        grow_thr, peel_thr = dist_thr, max_dev
        member = np.zeros(n, dtype=bool)
        member[faces] = True
        for _ in range(3):  # grow, refit
            while True:
                cand = np.unique(topo.twin_face[member].reshape(-1))
                cand = cand[~member[cand] & (region[cand] < 0)]
                if len(cand) == 0:
                    break
                d = model_distance(model, topo.vertices[topo.faces[cand]].reshape(-1, 3)).reshape(-1, 3).max(axis=1)
                c = _model_cos(model, topo.centroids[cand], topo.normals[cand])
                ok = cand[(d <= grow_thr) & (c >= cos_grow)]
                if len(ok) == 0:
                    break
                member[ok] = True
            model = _refit_region(model, topo, np.flatnonzero(member), va)
        # peel faces with a vertex beyond the analytic tolerance, keep the largest part
        for _ in range(5):
            faces = np.flatnonzero(member)
            bad = _max_sample_distance(model, topo, faces) > peel_thr
            if not bad.any():
                break
            member[faces[bad]] = False
            if not member.any():
                break
            member[:] = False
            member[largest_component(faces[~bad])] = True
            model = _refit_region(model, topo, np.flatnonzero(member), va)
        faces = np.flatnonzero(member)
        if len(faces) < 3 * max(config.min_patch_faces, 1) or topo.areas[faces].sum() < config.min_primitive_fraction * total:
            continue
        if _max_sample_distance(model, topo, faces).max() > peel_thr:
            continue
        if isinstance(model, Cylinder):
            verts = np.unique(topo.faces[faces].reshape(-1))
            if not _cylinder_extent_ok(model, topo.vertices[verts], config):
                continue
        region[faces] = len(models)
        models.append(model)
    return region, models
