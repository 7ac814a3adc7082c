"""Screened Poisson surface reconstruction (paper Formula 11) via adobe-lagrange.

Formula 11, ``div grad phi = div V``, is solved by Kazhdan & Hoppe's screened
Poisson reconstruction ("Screened Poisson Surface Reconstruction", ACM ToG
2013) as packaged by Adobe's Lagrange (PyPI ``adobe-lagrange``, module
``lagrange.poisson.mesh_from_oriented_points``). No solver is written here.

Why lagrange and not open3d: measured on this project's 2-core machine (table
in ``docs/reconstruct.md``, script ``python -m paramcad.reconstruct._bench_poisson``)
both give watertight single-component meshes on the sphere/torus/shell clouds
that can be reconstructed at all (neither on the 2 mm shell at 2,048 points);
lagrange's mean vertex distance to the true surface was 14-31 % lower (its
maximum was sometimes higher: 0.32 vs 0.23 mm on the 2,048-point sphere), it
took 0.3-1.0x open3d's time at depth 12 (the paper's), it runs on one thread by
itself (CPU time = wall time), and its wheel is 39 MB with no GL/USB system
libraries, against open3d-cpu's 105 MB plus libusb/libGL and an import chain
through dash and plotly.

Parameters (paper section II.D.1): octree ``depth`` 12, point (interpolation,
"screening") weight 0.001. The octree adapts to the sampling density, so depth
12 only bounds it: on 2,048 / 25,000 point clouds depth 10 and 12 gave the same
meshes (same vertex counts within 0.1 %).

After the solve, :func:`largest_component` keeps the largest edge-connected
component (by face count) and :func:`close_small_holes` fills holes of at most
``max_hole_size`` boundary vertices with lagrange's ``close_small_holes``: the
iso-surface extraction can leave a small hole where two sheets of the implicit
function come within one cell (seen on the 2 mm shell at 2,048 points: one
30-edge hole, even with exact normals). The mesh is never trimmed by density (that opens
holes); outliers are removed on the input points instead.
"""

from __future__ import annotations

import numpy as np

from paramcad.errors import GeometryError, PointCloudError
from paramcad.reconstruct.outliers import validate_points

__all__ = ["screened_poisson", "largest_component", "face_components", "close_small_holes"]


def _lagrange():
    try:
        import lagrange
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "paramcad.reconstruct.poisson needs the 'adobe-lagrange' package "
            "(pip install adobe-lagrange)"
        ) from exc
    return lagrange


def screened_poisson(
    points: np.ndarray,
    normals: np.ndarray,
    depth: int = 12,
    point_weight: float = 0.001,
    samples_per_node: float = 1.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Screened Poisson mesh of an oriented point cloud.

    points           : (n, 3) float, mm
    normals          : (n, 3) float, outward (need not be unit: only directions are used)
    depth            : maximum octree depth (paper: 12)
    point_weight     : screening / interpolation weight lambda (paper: 0.001)
    samples_per_node : minimum samples per octree leaf (Kazhdan's default 1.5)
    Returns (vertices (V, 3) float64 mm, faces (F, 3) int64), triangles oriented
    by the normals (outward normals give positive volume).
    """
    pts = validate_points(points, "points")
    nrm = validate_points(normals, "normals")
    if nrm.shape != pts.shape:
        raise PointCloudError(f"normals: shape {nrm.shape} does not match points {pts.shape}")
    if not (isinstance(depth, (int, np.integer)) and 1 <= depth <= 16):
        raise PointCloudError(f"depth: must be an integer in [1, 16], got {depth!r}")
    if not (np.isfinite(point_weight) and point_weight >= 0):
        raise PointCloudError(f"point_weight: must be finite and >= 0, got {point_weight}")
    if not (np.isfinite(samples_per_node) and samples_per_node > 0):
        raise PointCloudError(f"samples_per_node: must be finite and > 0, got {samples_per_node}")
    lg = _lagrange()
    mesh = lg.poisson.mesh_from_oriented_points(
        pts,
        np.ascontiguousarray(nrm),
        octree_depth=int(depth),
        samples_per_node=float(samples_per_node),
        interpolation_weight=float(point_weight),
    )
    v = np.array(mesh.vertices, dtype=np.float64)
    f = np.array(mesh.facets, dtype=np.int64)
    if f.ndim != 2 or f.shape[0] == 0:
        raise GeometryError("poisson: the reconstruction is empty (0 faces)")
    return v, f


def face_components(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Label of the edge-connected component of each face, (F,) int.

    Two faces are connected when they share an edge (vertex indices, so no
    merging of coincident vertices happens: ``process=False`` semantics).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64)
    nf = f.shape[0]
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edges.sort(axis=1)
    key = edges[:, 0] * np.int64(n_vertices) + edges[:, 1]
    face_of = np.tile(np.arange(nf), 3)
    order = np.argsort(key, kind="stable")
    key, face_of = key[order], face_of[order]
    same = key[1:] == key[:-1]
    a, b = face_of[:-1][same], face_of[1:][same]
    graph = coo_matrix((np.ones(a.size), (a, b)), shape=(nf, nf))
    _, labels = connected_components(graph, directed=False)
    return labels


def largest_component(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Keep the edge-connected component with the most faces; drop unused vertices.

    Returns (vertices (V', 3), faces (F', 3) reindexed, info) with info keys
    ``components`` (count before) and ``faces_dropped``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    labels = face_components(f, v.shape[0])
    counts = np.bincount(labels)
    keep_faces = f[labels == np.argmax(counts)]
    used = np.unique(keep_faces)
    remap = np.full(v.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    info = {"components": int(counts.size), "faces_dropped": int(f.shape[0] - keep_faces.shape[0])}
    return v[used], remap[keep_faces], info


def _boundary_edges(faces: np.ndarray) -> int:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int(np.count_nonzero(counts == 1))


def close_small_holes(
    vertices: np.ndarray, faces: np.ndarray, max_hole_size: int = 64
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Fill boundary loops of at most ``max_hole_size`` vertices (lagrange), triangulated.

    Returns (vertices, faces, info) with info keys ``boundary_edges_before`` and
    ``boundary_edges_after``. A closed mesh is returned as is, without a call.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    before = _boundary_edges(f)
    if before == 0:
        return v, f, {"boundary_edges_before": 0, "boundary_edges_after": 0}
    lg = _lagrange()
    mesh = lg.SurfaceMesh()
    mesh.add_vertices(np.ascontiguousarray(v))
    mesh.add_triangles(np.ascontiguousarray(f, dtype=np.uint32))
    lg.close_small_holes(mesh, max_hole_size=int(max_hole_size), triangulate_holes=True)
    v2 = np.array(mesh.vertices, dtype=np.float64)
    f2 = np.array(mesh.facets, dtype=np.int64)
    return v2, f2, {"boundary_edges_before": before, "boundary_edges_after": _boundary_edges(f2)}
