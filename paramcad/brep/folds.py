"""Patches that fold over their mean plane, and their cut by facing side.

A free-form face is a B-spline height field over its patch's area-weighted
mean plane (:mod:`paramcad.brep.fit`). A patch folds where one of its raw
triangles faces away from that mean normal (cos <= 0): no height field
covers it, and its border chains can cross in the plane, which BRepCheck
reports as a self-intersecting wire. Poisson meshes of 2,048-point clouds
fold for real (pairs of ordinary triangles at pinched thin walls turning by
more than 107 deg: 738 edges on a motor can after smoothing, none on its true
surface), and the segmentation's normal-spread test, which reads normals
averaged over 2 mm and gives up on noisy patches, lets such patches through:
288 of the motor can's 9,288 free-form patches, and 42 of the 45 faces
BRepCheck rejected at its first build (a hub cap: 24 of 27).

:func:`cut_by_side` cuts a folded patch into the connected pieces of its
triangles that face towards and away from its mean normal.
"""

from __future__ import annotations

import numpy as np

from paramcad.brep.discs import label_components
from paramcad.brep.mesh import MeshTopology

__all__ = ["area_normals", "folded_patches", "cut_by_side"]


def area_normals(topo: MeshTopology, labels: np.ndarray, p: int, normals: np.ndarray | None = None) -> np.ndarray:
    """(p, 3) sum of area (mm^2) times unit normal over each patch's faces.

    labels : (F,) int patch of each face, < p; normals : (F, 3), default the raw face normals.
    """
    nrm = topo.normals if normals is None else normals
    return np.stack([np.bincount(labels, weights=topo.areas * nrm[:, j], minlength=p) for j in range(3)], axis=1)


def folded_patches(topo: MeshTopology, labels: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
    """The patches among ``which`` (default all) with a raw triangle facing away from the
    patch's area-weighted mean normal (cos <= 0). Returns their ids, sorted."""
    p = int(labels.max()) + 1
    cos = np.einsum("ij,ij->i", topo.normals, area_normals(topo, labels, p)[labels])
    flipped = np.bincount(labels, weights=cos <= 0, minlength=p) > 0
    cand = np.arange(p) if which is None else np.asarray(which, dtype=np.int64)
    return np.sort(cand[flipped[cand]])


def cut_by_side(
    topo: MeshTopology, labels: np.ndarray, which: np.ndarray, locked: np.ndarray,
    rounds: int = 8, coherence: float = 0.5,
) -> np.ndarray:
    """Cut each patch in ``which`` into the connected pieces of its triangles that face
    towards and away from its mean normal; a piece that folds over its own mean plane is
    cut again (at most ``rounds`` times) if its normals are coherent
    (``|sum a_i n_i| >= coherence * sum a_i``): a piece without a clear mean normal (a
    band around a sphere) would shatter by the sign of a noisy direction.

    labels : (F,) int; which : patch ids; locked : (F,) bool, set in place on the faces
    of the cut patches (the pieces must not be merged back).
    Returns (F,) labels: patches not cut keep theirs, pieces get new ids above them
    (not compact).

    On the 2,048-point motor can the last invalid face of session 10 was a 64-triangle
    patch with 13 triangles facing away (cos down to -0.72); merging it into a neighbour
    or splitting it by geodesic 2-means kept the fold inside one patch for 6 rounds.
    """
    labels = np.asarray(labels, dtype=np.int64).copy()
    which = np.asarray(which, dtype=np.int64)
    for _ in range(rounds):
        if not len(which):
            break
        p = int(labels.max()) + 1
        away = np.einsum("ij,ij->i", topo.normals, area_normals(topo, labels, p)[labels]) <= 0
        sel = np.isin(labels, which)
        locked[sel] = True
        comp = label_components(topo, np.where(sel, 2 * labels + away, 2 * labels))  # two sides, two labels
        labels[sel] = p + comp[sel]
        pieces = np.unique(labels[sel])
        q = int(labels.max()) + 1
        norm = np.linalg.norm(area_normals(topo, labels, q), axis=1)
        coherent = norm >= coherence * np.bincount(labels, weights=topo.areas, minlength=q)
        which = folded_patches(topo, labels, pieces[coherent[pieces]])
    return labels
