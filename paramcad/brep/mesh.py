"""Triangle-mesh topology for the B-Rep stage: checks, half-edges, refinement.

A mesh is ``vertices (V, 3) float, mm`` and ``faces (F, 3) int``, oriented
outward (right-hand normals point out of the material). Half-edge ``k`` of face
``f`` runs from ``faces[f, k]`` to ``faces[f, (k + 1) % 3]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from paramcad.errors import GeometryError

__all__ = ["MeshTopology", "check_closed_mesh", "mesh_topology", "refine_longest_edges", "mesh_volume_area"]


@dataclass(frozen=True)
class MeshTopology:
    """Derived arrays of a closed, manifold, oriented triangle mesh.

    edges : (E, 2) int, undirected edges, ``edges[:, 0] < edges[:, 1]``.
    face_edges : (F, 3) int, edge id of half-edge k of every face.
    twin_face : (F, 3) int, the face on the other side of half-edge k.
    normals : (F, 3) float, unit right-hand normals; areas : (F,) mm^2;
    centroids : (F, 3) mm.
    vertex_faces : CSR-like (offsets (V+1,), faces) of the faces around each vertex.
    """

    vertices: np.ndarray = field(repr=False)
    faces: np.ndarray = field(repr=False)
    edges: np.ndarray = field(repr=False)
    face_edges: np.ndarray = field(repr=False)
    twin_face: np.ndarray = field(repr=False)
    normals: np.ndarray = field(repr=False)
    areas: np.ndarray = field(repr=False)
    centroids: np.ndarray = field(repr=False)
    vf_offsets: np.ndarray = field(repr=False)
    vf_faces: np.ndarray = field(repr=False)

    def faces_of_vertex(self, v: int) -> np.ndarray:
        return self.vf_faces[self.vf_offsets[v] : self.vf_offsets[v + 1]]

    @property
    def mean_edge_length(self) -> float:
        e = self.vertices[self.edges[:, 1]] - self.vertices[self.edges[:, 0]]
        return float(np.linalg.norm(e, axis=1).mean())


def mesh_volume_area(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, float]:
    """Signed volume (mm^3, divergence theorem) and area (mm^2) of a closed mesh."""
    t = vertices[faces]
    vol = float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)
    area = float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())
    return vol, area


def _half_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = faces.reshape(-1)
    b = faces[:, [1, 2, 0]].reshape(-1)
    return a, b


def check_closed_mesh(vertices: object, faces: object) -> tuple[np.ndarray, np.ndarray]:
    """Validate a closed, manifold, consistently outward-oriented triangle mesh.

    Returns (vertices float64 (V, 3), faces int64 (F, 3)). Raises GeometryError
    naming the first failed check: shape, empty, finite, index range,
    degenerate faces, every edge in exactly two faces traversed in opposite
    directions (closed and oriented), manifold vertices (one fan of faces
    around each used vertex), positive signed volume (outward).
    """
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"vertices: not a numeric array ({exc})") from exc
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise GeometryError(f"vertices: expected shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise GeometryError(f"faces: expected shape (F, 3), got {f.shape}")
    if len(v) == 0 or len(f) == 0:
        raise GeometryError(f"mesh is empty ({len(v)} vertices, {len(f)} faces)")
    if not np.isfinite(v).all():
        raise GeometryError(f"vertices: {int((~np.isfinite(v)).any(axis=1).sum())} vertices are not finite")
    if not np.issubdtype(f.dtype, np.integer):
        raise GeometryError(f"faces: expected integer vertex indices, got dtype {f.dtype}")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise GeometryError(f"faces: indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]")
    t = v[f]
    cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    scale = float(np.abs(v).max()) + 1.0
    degen = int((area2 <= 1e-14 * scale * scale).sum())
    if degen:
        raise GeometryError(f"faces: {degen} degenerate (zero-area or repeated-vertex) triangles")
    a, b = _half_edges(f)
    n = len(v)
    key = a * n + b
    uk, cnt = np.unique(key, return_counts=True)
    if (cnt > 1).any():
        raise GeometryError(
            f"mesh is not oriented consistently or not manifold: {int((cnt > 1).sum())} directed edges occur twice"
        )
    twin = b * n + a
    has_twin = np.isin(twin, uk)
    if not has_twin.all():
        raise GeometryError(f"mesh is not closed: {int((~has_twin).sum())} boundary (free) edges")
    # manifold vertices: the corners around each vertex form one cycle
    he = np.arange(len(a))
    order = np.argsort(key)
    twin_he = order[np.searchsorted(key[order], twin)]
    # corner of half-edge h (a -> b) at vertex a; the previous half-edge in its face ends at a
    prev = (he // 3) * 3 + (he % 3 + 2) % 3  # half-edge (c -> a) of the same face
    # rotate around a: from half-edge (a -> b) to twin of prev, which leaves a in the next face
    nxt = twin_he[prev]
    g = coo_matrix((np.ones(len(he)), (he, nxt)), shape=(len(he), len(he)))
    ncomp, comp = connected_components(g, directed=False)
    fans = np.unique(np.column_stack([a, comp]), axis=0)
    per_vertex = np.bincount(fans[:, 0], minlength=n)
    if (per_vertex > 1).any():
        raise GeometryError(f"mesh is not manifold: {int((per_vertex > 1).sum())} vertices join separate fans of faces")
    vol = float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)
    if not vol > 0:
        raise GeometryError(f"mesh is not outward oriented: signed volume {vol:.6g} mm^3 <= 0")
    return v, f


def mesh_topology(vertices: np.ndarray, faces: np.ndarray) -> MeshTopology:
    """Half-edge arrays of a mesh already checked by :func:`check_closed_mesh`."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b = _half_edges(f)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    n = len(v)
    ekey = lo * n + hi
    uk, inv = np.unique(ekey, return_inverse=True)
    edges = np.column_stack([uk // n, uk % n])
    face_edges = inv.reshape(-1, 3)
    # the two half-edges of every edge
    he = np.arange(len(a))
    order = np.argsort(inv, kind="stable")
    pair = order.reshape(-1, 2)  # rows: the 2 half-edges of edge e (closed mesh)
    twin_he = np.empty(len(a), dtype=np.int64)
    twin_he[pair[:, 0]] = pair[:, 1]
    twin_he[pair[:, 1]] = pair[:, 0]
    twin_face = (twin_he // 3).reshape(-1, 3)
    t = v[f]
    cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    normals = cross / np.maximum(norm, 1e-300)[:, None]
    vf = f.reshape(-1)
    order_v = np.argsort(vf, kind="stable")
    counts = np.bincount(vf, minlength=n)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    del he
    return MeshTopology(
        vertices=v,
        faces=f,
        edges=edges,
        face_edges=face_edges,
        twin_face=twin_face,
        normals=normals,
        areas=0.5 * norm,
        centroids=t.mean(axis=1),
        vf_offsets=offsets,
        vf_faces=order_v // 3,
    )


def refine_longest_edges(
    vertices: np.ndarray, faces: np.ndarray, max_edge: float, max_rounds: int = 200
) -> tuple[np.ndarray, np.ndarray]:
    """Split edges longer than ``max_edge`` (mm) at their midpoints (Rivara bisection).

    Every round splits, at once, each edge that is longer than ``max_edge``
    and the longest edge of both its faces (so no face is split twice in a
    round); each of its two faces becomes two. New vertices lie on the old
    triangles, so the surface (the point set) does not change: this only
    makes long slivers of a CAD tessellation usable for segmentation.
    Orientation and closedness are kept.
    """
    v = np.asarray(vertices, dtype=np.float64).copy()
    f = np.asarray(faces, dtype=np.int64).copy()
    if not (np.isfinite(max_edge) and max_edge > 0):
        raise GeometryError(f"max_edge must be a positive number of mm, got {max_edge!r}")
    for _ in range(max_rounds):
        topo_a = f.reshape(-1)
        topo_b = f[:, [1, 2, 0]].reshape(-1)
        length = np.linalg.norm(v[topo_b] - v[topo_a], axis=1).reshape(-1, 3)
        n = len(v)
        lo = np.minimum(topo_a, topo_b)
        hi = np.maximum(topo_a, topo_b)
        ekey = (lo * n + hi).reshape(-1, 3)
        # longest edge of every face (ties: the smaller edge key)
        tie = length - 1e-12 * (ekey / max(ekey.max(), 1))
        k_long = np.argmax(tie, axis=1)
        fl = np.arange(len(f))
        lkey = ekey[fl, k_long]
        llen = length[fl, k_long]
        uk, cnt = np.unique(lkey, return_counts=True)
        terminal = uk[cnt == 2]  # the longest edge of both of its faces
        sel = np.isin(lkey, terminal) & (llen > max_edge)
        if not sel.any():
            break
        sel_keys, inv = np.unique(lkey[sel], return_inverse=True)
        a_v, b_v = sel_keys // n, sel_keys % n
        mid = 0.5 * (v[a_v] + v[b_v])
        new_ids = n + np.arange(len(sel_keys))
        v = np.vstack([v, mid])
        fs = np.flatnonzero(sel)
        k = k_long[fs]
        m = new_ids[inv]
        p0 = f[fs, k]
        p1 = f[fs, (k + 1) % 3]
        p2 = f[fs, (k + 2) % 3]
        f1 = np.column_stack([p0, m, p2])
        f2 = np.column_stack([m, p1, p2])
        keep = np.ones(len(f), dtype=bool)
        keep[fs] = False
        f = np.vstack([f[keep], f1, f2])
    return v, f
