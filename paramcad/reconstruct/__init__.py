"""Reconstruct stage: point cloud (mm) -> watertight, outward, checked triangle mesh.

Pipeline of paper section II.D, one module per sub-stage::

    outliers.py   density outlier removal (mu - 2 sigma on log kNN density)
    normals.py    PCA normals, MST-consistent, outward (divergence-theorem sign)
    signed_orientation.py  thin walls: signed graph + wall-side priors (default)
    densify.py    sparse clouds: disc points on local quadrics up to 16,384 (ours)
    poisson.py    screened Poisson (adobe-lagrange), largest component, small holes
    handles.py    cut and cap small handles (tunnels through thin walls; ours)
    smoothing.py  Taubin (100 x 0.3) / volume-constrained Laplacian (paper: 20 x 0.3),
                  opt-in: then the faces that still kink against their neighbours flattened (ours)
    snap.py       planar / cylindrical regions onto their primitives (ours, opt-in)
    optimise.py   Formulas 12-15 by gradient descent in torch (when targets given)
    subdivide.py  Loop subdivision where faces bend more than the B-Rep tolerance allows (ours)
    checks.py     watertight + manifold (trimesh process=False, manifold3d),
                  outward, no self-intersections, near the input points and covering
                  them, no area the points do not support

Settings are the frozen dataclasses of :mod:`paramcad.reconstruct.config`
(paper defaults in one place). ``import paramcad.reconstruct`` loads neither
lagrange nor torch; they load when first used.
"""

from __future__ import annotations

import sys
import time
import types
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from paramcad.errors import PointCloudError
from paramcad.reconstruct.checks import check_mesh, mesh_report, raise_if_failed, signed_volume
from paramcad.reconstruct.config import (
    CheckConfig,
    DensifyConfig,
    HandleConfig,
    NormalConfig,
    OptimiseConfig,
    OutlierConfig,
    PoissonConfig,
    ReconstructConfig,
    SmoothingConfig,
    SnapConfig,
    SubdivisionConfig,
)
from paramcad.reconstruct.densify import densify_points
from paramcad.reconstruct.handles import remove_small_handles
from paramcad.reconstruct.normals import estimate_normals
from paramcad.reconstruct.optimise import OptimiseTargets, optimise_mesh
from paramcad.reconstruct.outliers import density_outlier_mask, validate_normals, validate_points
from paramcad.reconstruct.poisson import close_small_holes, largest_component, screened_poisson
from paramcad.reconstruct.smoothing import despike, kink_angles, smooth_mesh, untangle
from paramcad.reconstruct.subdivide import edge_sagitta, subdivide_coarse
from paramcad.reconstruct.snap import snap_to_primitives

__all__ = [
    "CheckConfig",
    "DensifyConfig",
    "HandleConfig",
    "MeshResult",
    "NormalConfig",
    "OptimiseConfig",
    "OptimiseTargets",
    "OutlierConfig",
    "PoissonConfig",
    "ReconstructConfig",
    "SmoothingConfig",
    "SnapConfig",
    "SubdivisionConfig",
    "check_mesh",
    "densify_points",
    "density_outlier_mask",
    "despike",
    "edge_sagitta",
    "estimate_normals",
    "kink_angles",
    "mesh_report",
    "optimise_mesh",
    "reconstruct_mesh",
    "remove_small_handles",
    "screened_poisson",
    "smooth_mesh",
    "snap_to_primitives",
    "subdivide_coarse",
]


@dataclass(frozen=True)
class MeshResult:
    """A reconstructed mesh.

    vertices : (V, 3) float64, mm (read-only array)
    faces    : (F, 3) int64, outward winding (read-only array)
    report   : counts and seconds per sub-stage (see :func:`reconstruct_mesh`)
    """

    vertices: np.ndarray
    faces: np.ndarray
    report: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("vertices", "faces"):
            arr = np.array(getattr(self, name))
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)


def reconstruct_mesh(
    points: Any,
    config: ReconstructConfig = ReconstructConfig(),
    targets: OptimiseTargets | None = None,
    normals: Any | None = None,
) -> MeshResult:
    """Points -> watertight outward mesh (paper section II.D).

    points  : (n, 3) float, mm, finite, n >= ``config.min_points``
    config  : :class:`ReconstructConfig`
    targets : :class:`OptimiseTargets` for Formulas 12-15; None (or no active
              term) skips the optimisation
    normals : (n, 3) float, outward normals of the points (e.g. from the
              generator or a sampled ground truth); None estimates them by PCA.
              Given normals are normalised and filtered with the points.
    Returns :class:`MeshResult`. ``report`` keys: ``n_input``, ``n_kept``,
    ``n_outliers``, ``normals`` (orientation info), ``n_poisson_input``
    (points after densification), ``poisson`` (vertex/face
    counts, components, hole filling, ``inverted``: the surface came out inside
    out and its faces were turned), ``handles`` (genus before / after,
    loops cut, the loop limit in mm; or ``"skipped"``), ``optimise`` (initial/final terms,
    iterations, converged; or ``"skipped"``), ``subdivision`` (Loop subdivisions run, share
    of edges bending more than the limit before / after, faces; or ``"skipped"``), ``smoothing`` (method, ``despike``:
    kinked faces before / after, steps, vertices moved, largest move in mm; guard:
    intersecting pairs found and vertices reverted), ``checks`` (see
    :func:`mesh_report`), ``seconds`` (per sub-stage and ``total``), and ``retry`` where the
    coverage check failed and the stage ran again at ``poisson.retry_point_weight`` and / or
    ``retry_samples_per_node`` (those settings, which result was kept, the other's failed checks
    and far share).

    Raises PointCloudError for an empty, non-finite, wrongly shaped or too
    small cloud; GeometryError when a final check fails (with
    ``config.checks.raise_on_failure``).
    """
    t_all = time.perf_counter()
    seconds: dict[str, float] = {}
    report: dict[str, Any] = {"seconds": seconds}
    if config.min_points < 26:
        raise PointCloudError(
            f"config.min_points: must be >= 26 (normals need 25 neighbours), got {config.min_points}"
        )
    pts = validate_points(points, "points", min_points=config.min_points)
    report["n_input"] = int(pts.shape[0])
    given = None
    if normals is not None:
        given = validate_normals(normals, pts)

    t = time.perf_counter()
    if config.outliers.enabled:
        keep = density_outlier_mask(pts, config.outliers.k, config.outliers.n_sigma,
                                    config.outliers.min_ratio)
        pts = pts[keep]
        given = None if given is None else given[keep]
    seconds["outliers"] = time.perf_counter() - t
    report["n_kept"] = int(pts.shape[0])
    report["n_outliers"] = report["n_input"] - report["n_kept"]
    if pts.shape[0] < config.min_points:
        raise PointCloudError(
            f"points: only {pts.shape[0]} of {report['n_input']} points survive outlier "
            f"removal, at least {config.min_points} are needed"
        )

    t = time.perf_counter()
    if given is None:
        nrm, ninfo = estimate_normals(pts, k=config.normals.k, orient_k=config.normals.orient_k,
                                      gamma=config.normals.gamma, orientation=config.normals.orientation,
                                      mst_margin=config.normals.mst_margin)
        report["normals"] = {"source": "pca", "orientation": ninfo.get("method", "mst"),
                             "components": ninfo["components"], "flipped_components": ninfo["flipped_components"]}
    else:
        nrm = given
        report["normals"] = {"source": "given"}
    seconds["normals"] = time.perf_counter() - t

    t = time.perf_counter()
    dc = config.densify
    p_in, n_in = pts, nrm
    if dc.enabled:
        p_in, n_in = densify_points(pts, nrm, dc.target_points, dc.neighbours, dc.rank,
                                    dc.radius_factor, dc.max_radius, dc.quadric, dc.max_bend)
    report["n_poisson_input"] = int(p_in.shape[0])
    seconds["densify"] = time.perf_counter() - t

    t = time.perf_counter()
    pc = config.poisson
    v, f = screened_poisson(p_in, n_in, pc.depth, pc.point_weight, pc.samples_per_node)
    prep: dict[str, Any] = {"raw_vertices": int(v.shape[0]), "raw_faces": int(f.shape[0])}
    if pc.keep_largest:
        v, f, cinfo = largest_component(v, f)
        prep.update(cinfo)
    if pc.close_holes_max > 0:
        v, f, hinfo = close_small_holes(v, f, pc.close_holes_max)
        prep.update(hinfo)
    # all normals inward (the outward test of a thin dome can pick the wrong side): Poisson's
    # level set is the same surface, only inside out. Measured on a hub cap at 2,048 points with
    # 7 % of the signs right: identical distances to the points, and the checks pass.
    prep["inverted"] = bool(signed_volume(v, f) < 0)
    if prep["inverted"]:
        f = f[:, ::-1].copy()
    seconds["poisson"] = time.perf_counter() - t
    report["poisson"] = prep

    t = time.perf_counter()
    hc = config.handles
    if hc.enabled:
        from scipy.spatial import cKDTree

        spacing = float(np.median(cKDTree(pts).query(pts, 2)[0][:, 1]))
        v, f, hinfo = remove_small_handles(v, f, hc.loop_factor * spacing, hc.rounds,
                                           max_area_lost=hc.max_area_lost)
        report["handles"] = {**hinfo, "max_loop_mm": hc.loop_factor * spacing}
    else:
        report["handles"] = "skipped"
    seconds["handles"] = time.perf_counter() - t

    t = time.perf_counter()
    sc = config.smoothing
    v_smooth = smooth_mesh(v, f, sc.iterations, sc.lamb, sc.method, sc.pass_band)
    report["smoothing"] = {"method": sc.method, "iterations": sc.iterations}
    if sc.despike_deg > 0 and sc.despike_steps > 0:
        v_smooth, dinfo = despike(v_smooth, f, sc.despike_deg, sc.despike_lamb, sc.despike_steps)
        report["smoothing"]["despike"] = dinfo
    if sc.guard and (sc.iterations > 0 or "despike" in report["smoothing"]):
        v_smooth, ginfo = untangle(v, v_smooth, f)
        report["smoothing"].update(ginfo)
    v = v_smooth
    seconds["smoothing"] = time.perf_counter() - t

    t = time.perf_counter()
    snc = config.snap
    if snc.enabled:
        v_snap, sinfo = snap_to_primitives(v, f, snc.distance, snc.angle_deg, snc.min_area, snc.normal_radius)
        if sinfo["snapped"] > 0:  # revert locally where a move made faces cross
            v_snap, ginfo = untangle(v, v_snap, f)
            sinfo["reverted_vertices"] = ginfo["reverted_vertices"]
        v = v_snap
        report["snap"] = sinfo
    else:
        report["snap"] = "skipped"
    seconds["snap"] = time.perf_counter() - t

    t = time.perf_counter()
    oc = config.optimise
    if oc.enabled and targets is not None and targets.active():
        v, oinfo = optimise_mesh(
            v, f, targets, alpha=oc.alpha, beta=oc.beta, lambda_sym=oc.lambda_sym,
            lambda_int=oc.lambda_int, step=oc.step, iterations=oc.iterations, rtol=oc.rtol,
            patience=oc.patience, refresh_every=oc.refresh_every, max_move=oc.max_move,
            max_turn_step=oc.max_turn_step, max_turn_total=oc.max_turn_total,
            check_every=oc.check_every, max_backtracks=oc.max_backtracks,
            threads=oc.threads, check=False,
        )
        report["optimise"] = {k: oinfo[k] for k in
                              ("iterations", "converged", "initial", "final", "plane",
                               "interface_faces", "damped_vertex_steps", "backtracks")}
    else:
        report["optimise"] = "skipped"
    seconds["optimise"] = time.perf_counter() - t

    t = time.perf_counter()
    dc = config.subdivision
    if dc.enabled:
        v, f, report["subdivision"] = subdivide_coarse(v, f, dc.max_sagitta, dc.max_share, dc.max_faces,
                                                       dc.max_iterations)
    else:
        report["subdivision"] = "skipped"
    seconds["subdivision"] = time.perf_counter() - t

    t = time.perf_counter()
    cc = config.checks
    rep = mesh_report(v, f, cc.self_intersection, cc.max_faces_self_intersection,
                      points=pts, fidelity_ratio=cc.fidelity_ratio,
                      fidelity_share=cc.fidelity_share, coverage_share=cc.coverage_share,
                      support_ratio=cc.support_ratio, support_share=cc.support_share)
    seconds["checks"] = time.perf_counter() - t
    report["checks"] = rep
    report["n_vertices"] = int(v.shape[0])
    report["n_faces"] = int(f.shape[0])
    seconds["total"] = time.perf_counter() - t_all
    redo = {k: x for k, x in (("point_weight", pc.retry_point_weight), ("samples_per_node", pc.retry_samples_per_node))
            if x is not None and x != getattr(pc, k)}
    if "coverage" in rep["failed"] and redo:
        # Poisson tore a thin wall (a 2,048-point hub cap: 5.8 % of the points > 6 spacings from the
        # mesh at the paper's weight 0.001, 0.6 % at 1): once more with stronger screening or a finer
        # octree (the finer octree by default, docs/reconstruct.md "Checks")
        retry = replace(config, poisson=replace(pc, **redo, retry_point_weight=None, retry_samples_per_node=None),
                        checks=replace(cc, raise_on_failure=False))
        second = reconstruct_mesh(points, retry, normals=normals, targets=targets)
        first = {"failed": list(rep["failed"]), "coverage_far_share": rep["coverage"]["far_share"],
                 "point_weight": pc.point_weight, "samples_per_node": pc.samples_per_node, "seconds": seconds["total"]}
        if not second.report["checks"]["failed"]:
            second.report["retry"] = {"first": first, **redo, "kept": "retry"}
            second.report["seconds"]["total"] += seconds["total"]
            return second
        report["retry"] = {**redo, "kept": "first",
                           "failed": list(second.report["checks"]["failed"]),
                           "coverage_far_share": second.report["checks"]["coverage"]["far_share"]}
    if cc.raise_on_failure:
        raise_if_failed(rep, "reconstructed mesh")
    return MeshResult(v, f, report)


class _CallableModule(types.ModuleType):
    """``paramcad.reconstruct`` is both this subpackage and the one-call pipeline:
    ``paramcad.reconstruct(points)`` runs :func:`paramcad.pipeline.reconstruct_part`."""

    def __call__(self, points: Any, *args: Any, **kwargs: Any) -> Any:
        from paramcad.pipeline import reconstruct_part  # lazy: pipeline imports this package

        return reconstruct_part(points, *args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
