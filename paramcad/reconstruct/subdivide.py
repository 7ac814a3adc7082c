"""Loop subdivision where the mesh is too coarse for the B-Rep tolerance (ours).

A Poisson mesh is piecewise flat. Where it bends sharply between two ~1 mm triangles, any
smooth surface through its vertices misses the triangles themselves by the sagitta of the
bend, about ``d * theta / 8`` (d the distance between the two faces' centroids, theta the
angle between their normals, in radians: the chord-to-arc height of an arc of angle
theta over a chord d). The B-Rep stage fits smooth B-spline patches to the mesh and is held
to 0.05 mm of it (samples on the triangles, not only at the vertices), so where that
sagitta is above the tolerance no patch layout can meet it. On a 2,048-point mounting
bracket (90,708 faces) 3.2 % of the edges were over 0.05 mm, and an interior edge over it
touched a face that missed the tolerance in 64 % of cases (under 0.01 mm: 2 %).

:func:`subdivide_coarse` runs Loop subdivision (Loop 1987, ``trimesh.remesh.subdivide_loop``:
every triangle into four, vertices moved towards the smooth limit surface), which halves
the edges and the bend per edge, so the sagitta falls about fourfold (the bracket: 3.2 % ->
0.0 % of edges over 0.05 mm, 0.3 % over 0.03 mm), while the share of edges over
``max_sagitta`` is above ``max_share`` and the result stays within ``max_faces``.
"""

from __future__ import annotations

import numpy as np

from paramcad.errors import GeometryError

__all__ = ["edge_sagitta", "subdivide_coarse"]


def edge_sagitta(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(E,) mm: ``d * theta / 8`` for every interior edge (module docstring).

    vertices : (V, 3) float, mm; faces : (F, 3) int. One value per pair of faces sharing
    an edge (``trimesh.Trimesh.face_adjacency`` order).
    """
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    pairs = mesh.face_adjacency
    c = mesh.triangles_center
    d = np.linalg.norm(c[pairs[:, 0]] - c[pairs[:, 1]], axis=1)
    return d * mesh.face_adjacency_angles / 8.0


def subdivide_coarse(
    vertices: np.ndarray,
    faces: np.ndarray,
    max_sagitta: float = 0.025,
    max_share: float = 0.01,
    max_faces: int = 600_000,
    max_iterations: int = 1,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Loop-subdivide while more than ``max_share`` of the edges bend by more than ``max_sagitta``.

    vertices : (V, 3) float, mm; faces : (F, 3) int, closed and manifold
    max_sagitta : mm (ours: half the B-Rep's 0.05 mm tolerance)
    max_share : the share of edges allowed over it
    max_faces : no subdivision whose result would have more faces (4x per step)
    max_iterations : at most this many subdivisions
    Returns (vertices (V', 3) float64, faces (F', 3) int64, info) with info keys
    ``iterations``, ``share_before`` / ``share_after`` (edges over ``max_sagitta``),
    ``faces_before`` / ``faces_after`` and ``stopped`` ("fine", "max_faces" or
    "max_iterations").
    """
    import trimesh

    if not (max_sagitta > 0 and 0 <= max_share < 1 and max_faces > 0 and max_iterations >= 0):
        raise GeometryError(f"subdivide_coarse: need max_sagitta > 0 mm, 0 <= max_share < 1, max_faces > 0 and "
                            f"max_iterations >= 0, got {max_sagitta}, {max_share}, {max_faces}, {max_iterations}")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    share = float(np.mean(edge_sagitta(v, f) > max_sagitta)) if len(f) else 0.0
    info: dict = {"iterations": 0, "share_before": share, "faces_before": int(len(f)), "stopped": "fine"}
    while share > max_share:
        if info["iterations"] >= max_iterations:
            info["stopped"] = "max_iterations"
            break
        if 4 * len(f) > max_faces:
            info["stopped"] = "max_faces"
            break
        v, f = trimesh.remesh.subdivide_loop(v, f, iterations=1)
        v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
        info["iterations"] += 1
        share = float(np.mean(edge_sagitta(v, f) > max_sagitta))
    if not np.all(np.isfinite(v)):
        raise GeometryError("subdivide_coarse: produced non-finite vertices")
    info.update(share_after=share, faces_after=int(len(f)))
    return v, f, info
