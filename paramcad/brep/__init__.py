"""Mesh -> B-Rep: a closed triangle mesh becomes a valid OCCT solid within 0.05 mm.

Paper, sec. II.E.1: segmented NURBS fitting with a Hausdorff distance below
0.05 mm and 100 to 500 patches adapted to the model's complexity.

Pipeline of :func:`fit_brep` (details in the modules and ``docs/brep.md``):

1. ``mesh``     validate the mesh (closed, manifold, oriented outward, finite);
2. ``segment``  planes and cylinders by RANSAC (:mod:`paramcad.primitives`),
                the rest free-form; geodesic k-means into disc-shaped patches;
                borders = chains of mesh edges between corners;
3. ``fit``      every border curve fitted ONCE and shared by its two faces
                (one TopoDS_Edge on shared TopoDS_Vertex objects); planes and
                cylinders exact, other patches bicubic B-spline height fields;
                the shell is closed by construction (no sewing);
4. ``check``    BRepCheck, closedness, volume and area, two-sided distances;
                patches over the tolerance are split (or turned from analytic
                into free-form) and refitted, at most ``max_rounds`` times
                (and at most ``repair_rounds`` more to split invalid faces, or
                merge into a neighbour those too small to split or lying
                mostly on faces an earlier repair touched; then, at most
                ``facet_repairs`` times, faces still invalid become their
                triangles, each an exact plane),
                and only while each round lowers the worst patch bound (or the
                count of patches over it), and each check the Hausdorff
                distance, by 5 %; then faces still over it (small ones, at most
                ``facet_max_share`` of the area) become their triangles, each an
                exact plane (``refine.facet_patches``); the best solid goes through a STEP file and
                OCCT's reader (``roundtrip``), and faces that break there take
                a repair round too; the best solid of the rounds is returned
                (valid first, then read back valid, then the smaller Hausdorff
                distance); where it is invalid in memory but reads back valid,
                the read-back (healed) solid is returned and measured instead.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from paramcad.brep.check import (
    BRepReport,
    DeviationStats,
    StageSeconds,
    brep_to_mesh,
    deviation_stats,
    face_points_over,
    mesh_to_brep,
    mesh_to_faces,
    topology_status,
    volume_area,
)
from paramcad.brep.config import DEFAULT_BREP_CONFIG, BRepConfig
from paramcad.brep.assemble import BuiltSolid, build_solid
from paramcad.brep.fit import Geometry, fit_geometry
from paramcad.brep.mesh import MeshTopology, check_closed_mesh, mesh_topology, mesh_volume_area, refine_longest_edges
from paramcad.brep.folds import folded_patches
from paramcad.brep.roundtrip import RoundTrip, healed_solid, patches_at, step_round_trip
from paramcad.brep.cells import scale_normals
from paramcad.brep.refine import facet_faces, facet_mask, refine_segmentation
from paramcad.brep.segmentation import Segmentation, segment
from paramcad.errors import GeometryError
from paramcad.metrics import MeshDistance

log = logging.getLogger("paramcad.brep")

__all__ = [
    "BRepConfig",
    "DEFAULT_BREP_CONFIG",
    "BRepResult",
    "BRepReport",
    "DeviationStats",
    "StageSeconds",
    "Segmentation",
    "fit_brep",
    "check_closed_mesh",
    "refine_longest_edges",
]


@dataclass(frozen=True)
class BRepResult:
    """What :func:`fit_brep` returns.

    solid : OCP ``TopoDS_Solid``. report : :class:`BRepReport`.
    segmentation : the final patches (``labels`` maps every mesh face to its
    patch; patch i is ``faces[i]``). faces : the ``TopoDS_Face`` of every
    patch, in patch order. kinds : "plane", "cylinder" or "bspline" per patch.
    vertex_deviation : (V,) float, mm: for every mesh vertex the largest
    mesh -> B-Rep distance measured at it (the corner samples of its triangles
    against their own patch; the figures behind ``report.mesh_to_brep``), the
    values of the deviation colour map.
    """

    solid: Any
    report: BRepReport
    segmentation: Segmentation = field(repr=False)
    faces: tuple[Any, ...] = field(repr=False)
    kinds: tuple[str, ...] = field(repr=False)
    vertex_deviation: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)


def _vertex_deviation(seg: Segmentation, mesh_faces: np.ndarray, n_vertices: int, d: np.ndarray) -> np.ndarray:
    """Per-vertex maximum of the corner samples of ``mesh_to_brep`` (7 per triangle, patch order)."""
    order = np.concatenate([np.asarray(f, dtype=np.int64) for f in seg.patch_faces()])
    corners = np.asarray(d).reshape(len(order), 7)[:, :3]  # BARYCENTRIC rows 0-2 are the vertices
    out = np.zeros(n_vertices)
    np.maximum.at(out, mesh_faces[order].ravel(), corners.ravel())
    out.flags.writeable = False
    return out


def _invalid_faces(built: BuiltSolid) -> list[int]:
    from OCP.BRepCheck import BRepCheck_Analyzer

    return [p for p, f in enumerate(built.faces) if not BRepCheck_Analyzer(f).IsValid()]


def fit_brep(vertices: Any, faces: Any, config: BRepConfig = DEFAULT_BREP_CONFIG) -> BRepResult:
    """Fit a valid closed B-Rep solid to a closed, manifold, outward triangle mesh.

    vertices : (V, 3) float, mm; faces : (F, 3) int.
    Raises GeometryError naming the failed check when the mesh is empty,
    non-finite, open, non-manifold, inconsistently oriented or inside out.
    The result is returned even where the tolerance is missed; read
    ``result.report.met`` and its figures.
    """
    t_start = time.perf_counter()
    v, f = check_closed_mesh(vertices, faces)
    topo = mesh_topology(v, f)
    t_validate = time.perf_counter() - t_start
    sec = {"segment": 0.0, "fit": 0.0, "assemble": 0.0, "check": 0.0}
    t = time.perf_counter()
    to_mesh = MeshDistance(topo.vertices, topo.faces)  # B-Rep -> mesh distances, one tree for every round
    sec["check"] += time.perf_counter() - t

    t = time.perf_counter()
    seg = segment(topo, config)
    sec["segment"] += time.perf_counter() - t
    log.info("segmented %d faces into %d patches in %.1f s", len(f), seg.n_patches, sec["segment"])
    # refinement stops at max_patches, or, where the first segmentation already has more,
    # at extra_patches more than it had
    cap = config.max_patches
    if seg.n_patches > cap:
        cap = int(seg.n_patches * (1.0 + config.extra_patches))
    tol = config.tolerance
    rounds = repairs = 0  # all rounds, and those that repaired invalid faces
    geo: Geometry | None = None
    built: BuiltSolid | None = None
    m2b = b2m = None
    n_exact = 0
    levels: dict[int, int] = {}  # border -> escalation level, for this segmentation
    worst_prev, n_over_prev = np.inf, 1 << 62  # largest patch bound and patches over it before the last split round
    h_prev, n_miss_prev = np.inf, 1 << 62  # Hausdorff distance and faces over it before the last face split
    best: tuple[Any, ...] | None = None
    surface_cache: dict[Any, Any] = {}  # border curves and patch surfaces by their inputs, across rounds
    repaired = np.zeros(len(f), dtype=bool)  # faces of the patches an earlier round found invalid
    round_trip: tuple[BuiltSolid, RoundTrip] | None = None  # the last solid sent through STEP, and what came back
    scaled: list[np.ndarray] = []  # the scale-averaged face normals, once (for every refinement)
    faceted = np.zeros(len(f), dtype=bool)  # mesh faces the facet fallback made plane faces of their own
    facet_rounds = facet_repairs = 0
    late_edge_rounds = 0  # edge rounds after max_rounds
    last_bad_tri = np.zeros(0, dtype=np.int64)  # mesh faces of the last build's invalid faces
    facet_base: Segmentation | None = None  # the segmentation the last facet step started from

    def too_small(patches: np.ndarray) -> np.ndarray:
        """Those of ``patches`` too small to split in two (refine_segmentation skips them): merged
        whole into a neighbour instead, in the rounds after a check (faces over the tolerance
        whose fitted bound was fine), where the best solid so far is kept if the merge does
        worse. A 2,048-point knob (seed 4001): one such face kept the solid at 0.115 mm; merged,
        0.049 mm. In the rounds before the first check it made a flanged bracket worse (a merged
        patch at 0.233 mm; Hausdorff 0.074 -> 0.134 mm), so they only split (docs/brep.md)."""
        n_f = np.bincount(seg.labels, minlength=seg.n_patches)
        small = patches[n_f[patches] < 2 * config.min_patch_faces]
        if len(small):
            log.info("round %d: %d of the %d patches over are too small to split: merged into a neighbour",
                     rounds, len(small), len(patches))
        return small

    def refined(patches: np.ndarray, split_analytic: bool = False, repair: bool = False,
                dissolve: np.ndarray | None = None, unfold: np.ndarray | None = None) -> Segmentation | None:
        """A refined segmentation, or None when no round is left or the count would pass the maximum
        (``repair``: splits of invalid faces, which the maximum does not block: a valid solid comes first;
        ``dissolve``: invalid patches merged into a neighbour instead; ``unfold``: invalid patches
        that fold, cut by their facing sides)."""
        nonlocal rounds, repairs
        if repair and repairs >= config.repair_rounds:
            return None
        if not repair and (rounds - repairs >= config.max_rounds or seg.n_patches >= cap):
            return None
        t0 = time.perf_counter()
        if not scaled:
            scaled.append(scale_normals(topo, config.normal_scale))
        new = _refine(topo, seg, patches, config, split_analytic, limit=not repair, cap=cap, lock=repair,
                      dissolve=dissolve, unfold=unfold, normals=scaled[0])
        sec["segment"] += time.perf_counter() - t0
        if new is seg or (new.n_patches > cap and not repair):
            return None
        rounds += 1
        repairs += int(repair)
        return new

    def repaired_segmentation(bad: np.ndarray, why: str) -> Segmentation | None:
        """The repair of the patches ``bad`` of ``seg`` (faces BRepCheck rejects, in memory or read back
        from STEP): cut if they fold, merged into a neighbour if too small to split or recurring, else split."""
        n_f = np.bincount(seg.labels, minlength=seg.n_patches)
        log.info("round %d: %d %s faces: %s", rounds, len(bad), why, ", ".join(
            f"patch {p} ({seg.kind(p)}, {n_f[p]} triangles, {len(seg.loops[p])} borders)" for p in bad[:8]))
        # merged whole into a neighbour: patches too small to split, and those that lie
        # mostly on faces an earlier repair touched (motor can, 2,048 points: a 7-triangle
        # face merged into its neighbour, whose split gave a 7-triangle invalid face again,
        # for 3 rounds); so a region that stays invalid grows instead of splitting again
        # patches that fold over their mean plane are cut into the pieces facing towards
        # and away from it: neither a merge nor a split by 2-means removes a fold
        fold = folded_patches(topo, seg.labels, bad[seg.patch_primitive[bad] < 0])
        recurring = np.bincount(seg.labels, weights=repaired, minlength=seg.n_patches)[bad] >= 0.5 * n_f[bad]
        merge = np.setdiff1d(bad[(n_f[bad] < 2 * config.min_patch_faces) | recurring], fold)
        repaired[np.isin(seg.labels, bad)] = True
        new = refined(bad, split_analytic=True, repair=True, dissolve=merge, unfold=fold)
        if new is not None:
            repaired[np.isin(new.labels, np.unique(new.labels[np.isin(seg.labels, merge)]))] = True  # hosts
        return new

    def faceted_repair(bad: np.ndarray) -> tuple[Segmentation, dict[int, int]] | None:
        """The last resort for the patches ``bad`` of ``seg`` that stay invalid once the repair rounds
        are used up (or the last left them on the same triangles): their triangles become plane faces
        of their own (``facet_repairs`` times at most, the smallest patches first, within
        ``facet_max_share`` of the area); None when none fits."""
        nonlocal rounds, repairs, facet_repairs
        if facet_repairs >= config.facet_repairs:
            return None
        faces_of = seg.patch_faces()
        room = config.facet_max_share * topo.areas.sum() - topo.areas[faceted].sum()
        done = facet_mask(seg, faceted)  # a facet already is its triangle's plane
        take = []
        for p in sorted((int(q) for q in bad), key=lambda q: len(faces_of[q])):
            area = float(topo.areas[faces_of[p]].sum())
            if not done[p] and area <= room:
                room -= area
                take.append(faces_of[p])
        if not take:
            log.info("round %d: the invalid faces stay (no room for their triangles as facets)", rounds)
            return None
        tri = np.concatenate(take)
        faceted[tri] = True
        new = facet_faces(topo, seg, tri, config, scaled[0] if scaled else None)
        rounds, repairs, facet_repairs = rounds + 1, repairs + 1, facet_repairs + 1
        facets = facet_mask(new, faceted)
        log.info("round %d: the repairs are used up or change nothing: %d invalid faces made %d plane faces, one a triangle",
                 rounds, len(take), len(tri))
        return new, {b: 2 for b, bd in enumerate(new.borders) if facets[bd.left] or facets[bd.right]}

    def repair(bad: np.ndarray, why: str) -> bool:
        """Replace ``seg`` by the repair of its patches ``bad`` (faces BRepCheck rejects, in memory or
        read back from STEP): a repair round while one is left, then their triangles as facets;
        False when neither applies. A repair that left the invalid faces on the same triangles is
        not repeated: their triangles become facets at once (2,048-point hub cap 4000: one
        15-triangle face invalid for 5 repair rounds of ~45 s that changed nothing)."""
        nonlocal seg, levels, worst_prev, n_over_prev, last_bad_tri
        bad_tri = np.flatnonzero(np.isin(seg.labels, bad))
        stuck = np.array_equal(bad_tri, last_bad_tri)
        last_bad_tri = bad_tri
        if stuck:
            log.info("round %d: the last repair left the %s faces on the same %d triangles", rounds, why, len(bad_tri))
        new = None if stuck else repaired_segmentation(bad, why)
        if new is not None:
            seg, levels = new, {}
            return True
        last = faceted_repair(bad)
        if last is None:
            return False
        (seg, levels), worst_prev, n_over_prev = last, 0.0, 0  # no split before the check
        return True

    while True:
        t = time.perf_counter()
        geo = fit_geometry(topo, seg, config, edge_levels=levels, cache=surface_cache)
        sec["fit"] += time.perf_counter() - t
        bounds = geo.bounds
        over = np.flatnonzero(bounds > tol)
        worst = float(bounds[np.isfinite(bounds)].max(initial=0.0))
        log.info("round %d: %d patches, %d fitted over %.3g mm, worst bound %.3f mm (%.0f s so far)",
                 rounds, seg.n_patches, len(over), tol, worst, time.perf_counter() - t_start)
        # a split round that lowered neither the worst bound nor the count of patches over the
        # tolerance by 5 % is not repeated (noise, not shape, is what is left); the count alone
        # counts too: one patch that cannot be split (2,048-point knob: 0.897 mm, 3 rounds)
        # must not stop the splits of the 550 others
        if len(over) and (worst < 0.95 * worst_prev or len(over) < 0.95 * n_over_prev):
            new = refined(over)
            if new is not None:
                seg, levels, worst_prev, n_over_prev = new, {}, worst, len(over)
                continue
        t = time.perf_counter()
        built = build_solid(seg, geo, cache=surface_cache)
        bad_faces = _invalid_faces(built)
        sec["assemble"] += time.perf_counter() - t
        if bad_faces and repair(np.array(bad_faces), "invalid"):
            continue
        t = time.perf_counter()
        d_m2b, per_m2b, n_exact = mesh_to_brep(topo, seg, geo, built.surfaces, tol, cache=surface_cache)
        d_m2b, per_m2b, _ = mesh_to_faces(topo, seg, built.faces, d_m2b, tol)
        areas = np.bincount(seg.labels, weights=topo.areas, minlength=seg.n_patches)
        d_b2m, per_b2m, per_edge = brep_to_mesh(built, topo, areas, config.check_samples, to_mesh)
        sec["check"] += time.perf_counter() - t
        m2b, b2m = (d_m2b, per_m2b), (d_b2m, per_b2m)
        log.info("round %d: solid %s, Hausdorff %.3f mm, %d faces over %.3g mm", rounds,
                 "valid" if not bad_faces else f"with {len(bad_faces)} invalid faces",
                 float(max(d_m2b.max(), d_b2m.max())), int((np.maximum(per_m2b, per_b2m) > tol).sum()), tol)
        # the best solid so far (valid first, then not found broken by a STEP round trip, then the
        # smaller Hausdorff distance, then fewer faces over the tolerance): a split round can make
        # one new patch worse than all before (knob: 0.056 -> 0.144 mm); on a tie the solid with
        # fewer faces left over gives the facet step less to do (flanged bracket, 2,048 points,
        # seed 4001: a faceted solid with 1 face over lost to an earlier one with 3, both 0.067 mm)
        key = (not bad_faces, True, -float(max(d_m2b.max(), d_b2m.max())),
               -int((np.maximum(per_m2b, per_b2m) > tol).sum()))
        if best is None or key > best[0]:
            best = (key, seg, geo, built, m2b, b2m, n_exact, per_edge)
        # faces over the tolerance whose own bound was fine: split / make free-form, unless
        # the last such split lowered neither the Hausdorff distance nor the count of faces
        # over the tolerance by 5 %: on a 2,048-point bracket the distance stayed at 1.31 mm
        # and ~1,100 faces over for 3 rounds of ~60 s, noise that splits do not remove
        h = float(max(d_m2b.max(), d_b2m.max()))
        over = np.flatnonzero((np.maximum(per_m2b, per_b2m) > tol) & (bounds <= tol))
        n_miss = int((np.maximum(per_m2b, per_b2m) > tol).sum())
        stalled = h >= 0.95 * h_prev and n_miss >= 0.95 * n_miss_prev
        if len(over) and stalled:
            log.info("round %d: the last split left the Hausdorff distance at %.3f mm and %d faces over: "
                     "no more splits", rounds, h, n_miss)
        if len(over) and not stalled:
            new = refined(over, dissolve=too_small(over))
            if new is not None:
                seg, levels = new, {}
                h_prev, n_miss_prev = h, n_miss
                continue
        # edges off the mesh: same patches, tighter curves (then the chain itself)
        # (``edge_rounds`` more once the split rounds are used up: they refit the curves only;
        # and whatever the budget when the curves are all that is over -- every face within the
        # tolerance of a valid solid -- since the levels stop at 2 that is two rounds at most:
        # a 2,048-point hub cap (seed 4009) ended at 0.0505 mm with one 4 mm curve over, its
        # edge rounds taken before the facet step made the faces meet)
        edges = [int(b) for b in np.flatnonzero(per_edge > tol) if levels.get(int(b), 0) < 2]
        finishing = not bad_faces and n_miss == 0
        if edges and (rounds - repairs < config.max_rounds or late_edge_rounds < config.edge_rounds or finishing):
            if finishing and rounds - repairs >= config.max_rounds and late_edge_rounds >= config.edge_rounds:
                log.info("round %d: only %d border curves are over the tolerance: refit past the round budget",
                         rounds, len(edges))
            late_edge_rounds += int(rounds - repairs >= config.max_rounds)
            rounds += 1
            for b in edges:
                levels[b] = levels.get(b, 0) + 1
            continue
        # the last split: faces of the best solid still over the tolerance (and small enough)
        # become their triangles, each an exact plane face; their borders are the mesh edges
        if facet_rounds < config.facet_rounds and best[1] is not facet_base:  # not again when the last did no better
            bseg = facet_base = best[1]
            take, n_whole, n_part = _facet_choice(topo, bseg, best[4][0], np.maximum(best[4][1], best[5][1]),
                                                  faceted, config, best[3].faces, to_mesh)
            if len(take):
                facet_rounds += 1
                faceted[take] = True
                seg = facet_faces(topo, bseg, take, config, scaled[0] if scaled else None)
                # no split for a fitted bound before the check: the patches whose bound is over
                # had been checked within the tolerance (a device shell met here and then took
                # 3 more split rounds, 5 minutes, to the same 0.050 mm)
                worst_prev, n_over_prev = 0.0, 0
                facets = facet_mask(seg, faceted)
                levels = {b: 2 for b, bd in enumerate(seg.borders) if facets[bd.left] or facets[bd.right]}
                log.info("round %d: %d triangles made plane faces, one a triangle: %d whole faces over %.3g mm "
                         "and the triangles over it of %d larger ones", rounds, len(take), n_whole, tol, n_part)
                continue
        # the best solid through a STEP file and OCCT's reader: the faces that break there are
        # repaired like invalid ones (the best solid stays, ranked below every one that survives)
        if config.step_check and best[0][1] and (round_trip is None or round_trip[0] is not best[3]):
            t = time.perf_counter()
            rt = step_round_trip(best[3].solid)
            sec["check"] += time.perf_counter() - t
            round_trip = (best[3], rt)
            log.info("round %d: the best solid %s", rounds, "reads back valid from STEP" if rt.valid else
                     f"reads back from STEP with {len(rt.broken_centroids)} invalid faces at every uncertainty")
            if not rt.valid:
                best = ((best[0][0], False) + best[0][2:],) + best[1:]
                if best[0][0] and len(rt.broken_centroids):
                    seg = best[1]
                    if repair(patches_at(rt.broken_centroids, topo, seg.labels), "read-back invalid"):
                        continue
                elif best[0][0]:  # a repair round that splits nothing repeats the same solid (a radome: 6 x 90 s)
                    log.info("round %d: nothing in the read-back solid points at a patch: no repair round", rounds)
        break
    assert best is not None
    rt_best = round_trip[1] if round_trip is not None and round_trip[0] is best[3] else None
    step_valid = None if rt_best is None else rt_best.valid
    (valid_in_memory, *_), seg, geo, built, m2b, b2m, n_exact, per_edge = best
    t = time.perf_counter()
    healed = None
    if not valid_in_memory and rt_best is not None and rt_best.solid is not None:
        # invalid in memory, valid once OCCT's reader has healed the file: return what the file holds
        # (2,048-point device shell and bracket, session 13); its surfaces are the fitted ones, so the
        # mesh -> B-Rep distances stand, and its faces and edges are measured again
        healed = healed_solid(built, rt_best.solid)
        if healed is None:
            log.info("the read-back solid's faces do not match the patches: the fitted solid is kept")
        else:
            built = healed
            areas = np.bincount(seg.labels, weights=topo.areas, minlength=seg.n_patches)
            d_b2m, per_b2m, per_edge = brep_to_mesh(built, topo, areas, config.check_samples, to_mesh)
            b2m = (d_b2m, per_b2m)
            log.info("the fitted solid is invalid in memory and valid read back from STEP: the read-back "
                     "solid is returned (Hausdorff %.3f mm)", float(max(m2b[0].max(), d_b2m.max())))
    valid, n_solids, n_shells, n_free, closed = topology_status(built.solid)
    vol_b, area_b = volume_area(built.solid)
    vol_m, area_m = mesh_volume_area(topo.vertices, topo.faces)
    sec["check"] += time.perf_counter() - t
    kinds = tuple(seg.kind(p) for p in range(seg.n_patches))
    facets = facet_mask(seg, faceted)
    per = np.maximum(m2b[1], b2m[1])
    edges_over = int((per_edge > tol).sum())
    report = BRepReport(
        n_patches=seg.n_patches,
        n_planes=kinds.count("plane"),
        n_cylinders=kinds.count("cylinder"),
        n_bspline=kinds.count("bspline"),
        n_edges=len(built.edges),
        n_vertices=len(geo.corner_points),
        rounds=rounds,
        valid=valid,
        n_solids=n_solids,
        n_shells=n_shells,
        n_free_edges=n_free,
        closed=closed,
        volume_mesh=vol_m,
        volume_brep=vol_b,
        volume_error=vol_b / vol_m - 1.0,
        area_mesh=area_m,
        area_brep=area_b,
        area_error=area_b / area_m - 1.0,
        mesh_to_brep=deviation_stats(m2b[0], n_exact),
        brep_to_mesh=deviation_stats(b2m[0], len(b2m[0])),
        hausdorff=float(max(m2b[0].max(), b2m[0].max())),
        max_edge_tolerance=built.max_edge_tolerance,
        patches_over_tolerance=int((per > tol).sum()),
        edges_over_tolerance=edges_over,
        step_valid=step_valid,
        step_uncertainty=None if rt_best is None else rt_best.uncertainty,
        step_healed=healed is not None,
        n_facets=int(facets.sum()),
        facet_area_share=float(topo.areas[facets[seg.labels]].sum() / topo.areas.sum()),
        tolerance=tol,
        size_tolerance=config.size_tolerance,
        seconds=StageSeconds(
            validate=t_validate,
            segment=sec["segment"],
            fit=sec["fit"],
            assemble=sec["assemble"],
            check=sec["check"],
            total=time.perf_counter() - t_start,
        ),
    )
    vdev = _vertex_deviation(seg, topo.faces, len(topo.vertices), m2b[0])
    return BRepResult(built.solid, report, seg, built.faces, kinds, vdev)


def _refine(
    topo: Any, seg: Segmentation, patches: np.ndarray, config: BRepConfig, split_analytic: bool = False,
    limit: bool = True, cap: int | None = None, lock: bool = False, dissolve: np.ndarray | None = None,
    unfold: np.ndarray | None = None, normals: np.ndarray | None = None,
) -> Segmentation:
    """Split the free-form patches among ``patches`` and turn analytic ones free-form
    (or split them too, with ``split_analytic``); with ``limit`` at most up to ``cap``
    patches; ``lock``: the split patches' faces are locked against merges (the repair);
    ``dissolve``: those of ``patches`` to merge whole into a neighbour instead (without
    ``split_analytic`` only free-form ones); ``unfold``: those to cut into the pieces facing towards and away
    from their mean normal (with ``split_analytic``). Returns ``seg`` itself when the refined
    patches cannot all be made discs."""
    analytic = np.array([p for p in patches if seg.patch_primitive[p] >= 0], dtype=np.int64)
    free = np.array([p for p in patches if seg.patch_primitive[p] < 0], dtype=np.int64)
    dissolve = np.zeros(0, dtype=np.int64) if dissolve is None else np.asarray(dissolve, dtype=np.int64)
    unfold = np.zeros(0, dtype=np.int64) if unfold is None else np.asarray(unfold, dtype=np.int64)
    try:
        if split_analytic:
            return refine_segmentation(topo, seg, config, split=np.setdiff1d(patches, np.union1d(dissolve, unfold)),
                                       limit=limit, cap=cap, lock=lock, dissolve=dissolve, unfold=unfold,
                                       normals=normals)
        dissolve = np.intersect1d(dissolve, free)
        return refine_segmentation(topo, seg, config, split=np.setdiff1d(free, dissolve), demote=analytic,
                                   limit=limit, cap=cap, lock=lock, dissolve=dissolve, normals=normals)
    except GeometryError:
        return seg


def _facet_choice(
    topo: MeshTopology, seg: Segmentation, d_m2b: np.ndarray, per_patch: np.ndarray, faceted: np.ndarray,
    config: BRepConfig, brep_faces: Any = None, distance: MeshDistance | None = None,
) -> tuple[np.ndarray, int, int]:
    """The triangles the facet step makes plane faces: of each patch over the tolerance (the
    furthest over first; not the facets already made), all of them when it has at most
    ``facet_max_faces``, else (``facet_partial``) those whose mesh -> B-Rep samples are over the
    tolerance, or, when none is (the face is over from its own side), the triangles nearest the
    face's samples that are over it (``brep_faces``: the solid's TopoDS_Face per patch), and the
    triangles of the patch that share a vertex with them; within ``facet_max_share`` of the
    mesh area: a face with no room left for all its triangles gives those over the tolerance
    (``facet_partial``), and one with no room for those either is passed over.

    d_m2b : (7 F,) distances of :func:`mesh_to_brep` / :func:`mesh_to_faces` (patch order);
    per_patch : (P,) largest distance either way, mm; faceted : (F,) bool, the facets so far.
    Returns the triangles, and how many patches gave all and some of theirs.
    """
    from scipy.spatial import cKDTree

    tol = config.tolerance
    faces_of = seg.patch_faces()
    tri_d = np.zeros(len(seg.labels))
    tri_d[np.concatenate(faces_of)] = d_m2b.reshape(-1, 7).max(axis=1)
    over = np.flatnonzero((per_patch > tol) & ~facet_mask(seg, faceted))
    room = config.facet_max_share * topo.areas.sum() - topo.areas[faceted].sum()
    take: list[np.ndarray] = []
    n_whole = n_part = 0

    def hot(p: int, fp: np.ndarray, sample: bool = True) -> np.ndarray:
        """The triangles of patch ``p`` over the tolerance and their vertex neighbours in it
        (``sample``: where no mesh sample is over, those under the face's samples over it)."""
        over_tri = fp[tri_d[fp] > tol]
        if not len(over_tri) and sample and brep_faces is not None:  # over from the B-Rep side: the triangles under it
            pts = face_points_over(brep_faces[p], topo, float(topo.areas[fp].sum()), float(topo.areas.sum()),
                                   config.check_samples, tol, distance)
            over_tri = fp[np.unique(cKDTree(topo.centroids[fp]).query(pts)[1])] if len(pts) else over_tri
        if not len(over_tri):  # over at an edge only: its curve, not a triangle, is what is off
            return over_tri
        return fp[np.isin(topo.faces[fp], topo.faces[over_tri]).any(axis=1)]

    smallest = float(topo.areas.min())
    for p in over[np.argsort(-per_patch[over], kind="stable")]:
        if room < smallest:
            break
        fp = faces_of[p]
        whole = len(fp) <= config.facet_max_faces
        if not whole and not config.facet_partial:
            continue
        pick = fp if whole else hot(int(p), fp)
        area = float(topo.areas[pick].sum())
        if whole and area > room and config.facet_partial and len(fp) > 1:
            # no room left for the whole face: its triangles over the tolerance may fit (a
            # 25,000-point flanged bracket ended at 0.0502 mm with 2 faces over for want of room)
            pick = hot(int(p), fp, sample=False)
            area = float(topo.areas[pick].sum())
        if not len(pick) or area > room:
            continue
        room -= area
        take.append(pick)
        n_whole += int(len(pick) == len(fp))
        n_part += int(len(pick) < len(fp))
    return (np.unique(np.concatenate(take)) if take else np.zeros(0, dtype=np.int64)), n_whole, n_part
