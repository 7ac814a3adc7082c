"""Segmentation of a closed triangle mesh into disc-shaped patches and their borders.

Steps (:func:`segment`):

1. Analytic regions (:func:`paramcad.brep.analytic.analytic_regions`):
   planes and cylinders by RANSAC, grown, refitted and peeled until every
   triangle lies within ``analytic_fraction * tolerance``. The rest of the
   mesh splits into its connected free-form regions.
2. Patch budget, adapted to the model: a free-form region needs about
   ``integral |K| dA / (2 pi (1 - cos theta))`` patches for its normals to stay
   within a cone of half-angle ``theta = max_patch_normal_deg / 2`` (the area
   of its Gauss map over the area of one cone; ``patch_budget="gauss_map"``,
   the default), or ``integral kappa^2 dA / (pi theta^2)`` with kappa the
   normal turning rate (``"curvature"``, the first version); the total, at
   least ``min_patches * (1 + patch_margin)``, less one patch for each analytic
   region (an exact face), is shared among the free-form regions in
   proportion to area. Both read the face
   normals averaged over ``normal_scale`` mm (:func:`scale_normals`): on a
   Poisson mesh the raw face normals wiggle by a few degrees from face to
   face, which the turning rate counts as curvature (a 25,000-point mounting
   bracket, 23 true faces: ``"curvature"`` on raw normals asked for 9,534
   patches).
3. Geodesic k-means in every region (farthest-point seeds, Lloyd iterations)
   over the face adjacency graph; an edge costs the centroid distance times
   ``1 + crease_weight (1 - n_i . n_j)``, so cells avoid straddling creases.
4. Validity: borders are smoothed (a face joins the patch that holds two of
   its three neighbours, within one primitive), every patch is split into
   its connected parts, patches under
   ``min_patch_faces`` are merged into a neighbour, and patches that are not
   topological discs (Euler characteristic 1, one boundary loop, no pinched
   vertex), free-form patches whose (scale-averaged) normals leave the cone of
   ``max_patch_normal_deg`` around their mean (not a height field over their
   mean plane) and cylinder patches that wrap all around the axis are split
   in two by geodesic 2-means, until none is left. A patch that stays no disc
   (splits and merges cycle around a mesh's tiny handles) is cut into disc
   pieces by :func:`paramcad.brep.discs.peel_discs` and locked against merges.
   Last, free-form patches that fold (a raw triangle facing away from the
   patch's mean normal) are cut into the pieces facing towards and away from
   it, locked (:func:`_cut_folds`, :mod:`paramcad.brep.folds`).
5. Borders (:func:`extract_borders`): corners are the vertices where three or
   more patches meet; a border is a chain of mesh edges between two corners
   with one patch on each side.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra

from paramcad.brep.analytic import analytic_regions, model_distance
from paramcad.brep.config import BRepConfig
from paramcad.brep.discs import half_edges, label_components, patch_is_disc, peel_discs
from paramcad.brep.folds import area_normals, cut_by_side, folded_patches
from paramcad.brep.mesh import MeshTopology
from paramcad.errors import GeometryError
from paramcad.primitives import Cylinder, Plane

__all__ = ["Border", "Segmentation", "segment", "refine_segmentation", "extract_borders", "patch_is_disc",
           "scale_normals", "gauss_map_areas"]


@dataclass(frozen=True)
class Border:
    """A chain of mesh edges between two corners.

    vertices : (n,) int, n >= 2, mesh vertex ids from one corner to the other.
    left : the patch containing the half-edges ``vertices[i] -> vertices[i+1]``
        (on the left of the chain seen from outside); right : the other patch.
    """

    vertices: np.ndarray = field(repr=False)
    left: int
    right: int


@dataclass(frozen=True)
class Segmentation:
    """Patches of a mesh and their borders.

    labels : (F,) int, patch of every face.
    patch_primitive : (P,) int, index into ``primitives`` or -1 (free-form).
    primitives : the planes and cylinders of the analytic regions.
    corners : (C,) int, vertex ids where >= 3 patches meet.
    borders : the border chains; loops : per patch, its boundary loop as
        ``(border id, forward)`` in the loop's order (counter-clockwise seen
        from outside); ``forward`` says whether the loop runs along the border's
        vertex order.
    locked : (F,) bool or None, faces of the disc pieces cut by
        :func:`paramcad.brep.discs.peel_discs` and of the patches split to repair
        invalid faces; their patches are neither merged into a neighbour nor
        merged into (that would undo the cut).
    """

    labels: np.ndarray = field(repr=False)
    patch_primitive: np.ndarray = field(repr=False)
    primitives: tuple[Plane | Cylinder, ...]
    corners: np.ndarray = field(repr=False)
    borders: tuple[Border, ...] = field(repr=False)
    loops: tuple[tuple[tuple[int, bool], ...], ...] = field(repr=False)
    locked: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_patches(self) -> int:
        return len(self.patch_primitive)

    def kind(self, patch: int) -> str:
        """"plane", "cylinder" or "bspline"."""
        k = int(self.patch_primitive[patch])
        if k < 0:
            return "bspline"
        return "plane" if isinstance(self.primitives[k], Plane) else "cylinder"

    def patch_faces(self) -> list[np.ndarray]:
        """Face ids of every patch."""
        order = np.argsort(self.labels, kind="stable")
        counts = np.bincount(self.labels, minlength=self.n_patches)
        return np.split(order, np.cumsum(counts)[:-1])


# --------------------------------------------------------------- face graph


def _edge_weights(topo: MeshTopology, config: BRepConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = np.repeat(np.arange(len(topo.faces)), 3)
    g = topo.twin_face.reshape(-1)
    d = np.linalg.norm(topo.centroids[f] - topo.centroids[g], axis=1)
    cos = np.einsum("ij,ij->i", topo.normals[f], topo.normals[g])
    w = d * (1.0 + config.crease_weight * (1.0 - cos)) + 1e-9
    return f, g, w


def _graph(n: int, f: np.ndarray, g: np.ndarray, w: np.ndarray, mask: np.ndarray) -> csr_matrix:
    return coo_matrix((w[mask], (f[mask], g[mask])), shape=(n, n)).tocsr()


def _relabel(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compact labels 0..P-1 in order of first face; returns (labels, old label of each new one)."""
    uniq, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty(len(uniq), dtype=np.int64)
    rank[order] = np.arange(len(uniq))
    return rank[inv], uniq[order]


# ----------------------------------------------------------- geodesic k-means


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


def _face_curvature(topo: MeshTopology, normals: np.ndarray | None = None) -> np.ndarray:
    """Mean normal turning rate to the three neighbours, 1/mm (``normals``: default the face normals)."""
    nrm = topo.normals if normals is None else normals
    f = np.repeat(np.arange(len(topo.faces)), 3)
    g = topo.twin_face.reshape(-1)
    cos = np.clip(np.einsum("ij,ij->i", nrm[f], nrm[g]), -1.0, 1.0)
    d = np.linalg.norm(topo.centroids[f] - topo.centroids[g], axis=1)
    return (np.arccos(cos) / np.maximum(d, 1e-12)).reshape(-1, 3).mean(axis=1)


def _kmeans(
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
    groups = np.unique(group)
    # first seed: the face nearest the area-weighted centroid of its group
    seeds: list[int] = []
    want = {int(q): max(1, int(k_of_group.get(int(q), 1))) for q in groups}
    for q in groups:
        idx = np.flatnonzero(group == q)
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
            idx = np.flatnonzero(group == q)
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


def _split_components(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    comp = label_components(topo, labels)
    new, old_comp = _relabel(comp)
    # the primitive of a component is that of any of its faces
    first_face = np.zeros(len(old_comp), dtype=np.int64)
    first_face[new] = np.arange(len(labels))
    return new, prim[labels[first_face]]


def _merge_small(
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
    held = np.zeros(p, dtype=bool)
    if locked is not None and locked.any():
        held[labels[locked]] = True
        small &= ~held
    if not small.any() or p < 2:
        return labels, prim
    fi = np.repeat(np.arange(len(labels)), 3)
    la, lb = labels[fi], labels[topo.twin_face.reshape(-1)]
    m = la != lb
    pairs, cnt = np.unique(np.column_stack([la[m], lb[m]]), axis=0, return_counts=True)
    target = np.arange(p)
    tol = config.analytic_fraction * config.tolerance
    for q in np.flatnonzero(small)[np.argsort(n_f[small])]:
        rows = (pairs[:, 0] == q) & ~held[pairs[:, 1]]
        nb, c = pairs[rows, 1], cnt[rows]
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
    new, old = _relabel(merged)
    return new, prim[old]


def _split_patches(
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
    cell = _kmeans(topo, faces, labels[faces], {int(q): k for q in which}, config, weights)
    new = labels.copy()
    base = int(labels.max()) + 1
    new[faces] = base + cell
    prim_new = np.concatenate([prim, np.zeros(int(cell.max()) + 1, dtype=np.int64)])
    prim_new[base + cell] = prim[labels[faces]]
    new, old = _relabel(new)
    return new, prim_new[old]


def _dissolve(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray, which: np.ndarray, locked: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Merge each patch in ``which`` whole into a neighbour (the repair of invalid faces
    too small to split in two).

    The neighbour is the first whose union with the patch is a disc that does not
    fold (:func:`~paramcad.brep.folds.folded_patches`; a merge must not make the
    fold that :func:`_unfold` cuts), in the order: free-form before analytic, unlocked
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
        held = np.bincount(labels, weights=locked, minlength=len(prim))[cand] > 0
        for r in cand[np.lexsort((-cnt, held, prim[cand] >= 0))]:
            trial = labels.copy()
            trial[faces] = r
            if patch_is_disc(topo, trial)[r] and (prim[r] >= 0 or not len(folded_patches(topo, trial, [r]))):
                locked[trial == r] = True  # else the disc loop splits it again by its normal spread
                labels = trial
                if prim[r] >= 0 and prim[r] != prim[q]:
                    prim[r] = -1
                break
    return _relabel_with(labels, prim)


def _unfold(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray, which: np.ndarray, locked: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`paramcad.brep.folds.cut_by_side` on the patches ``which``; the pieces are
    free-form and locked (``locked``, in place). Returns compact labels and primitives."""
    cut = cut_by_side(topo, labels, which, locked)
    ext = np.full(int(cut.max()) + 1, -1, dtype=np.int64)
    ext[: len(prim)] = prim
    return _relabel_with(cut, ext)


def _smooth_borders(
    topo: MeshTopology, labels: np.ndarray, prim: np.ndarray, iterations: int = 3,
    locked: np.ndarray | None = None, active: np.ndarray | None = None,
) -> np.ndarray:
    """Move a face to the patch that holds two of its three neighbours.

    Only between patches of the same primitive (or both free-form), so a
    border on an analytic region does not move off it. Removes the teeth of
    a border that follows mesh edges; run before :func:`_enforce`.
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
            live = np.bincount(labels, weights=active, minlength=len(prim)) > 0
            move &= live[own] & live[cand]
        if locked is not None:  # peeled disc pieces keep their faces and take none
            held = np.zeros(int(labels.max()) + 1, dtype=bool)
            held[labels[locked]] = True
            move &= ~held[own] & ~held[cand]
        if not move.any():
            break
        labels[move] = cand[move]
    return labels


def _shed_slivers(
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
    held = np.bincount(labels, weights=locked, minlength=len(prim)) > 0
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
    return _relabel_with(labels, prim) if moved else (labels, prim)


def _enforce(
    topo: MeshTopology,
    labels: np.ndarray,
    prim: np.ndarray,
    primitives: list[Plane | Cylinder],
    config: BRepConfig,
    weights: tuple[np.ndarray, np.ndarray, np.ndarray],
    normals: np.ndarray,
    locked: np.ndarray | None = None,
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The disc loop of step 4; returns labels, primitives per patch and the locked faces.

    A patch that is still no disc after 3 failed splits, or at round
    ``config.peel_round``, is cut into disc pieces (:func:`peel_discs`), which
    are locked against merges from then on. ``active`` : (F,) bool or None; only
    patches that hold an active face are tested (a refinement: the others passed
    the loop before and keep what it accepted then).
    """
    locked = np.zeros(len(labels), dtype=bool) if locked is None else locked.copy()
    tries: dict[tuple[int, int], int] = {}  # (first face, size) of a patch -> failed splits
    for round_ in range(40):
        labels, prim = _split_components(topo, labels, prim)
        labels, prim = _merge_small(topo, labels, prim, primitives, config, locked=locked)
        labels, prim = _split_components(topo, labels, prim)
        p = len(prim)
        disc = patch_is_disc(topo, labels)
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
        if active is not None:
            ok |= np.bincount(labels, weights=active, minlength=p) == 0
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
            labels, prim = _peel(topo, labels, prim, peel, locked)
            continue
        for q in bad:
            key = (int(first[q]), int(n_f[q]))
            tries[key] = tries.get(key, 0) + 1
        tiny = bad[n_f[bad] < 2 * config.min_patch_faces]
        big = bad[n_f[bad] >= 2 * config.min_patch_faces]
        if len(tiny):
            force = np.zeros(p, dtype=bool)
            force[tiny] = True
            labels, prim = _merge_small(topo, labels, prim, primitives, config, force, locked=locked)
            if len(big):  # labels changed: recompute next round
                continue
        if len(big):
            labels, prim = _split_patches(topo, labels, prim, big, config, weights)
    raise GeometryError("segmentation: could not make every patch a disc in 40 rounds")


def _cut_folds(
    topo: MeshTopology,
    labels: np.ndarray,
    prim: np.ndarray,
    primitives: list[Plane | Cylinder],
    config: BRepConfig,
    weights: tuple[np.ndarray, np.ndarray, np.ndarray],
    normals: np.ndarray,
    locked: np.ndarray,
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 4's last rule (``config.unfold_patches``): free-form patches that fold over
    their mean plane (:func:`folded_patches`) are cut by :func:`_unfold`, then the disc
    loop runs again for the pieces.

    The disc loop's normal-spread test reads scale-averaged normals and gives up on
    noisy patches (``spread_rounds``); a fold of the raw triangles is what makes a face
    invalid: at the first build of a 2,048-point motor can 42 of its 45 invalid faces
    were folded patches (288 of 9,288 free-form patches folded), on a hub cap 24 of 27.
    """
    if not config.unfold_patches:
        return labels, prim, locked
    cand = prim < 0
    if active is not None:  # a refinement: the other patches were cut before
        cand &= np.bincount(labels, weights=active, minlength=len(prim)) > 0
    fold = folded_patches(topo, labels, np.flatnonzero(cand))
    if not len(fold):
        return labels, prim, locked
    locked = locked.copy()
    labels, prim = _unfold(topo, labels, prim, fold, locked)
    return _enforce(topo, labels, prim, primitives, config, weights, normals, locked, active)


def _peel(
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
    return _relabel_with(new, np.concatenate([prim, np.array(extra, dtype=np.int64)]))


def _relabel_with(labels: np.ndarray, prim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    new, old = _relabel(labels)
    return new, prim[old]


def _ensure_count(
    topo: MeshTopology,
    labels: np.ndarray,
    prim: np.ndarray,
    primitives: list[Plane | Cylinder],
    config: BRepConfig,
    weights: tuple[np.ndarray, np.ndarray, np.ndarray],
    normals: np.ndarray,
    locked: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split the largest patches until at least ``min_patches`` exist."""
    for _ in range(20):
        p = len(prim)
        if p >= config.min_patches:
            break
        area = np.bincount(labels, weights=topo.areas, minlength=p)
        nsplit = min(config.min_patches - p, p)
        which = np.argsort(-area)[:nsplit]
        labels, prim = _split_patches(topo, labels, prim, which, config, weights)
        labels, prim, locked = _enforce(topo, labels, prim, primitives, config, weights, normals, locked)
    return labels, prim, locked


# ----------------------------------------------------------------- borders


def extract_borders(
    topo: MeshTopology, labels: np.ndarray
) -> tuple[np.ndarray, tuple[Border, ...], tuple[tuple[tuple[int, bool], ...], ...]]:
    """Corners, border chains and patch loops of a segmentation into discs.

    Every patch must be a disc (see :func:`patch_is_disc`). Loops without a
    corner, and borders whose two ends are one corner, get extra corners so
    that every border joins two distinct corners.
    """
    nv, p, a, b, g, lab = half_edges(topo, labels)
    eid = topo.face_edges.reshape(-1)
    rlab = labels[g]
    bnd = np.flatnonzero(lab != rlab)
    pv = np.unique(a * (p + 1) + lab)  # (vertex, label) pairs
    count = np.bincount(pv // (p + 1), minlength=nv)
    corner = count >= 3
    # successor of boundary half-edge (l, a->b): (l, b->.)
    key = lab[bnd] * nv + a[bnd]
    order = np.argsort(key)
    skey = key[order]

    def successor(h: int) -> int:
        k = lab[h] * nv + b[h]
        i = int(np.searchsorted(skey, k))
        if i >= len(skey) or skey[i] != k:
            raise GeometryError(f"segmentation: patch {lab[h]} has an open boundary at vertex {b[h]}")
        return int(bnd[order[i]])

    for _attempt in range(3):
        seen = np.zeros(len(a), dtype=bool)
        loops_he: list[list[int]] = [[] for _ in range(p)]
        added = False
        for h0 in bnd:
            if seen[h0]:
                continue
            loop = [int(h0)]
            seen[h0] = True
            h = successor(int(h0))
            while h != h0:
                loop.append(h)
                seen[h] = True
                h = successor(h)
                if len(loop) > len(bnd):
                    raise GeometryError("segmentation: a boundary loop does not close")
            q = int(lab[h0])
            if loops_he[q]:
                raise GeometryError(f"segmentation: patch {q} has more than one boundary loop (not a disc)")
            loops_he[q] = loop
        # extra corners: loops with < 2 corners, segments that return to their start
        for q in range(p):
            loop = loops_he[q]
            starts = a[loop]
            ci = np.flatnonzero(corner[starts])
            if len(ci) == 0:
                corner[starts[0]] = True
                corner[starts[len(loop) // 2]] = True
                added = True
            elif len(ci) == 1:
                corner[starts[(ci[0] + len(loop) // 2) % len(loop)]] = True
                added = True
        if not added:
            break
    # split loops at corners into segments; deduplicate by their smallest edge id
    borders: list[Border] = []
    key_of: dict[int, int] = {}
    loops: list[tuple[tuple[int, bool], ...]] = []
    for q in range(p):
        loop = loops_he[q]
        starts = a[loop]
        ci = np.flatnonzero(corner[starts])
        loop = loop[ci[0]:] + loop[: ci[0]]
        starts = a[loop]
        cuts = np.flatnonzero(corner[starts])
        cuts = np.append(cuts, len(loop))
        entry: list[tuple[int, bool]] = []
        for s, e in zip(cuts[:-1], cuts[1:]):
            seg = loop[s:e]
            r = set(rlab[seg].tolist())
            if len(r) != 1:
                raise GeometryError(f"segmentation: a border of patch {q} changes neighbour without a corner")
            k = int(eid[seg].min())
            if k in key_of:
                entry.append((key_of[k], False))
            else:
                verts = np.append(a[seg], b[seg[-1]])
                key_of[k] = len(borders)
                borders.append(Border(vertices=verts, left=q, right=int(r.pop())))
                entry.append((key_of[k], True))
        loops.append(tuple(entry))
    for bd in borders:
        if bd.vertices[0] == bd.vertices[-1]:
            raise GeometryError("segmentation: a border starts and ends at the same corner")
    return np.flatnonzero(corner), tuple(borders), tuple(loops)


# -------------------------------------------------------------------- main


def _allocate(
    topo: MeshTopology, region: np.ndarray, kinds: np.ndarray, config: BRepConfig, normals: np.ndarray
) -> dict[int, int]:
    """Patches per region (see the module docstring, step 2)."""
    r = int(region.max()) + 1
    area = np.bincount(region, weights=topo.areas, minlength=r)
    theta = np.radians(config.max_patch_normal_deg) / 2.0
    if config.patch_budget == "gauss_map":
        cones = np.bincount(region, weights=gauss_map_areas(topo, normals), minlength=r) / (
            2.0 * np.pi * (1.0 - np.cos(theta)))
    else:
        kappa = _face_curvature(topo, normals)
        cones = np.bincount(region, weights=topo.areas * kappa**2, minlength=r) / (np.pi * theta**2)
    need = np.where(kinds < 0, np.ceil(cones), 1.0).astype(np.int64)
    need = np.maximum(need, 1)
    target = max(int(np.ceil(config.min_patches * (1.0 + config.patch_margin))), int(need.sum()))
    target = min(target, config.max_patches)
    # an analytic region is one exact face: it takes 1 patch (the disc rule splits it where
    # it is not a disc) and leaves the budget to the free-form regions, which share it by area
    free = kinds < 0
    raw = np.ones(r)
    if free.any():
        budget = max(target - int((~free).sum()), int(free.sum()))
        raw[free] = budget * area[free] / area[free].sum()
    k = np.maximum(need, np.floor(raw).astype(np.int64))
    rest = target - int(k.sum())
    if rest > 0:
        frac = np.where(free, raw - np.floor(raw), -1.0) if free.any() else raw - np.floor(raw)
        for i in np.argsort(-frac)[:rest]:
            k[i] += 1
    n_f = np.bincount(region, minlength=r)
    k = np.minimum(k, np.maximum(n_f // max(config.min_patch_faces, 1), 1))
    return {i: int(k[i]) for i in range(r)}


def segment(topo: MeshTopology, config: BRepConfig) -> Segmentation:
    """Segment a closed mesh into disc patches (module docstring, steps 1-5).

    If the analytic regions break the mesh into more than ``max_patches``
    pieces (on very noisy meshes the primitives fall apart into fragments)
    or the patches cannot all be made discs, the mesh is segmented again
    without analytic regions; when both versions pass ``max_patches``, the
    one with fewer patches is kept.
    """
    normals = scale_normals(topo, config.normal_scale)  # shared by both versions
    analytic: Segmentation | None = None
    try:
        analytic = _segment(topo, config, config.detect_analytic, normals)
        if analytic.n_patches <= config.max_patches or not config.detect_analytic:
            return analytic
    except GeometryError:
        if not config.detect_analytic:
            raise
    try:
        free = _segment(topo, config, False, normals)
    except GeometryError:
        if analytic is None:
            raise
        return analytic
    return analytic if analytic is not None and analytic.n_patches < free.n_patches else free


def _segment(topo: MeshTopology, config: BRepConfig, analytic: bool, normals: np.ndarray) -> Segmentation:
    """One segmentation (with or without analytic regions); ``normals``: :func:`scale_normals`."""
    weights = _edge_weights(topo, config)
    if analytic:
        prim_region, primitives = analytic_regions(topo, config)
    else:
        prim_region, primitives = np.full(len(topo.faces), -1, dtype=np.int64), []
    # regions: analytic regions as found, free-form faces by connected component
    n = len(topo.faces)
    free = prim_region < 0
    key = np.where(free, -1, prim_region)
    comp = label_components(topo, np.where(free, -1, prim_region))
    region_key = np.where(free, len(primitives) + comp, key)
    region, old = _relabel(region_key)
    kinds = np.where(old < len(primitives), old, -1)
    k_of = _allocate(topo, region, kinds, config, normals)
    cell = _kmeans(topo, np.arange(n), region, k_of, config, weights)
    labels, old_cell = _relabel(cell)
    first_face = np.zeros(len(old_cell), dtype=np.int64)
    first_face[labels] = np.arange(n)
    prim = kinds[region[first_face]].astype(np.int64)
    labels = _smooth_borders(topo, labels, prim)
    labels, prim, locked = _enforce(topo, labels, prim, primitives, config, weights, normals)
    labels, prim, locked = _ensure_count(topo, labels, prim, primitives, config, weights, normals, locked)
    labels, prim, locked = _cut_folds(topo, labels, prim, primitives, config, weights, normals, locked)
    corners, borders, loops = extract_borders(topo, labels)
    return Segmentation(labels, prim, tuple(primitives), corners, borders, loops, locked)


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
    patches whole into a neighbour (``dissolve``, :func:`_dissolve`), and/or cut folded
    free-form patches into the pieces that face towards and away from their mean normal
    (``unfold``, :func:`_unfold`; before the rest, and the pieces are locked), then re-check.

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
    weights = _edge_weights(topo, config)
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
        labels, prim = _unfold(topo, labels, prim, unfold, locked)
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
            labels, prim = _dissolve(topo, labels, prim, dissolve, locked)
            split = np.unique(labels[split_faces])
        parts = [np.flatnonzero(labels == q) for q in split]
        labels, prim = _split_patches(topo, labels, prim, split, config, weights)
    else:
        parts = []
    labels = _smooth_borders(topo, labels, prim, locked=locked, active=active)
    labels, prim = _shed_slivers(topo, labels, prim, parts, config.min_patch_faces, locked)
    if normals is None:
        normals = scale_normals(topo, config.normal_scale)
    labels, prim, locked = _enforce(topo, labels, prim, primitives, config, weights, normals, locked, active)
    labels, prim, locked = _cut_folds(topo, labels, prim, primitives, config, weights, normals, locked, active)
    corners, borders, loops = extract_borders(topo, labels)
    return Segmentation(labels, prim, tuple(primitives), corners, borders, loops, locked)
