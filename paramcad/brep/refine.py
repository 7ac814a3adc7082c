"""Refinement of a segmentation after a fit: split the patches over the tolerance,
demote analytic patches to free-form, merge invalid faces too small to split into a
neighbour, cut folded patches (:func:`refine_segmentation`); split patches to their
triangles, each an exact plane face (:func:`facet_patches`, the last resort), or only the
triangles of a patch that keep it over the tolerance (:func:`facet_faces`).

Only the requested patches and what they touch change; the rules are those of
:mod:`paramcad.brep.validity`.
"""

from __future__ import annotations

import numpy as np

from paramcad.brep.cells import edge_weights, scale_normals
from paramcad.brep.config import BRepConfig
from paramcad.brep.mesh import MeshTopology
from paramcad.brep.segmentation import Segmentation, extract_borders
from paramcad.brep.validity import (
    DiscRules,
    cut_folds,
    cut_patches_by_side,
    dissolve_patches,
    enforce_discs,
    shed_slivers,
    smooth_borders,
    split_patches,
)
from paramcad.primitives import Plane

__all__ = ["refine_segmentation", "facet_patches", "facet_faces", "facet_mask"]


def refine_segmentation(
    topo: MeshTopology,
    seg: Segmentation,
    config: BRepConfig,
    split: np.ndarray | list[int] = (),
    demote: np.ndarray | list[int] = (),
    limit: bool = True,
    cap: int | None = None,
    lock: bool = False,
    dissolve: np.ndarray | list[int] = (),
    unfold: np.ndarray | list[int] = (),
    normals: np.ndarray | None = None,
) -> Segmentation:
    """Split patches in two and/or turn analytic patches into free-form ones, and/or merge
    patches whole into a neighbour (``dissolve``, :func:`dissolve_patches`), and/or cut folded
    free-form patches into the pieces that face towards and away from their mean normal
    (``unfold``, :func:`cut_patches_by_side`; before the rest, and the pieces are locked), then re-check.

    Patches with fewer than ``2 * min_patch_faces`` faces are not split.
    With ``limit`` the patch count stays at or below ``cap`` (default ``max_patches``;
    the largest of the requested patches are split first); without it every requested
    patch is split (the repair of invalid faces). With ``lock`` the faces of the split
    patches are locked (:class:`Segmentation`), so that the disc loop cannot merge the
    halves back: on a 2,048-point bracket a thin strip of 30 triangles with 13 borders,
    whose wire crosses itself, came back whole after every repair split for 6 rounds.
    ``normals`` : :func:`scale_normals` of the mesh at ``config.normal_scale``, if known
    (the same every round).

    Only the requested patches and what they touch change: border smoothing, the disc
    loop and the fold cut run on the patches that hold one of their faces (the
    others passed them before). Re-running them everywhere moved the faces of 2,800
    of 3,600 untouched patches on a 2,048-point knob, so that nearly every border and
    surface was fitted again each round.
    """
    weights = edge_weights(topo, config)
    labels = seg.labels.copy()
    prim = seg.patch_primitive.copy()
    primitives = list(seg.primitives)
    locked = np.zeros(len(labels), dtype=bool) if seg.locked is None else seg.locked.copy()
    demote = np.asarray(list(demote), dtype=np.int64)
    if len(demote):
        prim[demote] = -1
    split = np.asarray(list(split), dtype=np.int64)
    dissolve = np.setdiff1d(np.asarray(list(dissolve), dtype=np.int64), split)
    unfold = np.asarray(list(unfold), dtype=np.int64)
    unfold = unfold[prim[unfold] < 0] if len(unfold) else unfold
    active = np.isin(labels, np.concatenate([split, dissolve, unfold, demote]))
    if len(unfold):  # the other requests by their faces: the cut relabels every patch
        old = labels
        labels, prim = cut_patches_by_side(topo, labels, prim, unfold, locked)
        split = np.unique(labels[np.isin(old, np.setdiff1d(split, unfold))])
        dissolve = np.unique(labels[np.isin(old, np.setdiff1d(dissolve, unfold))])
    if len(split) or len(dissolve):
        n_f = np.bincount(labels, minlength=len(prim))
        split = split[n_f[split] >= 2 * config.min_patch_faces]
        room = ((config.max_patches if cap is None else cap) - len(prim)) // 2  # leave room for the disc fixes
        if limit and len(split) > room:
            area = np.bincount(labels, weights=topo.areas, minlength=len(prim))
            split = split[np.argsort(-area[split])][: max(room, 0)]
        if lock:
            locked[np.isin(labels, split)] = True
        if len(dissolve):  # before the split: the patch labels still hold
            split_faces = np.isin(labels, split)
            labels, prim = dissolve_patches(topo, labels, prim, dissolve, locked)
            split = np.unique(labels[split_faces])
        parts = [np.flatnonzero(labels == q) for q in split]
        labels, prim = split_patches(topo, labels, prim, split, config, weights)
    else:
        parts = []
    labels = smooth_borders(topo, labels, prim, locked=locked, active=active)
    labels, prim = shed_slivers(topo, labels, prim, parts, config.min_patch_faces, locked)
    if normals is None:
        normals = scale_normals(topo, config.normal_scale)
    rules = DiscRules(topo, primitives, config, weights, normals)
    labels, prim, locked = enforce_discs(rules, labels, prim, locked, active)
    labels, prim, locked = cut_folds(rules, labels, prim, locked, active)
    corners, borders, loops = extract_borders(topo, labels)
    return Segmentation(labels, prim, tuple(primitives), corners, borders, loops, locked)


def facet_patches(topo: MeshTopology, seg: Segmentation, patches: np.ndarray | list[int]) -> Segmentation:
    """Split ``patches`` to the end: each of their triangles becomes a patch of its own whose
    primitive is the triangle's plane (so its face is exact on the mesh), locked against merges.

    The last split of "split and refit" (issue 4): where a patch misses the tolerance and its
    splits no longer lower the distance (the folds and ripples of a Poisson mesh from 2,048
    points), its triangles are a fit with zero deviation. Every other patch keeps its faces;
    the patches are renumbered (survivors in order, then the new facets in face order).
    A single triangle is a disc, so the disc rules hold without another pass.
    """
    patches = np.unique(np.asarray(list(patches), dtype=np.int64))
    return facet_faces(topo, seg, np.flatnonzero(np.isin(seg.labels, patches)))


def facet_faces(
    topo: MeshTopology,
    seg: Segmentation,
    faces: np.ndarray | list[int],
    config: BRepConfig | None = None,
    normals: np.ndarray | None = None,
) -> Segmentation:
    """Make the mesh triangles ``faces`` (face indices) plane patches of one triangle each, as
    :func:`facet_patches` does for whole patches, taking them out of the patches that hold them.

    What is left of a patch that loses only some of its triangles (the part of a large face
    away from the fold that keeps it over the tolerance) goes through the disc rules again:
    split into its connected pieces, small pieces merged into a neighbour, pieces that are no
    disc split (:func:`enforce_discs`, :func:`cut_folds`; ``config``, default ``BRepConfig()``;
    ``normals`` as in :func:`refine_segmentation`). The facets are locked, so no rule moves them.
    Patches are renumbered: survivors in order, then the facets in face order.
    """
    faces = np.unique(np.asarray(list(faces), dtype=np.int64))
    if not len(faces):
        return seg
    n_old = seg.n_patches
    labels = seg.labels.copy()
    touched = np.unique(labels[faces])
    labels[faces] = n_old + np.arange(len(faces))
    keep = np.flatnonzero(np.bincount(labels, minlength=n_old + len(faces))[:n_old] > 0)
    new_id = np.full(n_old + len(faces), -1, dtype=np.int64)
    new_id[keep] = np.arange(len(keep))
    new_id[n_old:] = len(keep) + np.arange(len(faces))
    labels = new_id[labels]
    n = topo.normals[faces]  # unit, outward (the mesh's right-hand normals)
    offset = np.einsum("ij,ij->i", n, topo.centroids[faces])
    primitives = list(seg.primitives) + [Plane(n[i].copy(), float(offset[i])) for i in range(len(faces))]
    prim = np.concatenate([seg.patch_primitive[keep], len(seg.primitives) + np.arange(len(faces))])
    prim = prim.astype(seg.patch_primitive.dtype)
    locked = np.zeros(len(labels), dtype=bool) if seg.locked is None else seg.locked.copy()
    locked[faces] = True
    partial = new_id[np.intersect1d(touched, keep)]
    if len(partial):  # the remainders: the disc rules again, on their faces only
        config = BRepConfig() if config is None else config
        if normals is None:
            normals = scale_normals(topo, config.normal_scale)
        rules = DiscRules(topo, primitives, config, edge_weights(topo, config), normals)
        active = np.isin(labels, partial)
        labels, prim, locked = enforce_discs(rules, labels, prim, locked, active)
        labels, prim, locked = cut_folds(rules, labels, prim, locked, active)
    corners, borders, loops = extract_borders(topo, labels)
    return Segmentation(labels, prim, tuple(primitives), corners, borders, loops, locked)


def facet_mask(seg: Segmentation, faceted: np.ndarray) -> np.ndarray:
    """(P,) bool: the patches of ``seg`` that are one triangle of the (F,) bool mask ``faceted``
    (the faces :func:`facet_patches` made planes; a later repair may have merged some away)."""
    n_f = np.bincount(seg.labels, minlength=seg.n_patches)
    hit = np.bincount(seg.labels, weights=faceted.astype(np.float64), minlength=seg.n_patches)
    return (n_f == 1) & (hit == 1)
