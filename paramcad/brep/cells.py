"""Face-graph primitives of the segmentation: edge costs, compact labels, normals averaged
over a scale, Gauss-map areas and geodesic k-means cells.

Pure functions over a :class:`~paramcad.brep.mesh.MeshTopology` and per-face arrays;
used by :mod:`paramcad.brep.segmentation` (the first segmentation),
:mod:`paramcad.brep.validity` (the disc rules) and :mod:`paramcad.brep.refine`.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from paramcad.brep.config import BRepConfig
from paramcad.brep.mesh import MeshTopology

__all__ = ["edge_weights", "relabel", "relabel_with", "patches_holding", "scale_normals", "gauss_map_areas",
           "face_curvature", "geodesic_kmeans"]


# --------------------------------------------------------------- face graph


def edge_weights(topo: MeshTopology, config: BRepConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face-graph edges ``(f, g, w)``, each (3F,): face, neighbour across each side, and the
    cost, centroid distance (mm) times ``1 + crease_weight (1 - n_f . n_g)``."""
    f = np.repeat(np.arange(len(topo.faces)), 3)
    g = topo.twin_face.reshape(-1)
    d = np.linalg.norm(topo.centroids[f] - topo.centroids[g], axis=1)
    cos = np.einsum("ij,ij->i", topo.normals[f], topo.normals[g])
    w = d * (1.0 + config.crease_weight * (1.0 - cos)) + 1e-9
    return f, g, w


def relabel(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compact labels 0..P-1 in order of first face; returns (labels, old label of each new one)."""
    uniq, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty(len(uniq), dtype=np.int64)
    rank[order] = np.arange(len(uniq))
    return rank[inv], uniq[order]


def relabel_with(labels: np.ndarray, prim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`relabel` and the primitive (P,) of every new label."""
    new, old = relabel(labels)
    return new, prim[old]


def patches_holding(labels: np.ndarray, faces: np.ndarray | None, p: int) -> np.ndarray:
    """(p,) bool: the patches of ``labels`` (F,) that hold one of the faces in the mask
    ``faces`` (F,) bool (all False for None)."""
    if faces is None:
        return np.zeros(p, dtype=bool)
    return np.bincount(labels, weights=faces, minlength=p)[:p] > 0


# ----------------------------------------------------------- normals, k-means


def scale_normals(topo: MeshTopology, radius: float) -> np.ndarray:
    """Face normals (F, 3) averaged over about ``radius`` mm of surface.

    ``ceil((radius / mean edge)^2)`` rounds of area-weighted averaging of each
    face's normal with its three neighbours' (a diffusion whose reach grows as
    the square root of the rounds); radius 0 returns the face normals.
    """
    n = topo.normals
    rounds = int(np.ceil((radius / max(topo.mean_edge_length, 1e-12)) ** 2)) if radius > 0 else 0
    a = topo.areas[:, None]
    for _ in range(rounds):
        m = a * n
        m = m + m[topo.twin_face].sum(axis=1)
        n = m / np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-300)
    return n


def gauss_map_areas(topo: MeshTopology, normals: np.ndarray) -> np.ndarray:
    """(F,) solid angle, sr, that each face's corner normals span on the unit sphere.

    Corner normals are the area-weighted means of ``normals`` (F, 3) around each
    vertex; a face's Gauss-map area is the spherical triangle of its three
    (Van Oosterom & Strackee 1983). The sum over a closed surface is
    ``integral |K| dA`` (4 pi on a convex one); a cylinder or a crease spans a
    curve, ~0.
    """
    vn = np.zeros_like(topo.vertices)
    np.add.at(vn, topo.faces.reshape(-1), np.repeat(topo.areas[:, None] * normals, 3, axis=0))
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
    a, b, c = vn[topo.faces[:, 0]], vn[topo.faces[:, 1]], vn[topo.faces[:, 2]]
    num = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c)))
    den = 1.0 + np.einsum("ij,ij->i", a, b) + np.einsum("ij,ij->i", b, c) + np.einsum("ij,ij->i", c, a)
    return 2.0 * np.arctan2(num, den)


def face_curvature(topo: MeshTopology, normals: np.ndarray | None = None) -> np.ndarray:
    """Mean normal turning rate to the three neighbours, 1/mm (``normals``: default the face normals)."""
    nrm = topo.normals if normals is None else normals
    f = np.repeat(np.arange(len(topo.faces)), 3)
    g = topo.twin_face.reshape(-1)
    cos = np.clip(np.einsum("ij,ij->i", nrm[f], nrm[g]), -1.0, 1.0)
    d = np.linalg.norm(topo.centroids[f] - topo.centroids[g], axis=1)
    return (np.arccos(cos) / np.maximum(d, 1e-12)).reshape(-1, 3).mean(axis=1)


def geodesic_kmeans(
    topo: MeshTopology,
    faces: np.ndarray,
    group: np.ndarray,
    k_of_group: dict[int, int],
    config: BRepConfig,
    weights: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> np.ndarray:
    """Geodesic k-means cells of ``faces`` (each group separately), (len(faces),) cell ids."""
    n = len(topo.faces)
    local = np.full(n, -1, dtype=np.int64)
    local[faces] = np.arange(len(faces))
    gf = np.full(n, -2, dtype=np.int64)
    gf[faces] = group
    f, g, w = weights
    m = (local[f] >= 0) & (gf[f] == gf[g])
    graph = coo_matrix((w[m], (local[f[m]], local[g[m]])), shape=(len(faces), len(faces))).tocsr()
    cen = topo.centroids[faces]
    area = topo.areas[faces]
    groups, inverse = np.unique(group, return_inverse=True)
    # the faces of every group, once (a scan of all faces per group and seeding round was
    # 10.5 s of a 2,048-point knob's B-Rep, with hundreds of groups in a refinement)
    by_group = np.argsort(inverse, kind="stable")
    members = dict(zip((int(q) for q in groups),
                       np.split(by_group, np.cumsum(np.bincount(inverse, minlength=len(groups)))[:-1])))
    # first seed: the face nearest the area-weighted centroid of its group
    seeds: list[int] = []
    want = {int(q): max(1, int(k_of_group.get(int(q), 1))) for q in groups}
    for q in groups:
        idx = members[int(q)]
        c = (cen[idx] * area[idx, None]).sum(axis=0) / area[idx].sum()
        seeds.append(int(idx[np.argmin(np.linalg.norm(cen[idx] - c, axis=1))]))
    have = {int(q): 1 for q in groups}
    dist = dijkstra(graph, indices=seeds, min_only=True)
    while True:  # farthest-point seeding, all groups at once
        new = []
        for q in groups:
            q = int(q)
            if have[q] >= want[q]:
                continue
            idx = members[q]
            dq = dist[idx]
            if not np.isfinite(dq).any() or dq.max() <= 0:
                have[q] = want[q]
                continue
            dq = np.where(np.isfinite(dq), dq, -1.0)
            new.append(int(idx[np.argmax(dq)]))
            have[q] += 1
        if not new:
            break
        seeds.extend(new)
        # a face can only get closer to a new seed than the seed's own distance to the old ones
        # (its group's maximum): a limited search gives the same minimum, far faster
        limit = float(dist[new].max())
        dist = np.minimum(dist, dijkstra(graph, indices=new, min_only=True, limit=limit))
    seeds_arr = np.array(seeds, dtype=np.int64)
    cell = np.zeros(len(faces), dtype=np.int64)
    for it in range(config.lloyd_iterations + 1):
        dist, _, src = dijkstra(graph, indices=seeds_arr, min_only=True, return_predecessors=True)
        unreached = src < 0
        if unreached.any():  # a face cut off from every seed (should not happen): own cell
            extra = np.flatnonzero(unreached)
            seeds_arr = np.concatenate([seeds_arr, extra[:1]])
            continue
        pos = np.full(len(faces), -1, dtype=np.int64)
        pos[seeds_arr] = np.arange(len(seeds_arr))
        cell = pos[src]
        if it == config.lloyd_iterations:
            break
        k = len(seeds_arr)
        wsum = np.bincount(cell, weights=area, minlength=k)
        cm = np.stack([np.bincount(cell, weights=area * cen[:, j], minlength=k) for j in range(3)], axis=1)
        cm /= np.maximum(wsum, 1e-300)[:, None]
        d2 = np.linalg.norm(cen - cm[cell], axis=1)
        order = np.lexsort((d2, cell))
        first = np.concatenate([[True], cell[order][1:] != cell[order][:-1]])
        new_seeds = order[first]
        seeds_arr = new_seeds[np.argsort(cell[new_seeds])]
    return cell
