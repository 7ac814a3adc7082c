"""Segmentation of a closed triangle mesh into disc-shaped patches and their borders.

The first segmentation of a mesh; :mod:`paramcad.brep.refine` changes one after a fit.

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
4. Validity (:mod:`paramcad.brep.validity`): border smoothing, connected
   parts, small patches merged, and every patch split until it is a topological
   disc, a free-form height field within ``max_patch_normal_deg`` and no
   cylinder that wraps around its axis; folded free-form patches cut.
5. Borders (:func:`extract_borders`): corners are the vertices where three or
   more patches meet; a border is a chain of mesh edges between two corners
   with one patch on each side.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from paramcad.brep.analytic import analytic_regions
from paramcad.brep.cells import (
    edge_weights,
    face_curvature,
    gauss_map_areas,
    geodesic_kmeans,
    relabel,
    scale_normals,
)
from paramcad.brep.config import BRepConfig
from paramcad.brep.discs import half_edges, label_components, patch_is_disc
from paramcad.brep.mesh import MeshTopology
from paramcad.brep.validity import DiscRules, cut_folds, enforce_discs, ensure_count, smooth_borders
from paramcad.errors import GeometryError
from paramcad.primitives import Cylinder, Plane

__all__ = ["Border", "Segmentation", "segment", "extract_borders", "patch_is_disc"]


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

    # every boundary half-edge's successor at once (a per-edge searchsorted was ~700,000
    # calls and 6 s of a 2,048-point fit); a dict of Python ints for the walk below
    nxt = lab[bnd] * nv + b[bnd]
    at = np.minimum(np.searchsorted(skey, nxt), max(len(skey) - 1, 0))
    open_ = np.flatnonzero(skey[at] != nxt) if len(skey) else np.zeros(0, dtype=np.int64)
    if len(open_):
        h = int(bnd[open_[0]])
        raise GeometryError(f"segmentation: patch {lab[h]} has an open boundary at vertex {b[h]}")
    succ_of = dict(zip(bnd.tolist(), bnd[order[at]].tolist()))
    successor = succ_of.__getitem__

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
        kappa = face_curvature(topo, normals)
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
    one with fewer patches is kept. Where no primitive was found the second
    version would be the same segmentation and is not run (on a 2,048-point
    mounting bracket, 3,450 patches: half of the stage's 60 s).
    """
    normals = scale_normals(topo, config.normal_scale)  # shared by both versions
    analytic: Segmentation | None = None
    try:
        analytic = _segment(topo, config, config.detect_analytic, normals)
        if analytic.n_patches <= config.max_patches or not config.detect_analytic or not analytic.primitives:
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
    weights = edge_weights(topo, config)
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
    region, old = relabel(region_key)
    kinds = np.where(old < len(primitives), old, -1)
    k_of = _allocate(topo, region, kinds, config, normals)
    cell = geodesic_kmeans(topo, np.arange(n), region, k_of, config, weights)
    labels, old_cell = relabel(cell)
    first_face = np.zeros(len(old_cell), dtype=np.int64)
    first_face[labels] = np.arange(n)
    prim = kinds[region[first_face]].astype(np.int64)
    labels = smooth_borders(topo, labels, prim)
    rules = DiscRules(topo, primitives, config, weights, normals)
    labels, prim, locked = enforce_discs(rules, labels, prim)
    labels, prim, locked = ensure_count(rules, labels, prim, locked)
    labels, prim, locked = cut_folds(rules, labels, prim, locked)
    corners, borders, loops = extract_borders(topo, labels)
    return Segmentation(labels, prim, tuple(primitives), corners, borders, loops, locked)
