"""The disc rules of the segmentation (step 4 of :mod:`paramcad.brep.segmentation`): every
patch becomes a face that OCCT can trim.

Borders are smoothed (a face joins the patch that holds two of its three neighbours,
within one primitive: :func:`smooth_borders`), every patch is split into its connected
parts, patches under ``min_patch_faces`` are merged into a neighbour
(:func:`merge_small`), and patches that are not topological discs (Euler characteristic
1, one boundary loop, no pinched vertex), free-form patches whose (scale-averaged)
normals leave the cone of ``max_patch_normal_deg`` around their mean (not a height
field over their mean plane) and cylinder patches that wrap all around the axis are
split in two by geodesic 2-means, until none is left (:func:`enforce_discs`). A patch
that stays no disc (splits and merges cycle around a mesh's tiny handles) is cut into
disc pieces by :func:`paramcad.brep.discs.peel_discs` and locked against merges. Last,
free-form patches that fold (a raw triangle facing away from the patch's mean normal)
are cut into the pieces facing towards and away from it, locked (:func:`cut_folds`,
:mod:`paramcad.brep.folds`).

The repairs of :mod:`paramcad.brep.refine` use the same rules: :func:`split_patches`,
:func:`dissolve_patches` (merge whole into a neighbour), :func:`cut_patches_by_side`
and :func:`shed_slivers`. Every function takes the face labels (F,) and the primitive
of every patch (P,) (-1: free-form) and returns new compact ones; ``locked`` (F,) bool
marks the faces of patches that must not be merged.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from paramcad.brep.analytic import model_distance
from paramcad.brep.cells import geodesic_kmeans, patches_holding, relabel, relabel_with
from paramcad.brep.config import BRepConfig
from paramcad.brep.discs import label_components, patch_is_disc, peel_discs
from paramcad.brep.folds import area_normals, cut_by_side, folded_patches
from paramcad.brep.mesh import MeshTopology
from paramcad.errors import GeometryError
from paramcad.primitives import Cylinder, Plane

__all__ = ["DiscRules", "smooth_borders", "split_components", "merge_small", "split_patches", "dissolve_patches",
           "cut_patches_by_side", "shed_slivers", "enforce_discs", "cut_folds", "peel_patches", "ensure_count"]


class DiscRules(NamedTuple):
    """What the rules read and never change, for one mesh.

    topo : the mesh. primitives : the planes and cylinders that ``prim`` indexes.
    config : the thresholds. weights : :func:`~paramcad.brep.cells.edge_weights`.
    normals : (F, 3) :func:`~paramcad.brep.cells.scale_normals` at ``config.normal_scale``.
    """

    topo: MeshTopology
    primitives: list[Plane | Cylinder]
    config: BRepConfig
    weights: tuple[np.ndarray, np.ndarray, np.ndarray]
    normals: np.ndarray



# ------------------------------------------------------------ patch checks


def _normal_spread_ok(topo: MeshTopology, labels: np.ndarray, p: int, config: BRepConfig,
                      normals: np.ndarray) -> np.ndarray:
    m = area_normals(topo, labels, p, normals)
    m /= np.maximum(np.linalg.norm(m, axis=1), 1e-300)[:, None]
    cos = np.einsum("ij,ij->i", normals, m[labels])
    worst = np.full(p, 1.0)
    np.minimum.at(worst, labels, cos)
    return worst >= np.cos(np.radians(config.max_patch_normal_deg))


def _cylinder_span_ok(
    topo: MeshTopology, faces: np.ndarray, model: Cylinder, min_gap_deg: float = 20.0
) -> bool:
    verts = np.unique(topo.faces[faces].reshape(-1))
    _, _, radial = model.radial(topo.vertices[verts])
    e1 = radial[0]
    e2 = np.cross(model.direction, e1)
    ang = np.sort(np.arctan2(radial @ e2, radial @ e1))
    gaps = np.diff(np.concatenate([ang, [ang[0] + 2 * np.pi]]))
    return bool(np.degrees(gaps.max()) >= min_gap_deg)


# ------------------------------------------------------------ enforcement


def split_components(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    comp = label_components(topo, labels)
    new, old_comp = relabel(comp)
    # the primitive of a component is that of any of its faces
    first_face = np.zeros(len(old_comp), dtype=np.int64)
    first_face[new] = np.arange(len(labels))
    return new, prim[labels[first_face]]


def merge_small(
    topo: MeshTopology,
    labels: np.ndarray,
    prim: np.ndarray,
    primitives: list[Plane | Cylinder],
    config: BRepConfig,
    force: np.ndarray | None = None,
    locked: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Merge patches under ``min_patch_faces`` (or flagged in ``force``) into a neighbour.

    locked : (F,) bool; patches of locked faces are neither merged nor merge targets.
    """
    p = len(prim)
    n_f = np.bincount(labels, minlength=p)
    small = n_f < config.min_patch_faces
    if force is not None:
        small |= force
    held = patches_holding(labels, locked, p)
    small &= ~held
    if not small.any() or p < 2:
        return labels, prim
    fi = np.repeat(np.arange(len(labels)), 3)
    la, lb = labels[fi], labels[topo.twin_face.reshape(-1)]
    m = la != lb
    # (patch, neighbour) pairs and their shared edges, sorted by patch (one 1-D key, not a 2-D unique)
    key, cnt = np.unique(la[m].astype(np.int64) * p + lb[m], return_counts=True)
    pa, pb = key // p, key % p
    start = np.searchsorted(pa, np.arange(p + 1))
    target = np.arange(p)
    tol = config.analytic_fraction * config.tolerance
    for q in np.flatnonzero(small)[np.argsort(n_f[small])]:
        nb, c = pb[start[q] : start[q + 1]], cnt[start[q] : start[q + 1]]
        keep = ~held[nb]
        nb, c = nb[keep], c[keep]
        if len(nb) == 0:
            continue
        score = c.astype(np.float64) + 1e-3 * n_f[nb] / max(n_f.max(), 1)
        same = prim[nb] == prim[q]
        free = prim[nb] < 0
        if prim[q] >= 0 and same.any():
            cand = same
        elif free.any():
            cand = free
        else:
            faces = np.flatnonzero(labels == q)
            pts = topo.vertices[np.unique(topo.faces[faces].reshape(-1))]
            cand = np.array([model_distance(primitives[prim[r]], pts).max() <= tol for r in nb])
            if not cand.any():
                cand = np.ones(len(nb), dtype=bool)
        ok = cand & ~small[nb]
        if not ok.any():
            ok = cand
        r = int(nb[ok][np.argmax(score[ok])])
        target[q] = r
    # resolve chains q -> r -> s
    for _ in range(p):
        nxt = target[target]
        if np.array_equal(nxt, target):
            break
        target = nxt
    merged = target[labels]
    # a patch merged into another takes its kind; a free-form target stays free-form
    new, old = relabel(merged)
    return new, prim[old]


def split_patches(
    topo: MeshTopology,
    labels: np.ndarray,
    prim: np.ndarray,
    which: np.ndarray,
    config: BRepConfig,
    weights: tuple[np.ndarray, np.ndarray, np.ndarray],
    k: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Split the patches in ``which`` into ``k`` geodesic k-means cells each."""
    if len(which) == 0:
        return labels, prim
    sel = np.isin(labels, which)
    faces = np.flatnonzero(sel)
    cell = geodesic_kmeans(topo, faces, labels[faces], {int(q): k for q in which}, config, weights)
    new = labels.copy()
    base = int(labels.max()) + 1
    new[faces] = base + cell
    prim_new = np.concatenate([prim, np.zeros(int(cell.max()) + 1, dtype=np.int64)])
    prim_new[base + cell] = prim[labels[faces]]
    new, old = relabel(new)
    return new, prim_new[old]


def dissolve_patches(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray, which: np.ndarray, locked: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Merge each patch in ``which`` whole into a neighbour (the repair of invalid faces
    too small to split in two).

    The neighbour is the first whose union with the patch is a disc that does not
    fold (:func:`~paramcad.brep.folds.folded_patches`; a merge must not make the
    fold that :func:`cut_patches_by_side` cuts), in the order: free-form before analytic, unlocked
    before locked (a locked one may be the other half of a repair split), then
    most shared edges; an analytic
    neighbour of another primitive becomes free-form. The merged patch is locked
    (``locked`` is updated in place): in the noisy clusters of 4-10-triangle patches
    where such faces sit, the disc loop would split it again by its normal spread.
    A patch with no such neighbour stays. Measured on 2,048-point hub caps and motor
    cans: after 4 repair rounds of splits 2 faces of 4-6 triangles each stayed invalid.
    """
    labels = labels.copy()
    prim = prim.copy()
    gone = set(int(q) for q in which)
    for q in sorted(gone):
        faces = np.flatnonzero(labels == q)
        nb = labels[topo.twin_face[faces]].reshape(-1)
        cand, cnt = np.unique(nb[nb != q], return_counts=True)
        keep = np.array([int(r) not in gone for r in cand], dtype=bool)
        cand, cnt = cand[keep], cnt[keep]
        held = patches_holding(labels, locked, len(prim))[cand]
        for r in cand[np.lexsort((-cnt, held, prim[cand] >= 0))]:
            trial = labels.copy()
            trial[faces] = r
            if patch_is_disc(topo, trial, [r])[r] and (prim[r] >= 0 or not len(folded_patches(topo, trial, [r]))):
                locked[trial == r] = True  # else the disc loop splits it again by its normal spread
                labels = trial
                if prim[r] >= 0 and prim[r] != prim[q]:
                    prim[r] = -1
                break
    return relabel_with(labels, prim)


def cut_patches_by_side(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray, which: np.ndarray, locked: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`paramcad.brep.folds.cut_by_side` on the patches ``which``; the pieces are
    free-form and locked (``locked``, in place). Returns compact labels and primitives."""
    cut = cut_by_side(topo, labels, which, locked)
    ext = np.full(int(cut.max()) + 1, -1, dtype=np.int64)
    ext[: len(prim)] = prim
    return relabel_with(cut, ext)


def smooth_borders(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray, iterations: int = 3,
    locked: np.ndarray | None = None, active: np.ndarray | None = None,
) -> np.ndarray:
    """Move a face to the patch that holds two of its three neighbours.

    Only between patches of the same primitive (or both free-form), so a
    border on an analytic region does not move off it. Removes the teeth of
    a border that follows mesh edges; run before :func:`enforce_discs`.
    active : (F,) bool or None; faces move only between patches that hold an
    active face (a refinement leaves the other patches as they were).
    """
    labels = labels.copy()
    for _ in range(iterations):
        nb = labels[topo.twin_face]  # (F, 3)
        own = labels
        cand = np.where(nb[:, 0] == nb[:, 1], nb[:, 0], np.where(nb[:, 1] == nb[:, 2], nb[:, 1], np.where(nb[:, 0] == nb[:, 2], nb[:, 0], own)))
        move = (cand != own) & (prim[cand] == prim[own])
        if active is not None:
            live = patches_holding(labels, active, len(prim))
            move &= live[own] & live[cand]
        if locked is not None:  # peeled disc pieces keep their faces and take none
            held = patches_holding(labels, locked, len(prim))
            move &= ~held[own] & ~held[cand]
        if not move.any():
            break
        labels[move] = cand[move]
    return labels


def shed_slivers(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray, parts: list[np.ndarray], min_faces: int,
    locked: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Give the pieces of a split that came out under ``min_faces`` faces to a neighbour
    of the same kind that is not a piece of the same patch (most shared edges first).

    parts : the faces of every patch that was split. The crease-weighted 2-means cuts
    off the few faces across a crease (the farthest seed), which is what keeps such a
    patch over its bound; merged back as a small patch they rejoined their sibling and
    the split undid itself: the last four patches over 0.05 mm of a 2,048-point knob
    (9-32 faces, cut 7+2, 31+1, 23+2, 12+2) for three rounds.
    Returns compact labels and primitives.
    """
    if not parts:
        return labels, prim
    labels = labels.copy()
    n_f = np.bincount(labels, minlength=len(prim))
    held = patches_holding(labels, locked, len(prim))
    moved = False
    for faces in parts:
        pieces = np.unique(labels[faces])
        if len(pieces) < 2:
            continue
        for q in pieces[n_f[pieces] < min_faces]:
            own = np.flatnonzero(labels == q)
            nb = labels[topo.twin_face[own]].reshape(-1)
            nb = nb[~np.isin(nb, pieces) & (prim[nb] == prim[q]) & ~held[nb]]
            if not len(nb):
                continue
            cand, cnt = np.unique(nb, return_counts=True)
            r = int(cand[np.argmax(cnt)])
            labels[own] = r
            n_f[r] += len(own)
            n_f[q] = 0
            moved = True
    return relabel_with(labels, prim) if moved else (labels, prim)


def enforce_discs(
    rules: DiscRules, labels: np.ndarray, prim: np.ndarray, locked: np.ndarray | None = None,
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The disc loop (module docstring); returns labels, primitives per patch and the locked faces.

    A patch that is still no disc after 3 failed splits, or at round
    ``config.peel_round``, is cut into disc pieces (:func:`peel_discs`), which
    are locked against merges from then on. ``active`` : (F,) bool or None; only
    patches that hold an active face are tested (a refinement: the others passed
    the loop before and keep what it accepted then).
    """
    topo, primitives, config, weights, normals = rules
    locked = np.zeros(len(labels), dtype=bool) if locked is None else locked.copy()
    tries: dict[tuple[int, int], int] = {}  # (first face, size) of a patch -> failed splits
    for round_ in range(40):
        labels, prim = split_components(topo, labels, prim)
        labels, prim = merge_small(topo, labels, prim, primitives, config, locked=locked)
        labels, prim = split_components(topo, labels, prim)
        p = len(prim)
        # a refinement tests the patches that hold an active face; the others are accepted below
        holding = None if active is None else patches_holding(labels, active, p)
        disc = patch_is_disc(topo, labels, None if holding is None else np.flatnonzero(holding))
        if holding is not None:
            disc[~holding] = True
        spread = _normal_spread_ok(topo, labels, p, config, normals)
        n_f = np.bincount(labels, minlength=p)
        first = np.full(p, len(labels))
        np.minimum.at(first, labels, np.arange(len(labels)))
        tried = np.array([tries.get((int(first[q]), int(n_f[q])), 0) for q in range(p)])
        # a disc that keeps coming back from its splits (a noisy sliver's normal)
        # is accepted as it is: the height-field condition is soft, discs are not
        hopeless = tried >= 3
        # splits and merges of small noisy patches can cycle without repeating a
        # patch exactly (measured on Poisson meshes of 2,048-point clouds: ~108
        # height-field failures every round for 40 rounds); from round
        # ``config.spread_rounds`` on, every disc is accepted
        hopeless |= round_ >= config.spread_rounds
        if locked.any():  # peeled pieces are discs; their normal spread is what the cut left
            hopeless[labels[locked]] = True
        ok = disc & (spread | (prim >= 0) | hopeless)
        if holding is not None:
            ok |= ~holding
        bad = np.flatnonzero(~ok)
        cyl = [q for q in range(p) if prim[q] >= 0 and isinstance(primitives[prim[q]], Cylinder) and ok[q]]
        if cyl:
            faces_of = np.split(np.argsort(labels, kind="stable"), np.cumsum(n_f)[:-1])
            wrap = [q for q in cyl if not _cylinder_span_ok(topo, faces_of[q], primitives[prim[q]])]
            bad = np.union1d(bad, np.array(wrap, dtype=np.int64))
        if len(bad) == 0:
            return labels, prim, locked
        # patches around a tiny handle that splits and merges cannot make discs: cut them
        peel = bad[~disc[bad] & ((tried[bad] >= 3) | (round_ >= config.peel_round))]
        if len(peel):
            labels, prim = peel_patches(topo, labels, prim, peel, locked)
            continue
        for q in bad:
            key = (int(first[q]), int(n_f[q]))
            tries[key] = tries.get(key, 0) + 1
        tiny = bad[n_f[bad] < 2 * config.min_patch_faces]
        big = bad[n_f[bad] >= 2 * config.min_patch_faces]
        if len(tiny):
            force = np.zeros(p, dtype=bool)
            force[tiny] = True
            labels, prim = merge_small(topo, labels, prim, primitives, config, force, locked=locked)
            if len(big):  # labels changed: recompute next round
                continue
        if len(big):
            labels, prim = split_patches(topo, labels, prim, big, config, weights)
    raise GeometryError("segmentation: could not make every patch a disc in 40 rounds")


def cut_folds(
    rules: DiscRules, labels: np.ndarray, prim: np.ndarray, locked: np.ndarray,
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The last rule (``config.unfold_patches``): free-form patches that fold over
    their mean plane (:func:`folded_patches`) are cut by :func:`cut_patches_by_side`, then the disc
    loop runs again for the pieces.

    The disc loop's normal-spread test reads scale-averaged normals and gives up on
    noisy patches (``spread_rounds``); a fold of the raw triangles is what makes a face
    invalid: at the first build of a 2,048-point motor can 42 of its 45 invalid faces
    were folded patches (288 of 9,288 free-form patches folded), on a hub cap 24 of 27.
    """
    topo, config = rules.topo, rules.config
    if not config.unfold_patches:
        return labels, prim, locked
    cand = prim < 0
    if active is not None:  # a refinement: the other patches were cut before
        cand &= patches_holding(labels, active, len(prim))
    fold = folded_patches(topo, labels, np.flatnonzero(cand))
    if not len(fold):
        return labels, prim, locked
    locked = locked.copy()
    labels, prim = cut_patches_by_side(topo, labels, prim, fold, locked)
    return enforce_discs(rules, labels, prim, locked, active)


def peel_patches(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray, which: np.ndarray, locked: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Cut the patches in ``which`` into disc pieces; their faces are locked (in place)."""
    new = labels.copy()
    extra: list[int] = []
    base = int(labels.max()) + 1
    for q in which:
        faces = np.flatnonzero(labels == q)
        locked[faces] = True
        for piece in peel_discs(topo, faces)[1:]:  # the first piece keeps the label
            new[piece] = base + len(extra)
            extra.append(int(prim[q]))
    return relabel_with(new, np.concatenate([prim, np.array(extra, dtype=np.int64)]))


def ensure_count(
    rules: DiscRules, labels: np.ndarray, prim: np.ndarray, locked: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split the largest patches until at least ``min_patches`` exist."""
    topo, config, weights = rules.topo, rules.config, rules.weights
    for _ in range(20):
        p = len(prim)
        if p >= config.min_patches:
            break
        area = np.bincount(labels, weights=topo.areas, minlength=p)
        nsplit = min(config.min_patches - p, p)
        which = np.argsort(-area)[:nsplit]
        labels, prim = split_patches(topo, labels, prim, which, config, weights)
        labels, prim, locked = enforce_discs(rules, labels, prim, locked)
    return labels, prim, locked
