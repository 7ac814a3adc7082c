"""Point normals: neighbourhood PCA, MST orientation propagation, outward sign.

Three steps (paper section II.D.1: "V(x) ... estimated by neighbourhood PCA"):

1. **PCA** (Hoppe et al. 1992, "Surface reconstruction from unorganized
   points"): the normal of p_i is the eigenvector of the smallest eigenvalue of
   the covariance of its k nearest neighbours (itself included). With several
   k, the one of least surface variation is taken per point (see
   :func:`pca_normals`).
2. **Consistent orientation** (Hoppe et al. 1992, section 3.3): build the
   symmetric kNN graph, take its minimum spanning tree and flip normals while
   walking the tree from a root, so that neighbours along tree edges agree
   (n_i . n_j > 0). Edge weight::

       w_ij = (1 - |n_i . n_j|) + gamma * (|e . n_i| + |e . n_j|) / (2 |e|),  e = p_j - p_i

   The first term is Hoppe's. The second (ours, ``gamma`` default 1) is the
   sine of the angle between the edge and the tangent planes: it is ~0 between
   neighbours on the same sheet and large between points on two parallel
   sheets (the two sides of a thin wall), whose normals are parallel too, so
   the first term alone cannot tell them apart and the tree may jump across
   the wall and flip one side. ``gamma=0`` gives Hoppe's weight alone.
3. **Outward sign**, per connected component of the kNN graph, by the
   divergence theorem: for a closed surface with outward normals
   ``integral n . (p - c) dA = 3 V > 0``. We estimate the integral as
   ``S = sum_i a_i n_i . (p_i - c)`` with ``c`` the component's centroid and
   ``a_i ~ (k-th neighbour distance)^2`` a local area per point (so uneven
   sampling does not bias the sign), and flip the component when ``S < 0``.
   This needs the component to be (roughly) a closed surface; for an open
   patch the sign is only a guess (the scores are returned in ``info``).

Everything is numpy/scipy; normals are unit length, float64.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from paramcad.errors import PointCloudError
from paramcad.reconstruct.outliers import validate_points

__all__ = ["pca_normals", "orient_normals", "outward_score", "estimate_normals"]


def _knn(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    if k < 2:
        raise PointCloudError(f"k: must be >= 2, got {k}")
    if points.shape[0] < k + 1:
        raise PointCloudError(f"points: {points.shape[0]} points, at least k + 1 = {k + 1} needed")
    dist, idx = cKDTree(points).query(points, k=k + 1)
    return dist, idx


def pca_normals(points: np.ndarray, k: int | Sequence[int] = (8, 12, 16, 24)) -> np.ndarray:
    """Unoriented unit normals from the PCA of each k-neighbourhood.

    points : (n, 3) float, mm, n > max(k)
    k      : neighbours (the point itself is added), or several candidate sizes:
             then each point takes the normal of the size with the lowest
             surface variation ``l0 / (l0 + l1 + l2)`` (eigenvalues ascending;
             Pauly, Gross & Kobbelt 2002). Noise favours the larger sizes, a
             second sheet inside the neighbourhood (thin wall) or a nearby edge
             the smaller ones. Measured on a 2 mm box shell at 25,000 points:
             94 % of normals within 18 deg of the truth with sizes (8, 12, 16, 24) against
             51 % with k = 16 alone; on a sphere with 0.3 mm noise 96 % (k = 16:
             99 %, k = 8: 71 %).
    Returns (n, 3) float, unit; the sign is arbitrary (see :func:`orient_normals`).
    """
    ks = sorted({int(x) for x in (k if isinstance(k, Sequence) else [k])})
    if not ks or ks[0] < 2:
        raise PointCloudError(f"k: neighbourhood sizes must be >= 2, got {k!r}")
    pts = validate_points(points, min_points=ks[-1] + 1)
    _, idx = _knn(pts, ks[-1])
    best = np.zeros_like(pts)
    best_var = np.full(pts.shape[0], np.inf)
    for kk in ks:
        nb = pts[idx[:, : kk + 1]]  # (n, kk+1, 3)
        centred = nb - nb.mean(axis=1, keepdims=True)
        vals, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
        var = vals[:, 0] / np.maximum(vals.sum(axis=1), 1e-300)
        better = var < best_var
        best[better] = vecs[better, :, 0]
        best_var[better] = var[better]
    return best / np.linalg.norm(best, axis=1, keepdims=True)


def _orientation_graph(
    pts: np.ndarray, nrm: np.ndarray, k: int, gamma: float
) -> tuple[coo_matrix, np.ndarray]:
    """The symmetric kNN graph with the MST weights, and the (n, k + 1) kNN distances."""
    dist, idx = _knn(pts, k)
    n = pts.shape[0]
    rows = np.repeat(np.arange(n), k)
    cols = idx[:, 1:].ravel()
    e = pts[cols] - pts[rows]
    elen = np.maximum(np.linalg.norm(e, axis=1), 1e-12)
    w = 1.0 - np.abs(np.einsum("ij,ij->i", nrm[rows], nrm[cols]))
    if gamma > 0:
        tilt = (np.abs(np.einsum("ij,ij->i", e, nrm[rows]))
                + np.abs(np.einsum("ij,ij->i", e, nrm[cols]))) / (2.0 * elen)
        w = w + gamma * tilt
    # scipy's sparse graphs treat an explicit 0 as "no edge": keep weights > 0
    w = np.maximum(w, 0.0) + 1e-9
    g = coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr()
    return g.maximum(g.T), dist  # w_ij is symmetric in i, j: this only symmetrises the pattern


def _score(pts: np.ndarray, nrm: np.ndarray, area: np.ndarray) -> float:
    c = np.average(pts, axis=0, weights=area)
    return float(np.sum(area * np.einsum("ij,ij->i", nrm, pts - c)) / area.sum())


def outward_score(points: np.ndarray, normals: np.ndarray, k: int = 8) -> float:
    """Outward sign test ``S = sum a_i n_i . (p_i - c) / sum a_i``, mm.

    a_i = (distance to the k-th neighbour)^2, c = a-weighted centroid. Positive
    when the normals point out of the region they enclose (divergence theorem,
    module docstring); for a closed surface S approximates 3 V / A (R for a
    sphere of radius R).
    """
    pts = validate_points(points, min_points=k + 1)
    dist, _ = _knn(pts, k)
    return _score(pts, np.asarray(normals, dtype=np.float64), np.maximum(dist[:, -1], 1e-12) ** 2)


def orient_normals(
    points: np.ndarray, normals: np.ndarray, k: int = 8, gamma: float = 1.0
) -> tuple[np.ndarray, dict]:
    """Consistently orient ``normals`` by MST propagation, then flip each part outward.

    points  : (n, 3) float, mm
    normals : (n, 3) float, unit, any signs
    k       : neighbours of the orientation graph
    gamma   : weight of the edge-tilt term (0 = Hoppe's 1 - |n_i . n_j| alone)
    Returns (oriented normals (n, 3), info) with info keys ``components`` (count
    of kNN-graph components), ``flipped_components`` and ``scores`` (outward
    score of each component, mm, after orientation; all > 0 for closed parts).
    """
    pts = validate_points(points, min_points=k + 1)
    nrm = np.array(normals, dtype=np.float64, copy=True)
    if nrm.shape != pts.shape or not np.all(np.isfinite(nrm)):
        raise PointCloudError(f"normals: expected finite shape {pts.shape}, got {nrm.shape}")
    graph, dist = _orientation_graph(pts, nrm, k, gamma)
    ncomp, labels = connected_components(graph, directed=False)
    tree = minimum_spanning_tree(graph)
    tree = tree + tree.T
    area = np.maximum(dist[:, -1], 1e-12) ** 2
    flipped = 0
    scores = []
    for comp in range(ncomp):
        members = np.flatnonzero(labels == comp)
        root = members[np.argmax(pts[members, 2])]
        order, pred = breadth_first_order(tree, root, directed=False, return_predecessors=True)
        # walk in BFS order (parents before children): a node is flipped when it
        # disagrees with its parent's ORIGINAL normal XOR the parent was flipped
        child = order[1:]
        disagree = (np.einsum("ij,ij->i", nrm[child], nrm[pred[child]]) < 0).tolist()
        flip = {int(root): False}
        for node, parent, dis in zip(child.tolist(), pred[child].tolist(), disagree):
            flip[node] = flip[parent] ^ dis
        flip_idx = np.fromiter((i for i, f in flip.items() if f), dtype=np.int64)
        nrm[flip_idx] = -nrm[flip_idx]
        s = _score(pts[members], nrm[members], area[members])
        if s < 0:
            nrm[members] = -nrm[members]
            s = -s
            flipped += 1
        scores.append(s)
    return nrm, {"components": int(ncomp), "flipped_components": flipped, "scores": scores}


def estimate_normals(
    points: np.ndarray,
    k: int | Sequence[int] = (8, 12, 16, 24),
    orient_k: int = 8,
    gamma: float = 1.0,
    orientation: str = "signed",
    mst_margin: float = 0.04,
) -> tuple[np.ndarray, dict]:
    """PCA normals (``k``), consistently oriented and outward.

    orientation : "signed" (:func:`paramcad.reconstruct.signed_orientation.orient_normals_signed`,
    the signed graph with wall-side priors, which falls back to MST where that
    scores better) or "mst" (:func:`orient_normals` alone, Hoppe's propagation);
    ``orient_k`` and ``gamma`` configure the MST graph in both; ``mst_margin`` is the
    share of MST's violated edge weight by which "signed" must beat it.
    Returns ((n, 3) unit normals, info from the orientation function).
    """
    raw = pca_normals(points, k)
    if orientation == "mst":
        return orient_normals(points, raw, k=orient_k, gamma=gamma)
    if orientation == "signed":
        from paramcad.reconstruct.signed_orientation import orient_normals_signed

        return orient_normals_signed(points, raw, mst_k=orient_k, gamma=gamma, mst_margin=mst_margin)
    raise PointCloudError(f"orientation: expected 'signed' or 'mst', got {orientation!r}")
