"""Closed-mesh checks: watertight, manifold, outward, no self-intersections.

:func:`check_mesh` runs every check and raises :class:`GeometryError` naming the
first one that failed; :func:`mesh_report` returns the same findings as a dict
without raising. Checks, in order:

``shape``            faces (F, 3) int in range, vertices (V, 3) finite, F > 0
``watertight``       trimesh with ``process=False`` (no vertex merging, which
                     would turn Poisson's zero-length edges into non-manifold
                     ones): every edge is shared by exactly two faces
``winding``          trimesh: the two faces of each edge traverse it in
                     opposite directions (consistent orientation)
``manifold3d``       manifold3d accepts the mesh as a manifold (status NoError)
``outward``          signed volume > 0 (divergence theorem: outward winding)
``self_intersection`` no two faces that share no vertex intersect (separating
                     axis test over 17 axes, exact for triangles; candidate
                     pairs from a KD-tree of face centroids plus box overlap).
                     Faces that share a vertex are not tested. Skipped (and
                     reported as ``None``) above ``max_faces_self_intersection``.
``fidelity``         only when the input ``points`` are given: at most
                     ``fidelity_share`` (1 %) of the vertices lie farther than
                     ``fidelity_ratio`` (6) x the median nearest-neighbour
                     spacing of the points from any point. The topological
                     checks cannot see a closed surface in the wrong place:
                     with mis-oriented normals Poisson can return a watertight
                     blob (2 mm shell at 2,048 points: +1,000 % volume, 6.5 mm
                     mean error, yet watertight in 2 of 3 seeds). Measured: on
                     good reconstructions (sphere, torus, shell; 2,048 / 25,000
                     points; noise 0 / 0.2 mm) no vertex was farther than 4.3
                     spacings; on those blobs 18-19 % were beyond 5.
``coverage``         only with ``points``, the other way round: at most
                     ``coverage_share`` (5 %) of the points lie farther than
                     ``fidelity_ratio`` spacings from the mesh (exact distance to
                     the triangles). Fidelity cannot see a surface that is
                     missing: a 2,048-point hub cap (seed 4001) whose Poisson
                     surface closed the wrong side of a thin sheet left 19.5 %
                     of its points beyond 6 spacings (up to 36), while six other
                     families' meshes of the same run left none (at most 4.4)
                     and meshes of three generated clouds 0.2-0.9 %.
``support``          only with ``points``: at most ``support_share`` (4 %) of the
                     mesh's area (20,000 samples uniform by area, fixed seed)
                     lies farther than ``support_ratio`` (3) spacings from every
                     point. Fidelity counts vertices beyond 6 spacings; the sheets
                     Poisson adds along walls thinner than the spacing (from
                     wrong normal signs) lie nearer, mostly within 2 spacings,
                     while 6 spacings are ~20 mm at 2,048 points. Random points
                     leave gaps: on a perfect mesh ~0.2 % of the area lies beyond
                     3 spacings. Measured on the 70 parts of the 2,048-point
                     evaluation set (docs/reconstruct.md, "Checks"): 60 meshes
                     had at most 3.2 % of their area beyond 3 spacings (56 under
                     1 %; 0.29-1.56 mm mean from the true surface, median 0.59);
                     the ten with sheets had 5.3-14.6 % (1.23-3.88 mm mean,
                     median 2.80), and every other check passed on them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from paramcad.errors import GeometryError

__all__ = [
    "mesh_report",
    "check_mesh",
    "raise_if_failed",
    "fidelity",
    "coverage",
    "support",
    "self_intersecting_pairs",
    "signed_volume",
]


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume, mm^3: sum over faces of det(a, b, c) / 6 (positive = outward)."""
    t = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def _tri_tri_overlap(t1: np.ndarray, t2: np.ndarray, tol: float) -> np.ndarray:
    """Separating axis test for triangle pairs, (m, 3, 3) each -> (m,) bool intersect.

    Axes: both face normals, the 9 edge-edge cross products and the 6 in-plane
    edge normals (needed for coplanar pairs). Near-zero axes are skipped. A pair
    whose projections overlap by less than ``tol`` on some axis counts as
    separated (touching is not intersecting).
    """
    e1 = np.stack([t1[:, 1] - t1[:, 0], t1[:, 2] - t1[:, 1], t1[:, 0] - t1[:, 2]], axis=1)
    e2 = np.stack([t2[:, 1] - t2[:, 0], t2[:, 2] - t2[:, 1], t2[:, 0] - t2[:, 2]], axis=1)
    n1 = np.cross(e1[:, 0], e1[:, 1])
    n2 = np.cross(e2[:, 0], e2[:, 1])
    axes = [n1[:, None], n2[:, None],
            np.cross(e1[:, :, None, :], e2[:, None, :, :]).reshape(-1, 9, 3),
            np.cross(n1[:, None, :], e1), np.cross(n2[:, None, :], e2)]
    ax = np.concatenate(axes, axis=1)  # (m, 17, 3)
    norm = np.sqrt(np.einsum("mak,mak->ma", ax, ax))
    scale = np.max(norm, axis=1, keepdims=True)
    valid = norm > 1e-9 * np.maximum(scale, 1e-300)
    ax = ax / np.where(valid, norm, 1.0)[:, :, None]
    p1 = np.matmul(ax, t1.transpose(0, 2, 1))  # (m, 17, 3): axis . vertex
    p2 = np.matmul(ax, t2.transpose(0, 2, 1))
    sep = (p1.max(axis=2) < p2.min(axis=2) + tol) | (p2.max(axis=2) < p1.min(axis=2) + tol)
    return ~np.any(sep & valid, axis=1)


def _plane_separated(t1: np.ndarray, t2: np.ndarray, tol: float) -> np.ndarray:
    """Cheap first pass: t2 lies strictly on one side of t1's plane, or vice versa."""
    out = np.zeros(t1.shape[0], dtype=bool)
    for a, b in ((t1, t2), (t2, t1)):
        n = np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        d = np.einsum("mk,mvk->mv", n, b - a[:, :1])
        out |= np.all(d > tol, axis=1) | np.all(d < -tol, axis=1)
    return out


def _ball_pairs(tree: Any, centres: np.ndarray, radii: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(k, 2) int pairs (ids[i], j) for every point j of ``tree`` within radii[i] of centres[i]."""
    hits = tree.query_ball_point(centres, r=radii)
    lens = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
    return np.stack([np.repeat(ids, lens),
                     np.fromiter((j for h in hits for j in h), dtype=np.int64, count=int(lens.sum()))], axis=1)


def self_intersecting_pairs(
    vertices: np.ndarray, faces: np.ndarray, chunk: int = 100_000
) -> np.ndarray:
    """Pairs of faces that intersect and share no vertex, (k, 2) int (k = 0: none)."""
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    cen = tri.mean(axis=1)
    rad = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)
    extent = float(np.ptp(v, axis=0).max()) if v.size else 0.0
    tol = 1e-9 * max(extent, 1.0)
    # candidate pairs: bounding spheres overlap, |c_a - c_b| <= r_a + r_b. One
    # query_pairs at 2 * max(r) would be swamped by a few large faces, so pairs
    # among the faces up to the 90th-percentile radius r_cut come from query_pairs,
    # and pairs with a larger face a from ball queries around it: a small face b
    # lies within r_a + r_cut, a large one no larger than a within 2 r_a. (Each
    # large face once queried r_a + max(r): on a 25,000-point knob's mesh being
    # untangled, r_cut 0.46 mm and a few faces of 10-20 mm, 8,400 balls of ~20 mm
    # took the process to 20 GB and the machine's OOM killer.)
    tree = cKDTree(cen)
    r_cut = float(np.quantile(rad, 0.9))
    pairs = tree.query_pairs(r=2.0 * r_cut + tol, output_type="ndarray").reshape(-1, 2)
    big = np.flatnonzero(rad > r_cut)
    if big.size:
        near_small = _ball_pairs(tree, cen[big], rad[big] + r_cut + tol, big)
        near_small = near_small[rad[near_small[:, 1]] <= r_cut]
        near_big = _ball_pairs(cKDTree(cen[big]), cen[big], 2.0 * rad[big] + tol, np.arange(big.size))
        near_big = big[near_big]
        near_big = near_big[(near_big[:, 0] != near_big[:, 1]) & (rad[near_big[:, 1]] <= rad[near_big[:, 0]])]
        pairs = np.concatenate([pairs, near_small, near_big])  # may repeat a pair: hits deduplicated
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    a, b = pairs[:, 0], pairs[:, 1]
    d = cen[a] - cen[b]
    close = np.einsum("ij,ij->i", d, d) <= (rad[a] + rad[b] + tol) ** 2
    a, b = a[close], b[close]
    share = np.any(f[a][:, :, None] == f[b][:, None, :], axis=(1, 2))
    a, b = a[~share], b[~share]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    box = np.all((lo[a] <= hi[b] + tol) & (lo[b] <= hi[a] + tol), axis=1)
    a, b = a[box], b[box]
    if a.size:
        keep = ~_plane_separated(tri[a], tri[b], tol)
        a, b = a[keep], b[keep]
    hits = []
    for s in range(0, a.size, chunk):
        aa, bb = a[s:s + chunk], b[s:s + chunk]
        m = _tri_tri_overlap(tri[aa], tri[bb], tol)
        hits.append(np.stack([aa[m], bb[m]], axis=1))
    if not hits:
        return np.zeros((0, 2), dtype=np.int64)
    return np.unique(np.sort(np.concatenate(hits), axis=1), axis=0)


def _spacing(tree: Any, points: np.ndarray) -> float:
    """Median nearest-neighbour distance of ``points`` (mm), ``tree`` their cKDTree."""
    return float(np.median(tree.query(points, k=2)[0][:, 1]))


def fidelity(vertices: np.ndarray, points: np.ndarray, ratio: float = 6.0) -> dict:
    """Distance of mesh vertices to the nearest input point, in point spacings.

    vertices : (V, 3) float, mm; points : (n, 3) float, mm (n >= 2)
    Returns ``spacing`` (median nearest-neighbour distance of the points, mm),
    ``max_ratio`` (largest vertex distance / spacing) and ``far_share`` (share
    of vertices farther than ``ratio`` spacings).
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    tree = cKDTree(pts)
    spacing = _spacing(tree, pts)
    d = tree.query(np.asarray(vertices, dtype=np.float64))[0] / max(spacing, 1e-300)
    return {"spacing": spacing, "max_ratio": float(d.max()), "far_share": float((d > ratio).mean())}


def coverage(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, ratio: float = 6.0) -> dict:
    """Distance of the input points to the mesh, in point spacings (``fidelity`` the other way).

    vertices : (V, 3) float, mm; faces : (F, 3) int; points : (n, 3) float, mm (n >= 2).
    Returns ``spacing`` (median nearest-neighbour distance of the points, mm),
    ``max_ratio`` (largest point distance / spacing) and ``far_share`` (share of points
    farther than ``ratio`` spacings from every triangle).
    """
    from scipy.spatial import cKDTree

    from paramcad.metrics import point_to_surface

    pts = np.asarray(points, dtype=np.float64)
    spacing = _spacing(cKDTree(pts), pts)
    d = point_to_surface(pts, np.asarray(vertices, dtype=np.float64), np.asarray(faces)) / max(spacing, 1e-300)
    return {"spacing": spacing, "max_ratio": float(d.max()), "far_share": float((d > ratio).mean())}


def support(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, ratio: float = 3.0,
            samples: int = 20_000) -> dict:
    """Share of the mesh's area farther than ``ratio`` point spacings from every input point.

    vertices : (V, 3) float, mm; faces : (F, 3) int; points : (n, 3) float, mm (n >= 2).
    The area is sampled at ``samples`` points uniform by area (``numpy`` seed 0, so the
    figure is a function of the mesh); a mesh without area is probed at its vertices.
    Returns ``spacing`` (median nearest-neighbour distance of the points, mm), ``max_ratio``
    (largest sample distance / spacing) and ``far_share`` (share of the area beyond ``ratio``
    spacings).
    """
    from scipy.spatial import cKDTree

    from paramcad.sampling import sample_surface

    pts = np.asarray(points, dtype=np.float64)
    tree = cKDTree(pts)
    spacing = _spacing(tree, pts)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    t = v[f]
    if np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum() > 0:
        probe = sample_surface(v, f, samples, np.random.default_rng(0))[0]
    else:
        probe = v
    d = tree.query(probe)[0] / max(spacing, 1e-300)
    return {"spacing": spacing, "max_ratio": float(d.max()), "far_share": float((d > ratio).mean())}


def _manifold3d_status(v: np.ndarray, f: np.ndarray) -> str:
    import manifold3d

    mesh = manifold3d.Mesh(
        vert_properties=np.ascontiguousarray(v, dtype=np.float32),
        tri_verts=np.ascontiguousarray(f, dtype=np.uint32),
    )
    try:
        status = manifold3d.Manifold(mesh).status()
    except Exception as exc:  # manifold3d >= 4 raises ManifoldError("Not manifold") instead
        if type(exc).__name__ != "ManifoldError":
            raise
        # the message spells the status name in words: "Not manifold" -> "NotManifold"
        return "".join(w[:1].upper() + w[1:] for w in str(exc).split()) or "ManifoldError"
    return str(status.name) if hasattr(status, "name") else str(status)


def mesh_report(
    vertices: np.ndarray,
    faces: np.ndarray,
    self_intersection: bool = True,
    max_faces_self_intersection: int = 400_000,
    points: np.ndarray | None = None,
    fidelity_ratio: float = 6.0,
    fidelity_share: float = 0.01,
    coverage_share: float | None = 0.05,
    support_ratio: float = 3.0,
    support_share: float | None = 0.04,
) -> dict:
    """All checks of the module docstring as a dict (never raises for a bad mesh).

    Keys: ``shape_ok``, ``n_vertices``, ``n_faces``, ``watertight``, ``winding``,
    ``manifold3d`` (status name, ``"NoError"`` when accepted), ``volume`` (mm^3),
    ``euler``, ``degenerate_faces``, ``self_intersections`` (count, or None when
    skipped), ``fidelity``, ``coverage`` and ``support`` (see :func:`fidelity`, :func:`coverage`,
    :func:`support`, only with ``points``; ``coverage_share`` / ``support_share`` None:
    reported, never failed),
    ``failed`` (names of failed checks, in order).
    """
    import trimesh

    v = np.asarray(vertices)
    f = np.asarray(faces)
    rep: dict = {"n_vertices": int(v.shape[0]) if v.ndim == 2 else 0,
                 "n_faces": int(f.shape[0]) if f.ndim == 2 else 0, "failed": []}
    shape_ok = (
        v.ndim == 2 and v.shape[1] == 3 and f.ndim == 2 and f.shape[1] == 3 and f.shape[0] > 0
        and np.issubdtype(f.dtype, np.integer) and bool(np.all(np.isfinite(v)))
        and int(f.min()) >= 0 and int(f.max()) < v.shape[0]
    )
    rep["shape_ok"] = bool(shape_ok)
    if not shape_ok:
        rep["failed"].append("shape")
        return rep
    v = v.astype(np.float64)
    f = f.astype(np.int64)
    tm = trimesh.Trimesh(v, f, process=False, validate=False)
    rep["watertight"] = bool(tm.is_watertight)
    rep["winding"] = bool(tm.is_winding_consistent)
    rep["manifold3d"] = _manifold3d_status(v, f)
    rep["volume"] = signed_volume(v, f)
    rep["euler"] = int(tm.euler_number)
    rep["degenerate_faces"] = int(np.count_nonzero(tm.area_faces <= 1e-12 * max(tm.scale, 1.0) ** 2))
    if self_intersection and f.shape[0] <= max_faces_self_intersection:
        rep["self_intersections"] = int(self_intersecting_pairs(v, f).shape[0])
    else:
        rep["self_intersections"] = None
    checks = [("watertight", rep["watertight"]), ("winding", rep["winding"]),
              ("manifold3d", rep["manifold3d"] == "NoError"),
              ("outward", rep["volume"] > 0),
              ("self_intersection", not rep["self_intersections"])]
    if points is not None:
        rep["fidelity"] = fidelity(v, points, fidelity_ratio)
        rep["fidelity"]["ratio"] = fidelity_ratio
        checks.append(("fidelity", rep["fidelity"]["far_share"] <= fidelity_share))
        rep["coverage"] = coverage(v, f, points, fidelity_ratio)
        rep["coverage"]["ratio"] = fidelity_ratio
        if coverage_share is not None:
            checks.append(("coverage", rep["coverage"]["far_share"] <= coverage_share))
        rep["support"] = support(v, f, points, support_ratio)
        rep["support"]["ratio"] = support_ratio
        if support_share is not None:
            checks.append(("support", rep["support"]["far_share"] <= support_share))
    for name, ok in checks:
        if not ok:
            rep["failed"].append(name)
    return rep


_MESSAGES = {
    "shape": "faces must be (F, 3) integers indexing finite (V, 3) vertices, F > 0",
    "watertight": "some edge is not shared by exactly two faces (trimesh, process=False)",
    "winding": "face winding is inconsistent across some edge (trimesh)",
    "manifold3d": "manifold3d rejects the mesh (status {manifold3d})",
    "outward": "signed volume {volume:.6g} mm^3 is not positive (faces point inward)",
    "self_intersection": "{self_intersections} pairs of non-adjacent faces intersect",
    "fidelity": "{fidelity[far_share]:.1%} of the vertices lie more than {fidelity[ratio]:g} point "
                "spacings ({fidelity[spacing]:.3g} mm) from every input point: the surface is "
                "not where the points are",
    "coverage": "{coverage[far_share]:.1%} of the input points lie more than {coverage[ratio]:g} point "
                "spacings ({coverage[spacing]:.3g} mm) from the mesh: the surface misses part of the cloud",
    "support": "{support[far_share]:.1%} of the mesh's area lies more than {support[ratio]:g} point spacings "
               "({support[spacing]:.3g} mm) from every input point: surface the cloud does not support "
               "(sheets; on walls thinner than the spacing, from wrong normal signs: denser points or outward "
               "normals given with the points mend it; CheckConfig(support_share=None), or the CLI's "
               "--no-support-check, keeps the mesh)",
}


def check_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    name: str = "mesh",
    self_intersection: bool = True,
    max_faces_self_intersection: int = 400_000,
) -> dict:
    """Run :func:`mesh_report`; raise GeometryError naming ``name`` and the first failed check.

    Returns the report when every check passes.
    """
    rep = mesh_report(vertices, faces, self_intersection, max_faces_self_intersection)
    raise_if_failed(rep, name)
    return rep


def raise_if_failed(report: dict, name: str = "mesh") -> None:
    """Raise GeometryError naming ``name`` and the first failed check of a :func:`mesh_report`."""
    if report["failed"]:
        first = report["failed"][0]
        detail = _MESSAGES[first].format(**report)
        rest = report["failed"][1:]
        others = f" (also failed: {', '.join(rest)})" if rest else ""
        raise GeometryError(f"{name}: check {first!r} failed: {detail}{others}")
