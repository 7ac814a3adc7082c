"""``paramcad benchmark reconstruct``: points -> mesh -> B-Rep -> STEP on family parts.

Evaluation set (fixed): for every family in ``generators.FAMILIES``, parts with
seeds ``EVAL_SEED + i`` (i < ``--per-family``), built as
:func:`paramcad.parts.make_part` builds them (:func:`ground_truth_solid`); each sampled with
:func:`paramcad.sampling.sample_solid` (seed = part seed, tessellation
deflection ``GT_DEFLECTION``) at every ``--points`` size. Every (part, size)
runs in a child process with a wall-clock limit and writes its own JSON
(atomically), so a rerun skips what is done and a hung or crashed case is
recorded, not lost.

Per case: the share of estimated normals on the true side, the genus (handles)
of the Poisson mesh, of the final mesh (after small handles are cut) and of the
true part, the mesh's face count and its distances to the
true surface both ways (mesh -> truth: how far the mesh strays; truth -> mesh:
what it misses, e.g. a torn thin wall), watertight (the reconstruct stage's checks all pass; a mesh
that fails one keeps these figures and the names of the failed checks, and the case stops there), the
coverage and support shares of those checks, valid closed
solid (BRepCheck valid, one solid, closed, no free edges; "n healed": of those, the
solids invalid in memory that fit_brep returned as OCCT's STEP reader healed them), Hausdorff(B-Rep,
mesh) <= 0.05 mm, patch counts, the one-sided distance from the B-Rep to the
family's true surface (samples on the B-Rep tessellation -> exact distance to
a fine tessellation of the ground truth) beside the Chamfer sampling floor at
that size (:func:`paramcad.metrics.sampling_floor_mesh`), whether the STEP
file reads back (OCCT's reader) as one BRepCheck-valid closed solid, and at
which length uncertainty it was written, whether gmsh (a
second STEP reader with its own OCCT) imports the written STEP as a volume,
and seconds per stage. Each case leaves its record (``cases/NAME.json``) and
the stages' INFO log (``cases/NAME.log``: rounds, repairs, STEP round trips), and its
mesh (``meshes/NAME.npz``: ``vertices``, ``faces``; Poisson is not bit-repeatable, so a
B-Rep case is rerun from it with :func:`paramcad.brep.fit_brep`).
``--mesh-only`` stops after the mesh stage (its cases
are stored apart, with a ``-mesh`` suffix).
"""

from __future__ import annotations

import argparse
import logging
import math
import multiprocessing as mp
import time
import traceback
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

__all__ = ["EVAL_SEED", "GT_DEFLECTION", "register", "evaluation_set", "ground_truth_solid", "run_case", "summarise",
           "markdown", "run_benchmark", "run_with_limit", "gmsh_imports_volume"]

EVAL_SEED = 4000          # seeds of the evaluation parts: EVAL_SEED, EVAL_SEED + 1, ...
GT_DEFLECTION = 0.02      # mm, tessellation of the ground truth for distances and sampling
B_REP_DEFLECTION = 0.02   # mm, tessellation of the fitted B-Rep for the distance to the truth
TRUTH_SAMPLES = 20_000    # points on the B-Rep for the one-sided distance
TARGETS = {"watertight": 1.0, "valid_solid": 0.98, "hausdorff_ok": 0.95, "gmsh_ok": 1.0, "seconds_2048": 10.0}


def register(bsub: argparse._SubParsersAction) -> None:
    s = bsub.add_parser("reconstruct", help="points -> mesh -> B-Rep -> STEP on family parts (issue 4 table)")
    s.add_argument("--out", required=True, help="results folder (per-case JSON, STEP, results.json/.md/.png)")
    s.add_argument("--per-family", type=int, default=10, help="parts per family (fixed seeds from 4000)")
    s.add_argument("--first-part", type=int, default=0,
                   help="index of each family's first part (seed 4000 + index): run or summarise only "
                        "parts first-part .. per-family - 1, e.g. to spread the set over machines")
    s.add_argument("--points", type=int, nargs="+", default=[2048, 25000], help="cloud sizes")
    s.add_argument("--families", nargs="*", default=None, help="subset of families (default: all)")
    s.add_argument("--timeout", type=float, default=600.0, help="seconds per case before it is recorded as timed out")
    s.add_argument("--given-normals", action="store_true", help="use the sampled true normals instead of PCA")
    s.add_argument("--mesh-only", action="store_true", help="stop every case after the mesh stage")
    s.add_argument("--no-densify", action="store_true",
                   help="skip the tangent-disc densification of sparse clouds (to measure what it does)")
    s.add_argument("--meshes", metavar="DIR",
                   help="take each case's mesh from DIR/NAME.npz where there is one (the meshes/ folder of an "
                        "earlier run) instead of running the mesh stage: the B-Rep stage compared on the same "
                        "meshes (Poisson is not bit-repeatable)")
    s.add_argument("--report-only", action="store_true",
                   help="run no new case: summarise the cases already under --out (e.g. after stopping a run)")
    s.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    result = run_benchmark(args.out, args.per_family, args.points, args.families, args.timeout, args.given_normals,
                           run_new=not args.report_only, mesh_only=args.mesh_only, densify=not args.no_densify,
                           first_part=args.first_part, meshes=args.meshes)
    print(result["markdown"])
    return 0


def evaluation_set(per_family: int, families: Sequence[str] | None = None,
                   first_part: int = 0) -> list[tuple[str, int]]:
    """(family, seed) of the fixed evaluation set, part-major, families in FAMILIES order.

    Parts ``first_part .. per_family - 1`` of each family (seeds ``EVAL_SEED + i``).
    """
    from generators import FAMILIES

    if not 0 <= first_part < per_family:
        raise ValueError(f"first_part: need 0 <= first_part < per_family = {per_family}, got {first_part}")
    names = list(FAMILIES) if not families else [f for f in FAMILIES if f in set(families)]
    return [(f, EVAL_SEED + i) for i in range(first_part, per_family) for f in names]


def ground_truth_solid(family: str, seed: int) -> Any:
    """The solid of ``paramcad.parts.make_part(family, seed)`` (same sampler, same
    ``np.random.default_rng(seed)``), without its measurement and labels."""
    from generators import get_family

    fam = get_family(family)
    return fam.build(fam.sample(np.random.default_rng(seed)))


def _preload() -> None:
    """Import everything a case needs before forking, so every child runs the
    same code as the parent even while the working tree changes."""
    import build123d  # noqa: F401
    import gmsh  # noqa: F401

    import generators  # noqa: F401
    import paramcad.brep  # noqa: F401
    import paramcad.io.step  # noqa: F401
    import paramcad.metrics  # noqa: F401
    import paramcad.reconstruct  # noqa: F401
    import paramcad.sampling  # noqa: F401


def gmsh_imports_volume(step_path: str | Path) -> bool:
    """True when gmsh (its own OCCT build) imports the STEP file with at least one volume."""
    import gmsh

    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.importShapes(str(step_path))
        gmsh.model.occ.synchronize()
        return len(gmsh.model.getEntities(3)) >= 1
    except Exception:  # gmsh's Python API raises plain Exception for any reader error
        return False
    finally:
        gmsh.finalize()


def _surface_distance(v: np.ndarray, f: np.ndarray, gt_v: np.ndarray, gt_f: np.ndarray, seed: int
                      ) -> dict[str, float]:
    """One-sided distance stats, mm: TRUTH_SAMPLES points on (v, f) to the true tessellation."""
    from paramcad.metrics import distance_stats, point_to_surface
    from paramcad.sampling import sample_surface

    pts, _, _ = sample_surface(v, f, TRUTH_SAMPLES, np.random.default_rng(seed))
    return {k: float(x) for k, x in distance_stats(point_to_surface(pts, gt_v, gt_f)).items()}


def _truth_distance(brep_solid: Any, gt_v: np.ndarray, gt_f: np.ndarray, seed: int) -> dict[str, float]:
    from paramcad.sampling import tessellate

    bv, bf = tessellate(brep_solid, deflection=B_REP_DEFLECTION)
    return _surface_distance(bv, bf, gt_v, gt_f, seed)


def run_case(family: str, seed: int, n_points: int, out_dir: str | Path, given_normals: bool = False,
             partial: str | Path | None = None, mesh_only: bool = False, densify: bool = True,
             meshes: str | Path | None = None) -> dict[str, Any]:
    """One (part, size): reconstruct, fit, write STEP, check with gmsh, measure distances.

    partial : where to write the record so far after each stage (what a time limit keeps).
    mesh_only : return after the mesh stage's figures; densify : the mesh stage's densification on/off.
    meshes : folder of kept meshes (``NAME.npz``); where this case's is there, it is loaded (and
    checked closed) instead of running the mesh stage, and ``mesh_from`` names the file.
    """
    from paramcad.brep import fit_brep
    from paramcad.errors import GeometryError, PointCloudError
    from paramcad.brep.check import topology_status
    from paramcad.io.step import read_step, step_uncertainty, write_step
    from paramcad.metrics import sampling_floor_mesh
    from paramcad.reconstruct import reconstruct_mesh
    from paramcad.reconstruct.checks import raise_if_failed
    from paramcad.benchmarks.provenance import run_info
    from paramcad.sampling import sample_surface, tessellate

    rec: dict[str, Any] = {"family": family, "seed": seed, "points": n_points, "given_normals": given_normals,
                           "mesh_only": mesh_only, "densify": densify, "run": run_info(),
                           "watertight": False, "valid_solid": False, "hausdorff_ok": False, "gmsh_ok": False,
                           "stage_failed": None, "error": None, "seconds": {}}
    sec = rec["seconds"]
    t = time.perf_counter()
    solid = ground_truth_solid(family, seed)
    gt_v, gt_f = tessellate(solid, deflection=GT_DEFLECTION)
    from paramcad.reconstruct.handles import genus

    rec["true_genus"] = genus(gt_v, gt_f)
    pts, nrm, _ = sample_surface(gt_v, gt_f, n_points, np.random.default_rng(seed))
    rec["floor_chamfer"] = sampling_floor_mesh(gt_v, gt_f, n_points, trials=3, seed=seed)[0]
    sec["ground_truth"] = time.perf_counter() - t
    if not given_normals:  # share of estimated normals on the true side (the mesh stage repeats this)
        from paramcad.reconstruct import estimate_normals

        est, info = estimate_normals(pts)
        rec["normal_sign_ok"] = float(np.mean(np.einsum("ij,ij->i", est, nrm) > 0))
        rec["normal_orientation"] = info.get("method", "mst")
    t = time.perf_counter()
    kept = None if meshes is None else Path(meshes) / f"{family}-{seed:04d}-{n_points}.npz"
    rec["mesh_from"] = str(kept) if kept is not None and kept.exists() else None
    try:
        if rec["mesh_from"] is not None:
            mesh = _kept_mesh(kept)
        else:
            from paramcad.reconstruct import CheckConfig, DensifyConfig, ReconstructConfig

            # failed checks are recorded, not raised, so that a rejected mesh keeps its figures
            config = ReconstructConfig(densify=DensifyConfig(enabled=densify),
                                       checks=CheckConfig(raise_on_failure=False))
            mesh = reconstruct_mesh(pts, config, normals=nrm if given_normals else None)
    except (GeometryError, PointCloudError) as exc:
        sec["mesh"] = time.perf_counter() - t
        rec.update(stage_failed="mesh", error=str(exc)[:300])
        return rec
    sec["mesh"] = time.perf_counter() - t
    checks = mesh.report["checks"]
    rec["watertight"] = not checks["failed"]
    rec["mesh_failed_checks"] = list(checks["failed"])
    for name in ("coverage", "support"):  # shares of the points off the mesh / of the mesh off the points
        if name in checks:
            rec[f"mesh_{name}_far_share"] = float(checks[name]["far_share"])
    rec["mesh_faces"] = int(len(mesh.faces))
    rec["mesh_genus"] = (2 - int(mesh.report["checks"]["euler"])) / 2  # one component: handles
    handles = mesh.report.get("handles")
    if isinstance(handles, dict):  # the genus Poisson gave, before small handles were cut
        rec["mesh_genus_poisson"] = handles["genus_before"]
    if "retry" in mesh.report:  # the coverage check failed once: the retry's settings and which mesh was kept
        rec["mesh_retry"] = {k: x for k, x in mesh.report["retry"].items() if k != "first"}
    rec["mesh_to_truth"] = _surface_distance(mesh.vertices, mesh.faces, gt_v, gt_f, seed)
    rec["truth_to_mesh"] = _surface_distance(gt_v, gt_f, mesh.vertices, mesh.faces, seed)
    # the mesh itself: Poisson is not bit-repeatable, so a B-Rep case is rerun from this file
    from paramcad.io.atomic import atomic_path

    with atomic_path(Path(out_dir) / "meshes" / f"{family}-{seed:04d}-{n_points}{'-mesh' if mesh_only else ''}.npz") as tmp:
        np.savez_compressed(tmp, vertices=mesh.vertices, faces=mesh.faces)
    if checks["failed"]:  # the error the mesh stage raises by default
        try:
            raise_if_failed(checks, "reconstructed mesh")
        except GeometryError as exc:
            rec.update(stage_failed="mesh", error=str(exc)[:300])
        return rec
    if mesh_only:
        return rec
    if partial is not None:
        from paramcad.io.atomic import write_json_atomic

        write_json_atomic(partial, {**rec, "running": "brep"})
    t = time.perf_counter()
    try:
        brep = fit_brep(mesh.vertices, mesh.faces)
    except GeometryError as exc:
        sec["brep"] = time.perf_counter() - t
        rec.update(stage_failed="brep", error=str(exc)[:300])
        return rec
    sec["brep"] = time.perf_counter() - t
    r = brep.report
    rec.update(valid_solid=bool(r.valid and r.closed and r.n_solids == 1 and r.n_free_edges == 0),
               hausdorff=float(r.hausdorff), hausdorff_ok=bool(r.hausdorff <= r.tolerance), met=bool(r.met),
               n_patches=r.n_patches, patches_over=r.patches_over_tolerance, n_planes=r.n_planes,
               n_cylinders=r.n_cylinders, n_bspline=r.n_bspline,
               volume_error=float(r.volume_error), area_error=float(r.area_error), rounds=r.rounds,
               step_healed=bool(r.step_healed), n_facets=int(r.n_facets),
               facet_area_share=float(r.facet_area_share),
               brep_stages={k: float(getattr(r.seconds, k)) for k in ("segment", "fit", "assemble", "check")})
    t = time.perf_counter()
    step = Path(out_dir) / "step" / f"{family}-{seed:04d}-{n_points}.step"
    known = r.step_valid is True and not r.step_healed  # fit_brep's round trip was of this solid
    write_step(brep.solid, step, name=f"{family}-{seed:04d}", metadata={"family": family, "seed": seed,
                                                                         "points": n_points},
               uncertainty=r.step_uncertainty if known else None, verify=not known)
    back = read_step(step)
    rec["step_reads_back"] = back.metadata.get("seed") == seed
    valid_b, n_solids_b, _, n_free_b, closed_b = topology_status(back.shape)
    rec["step_valid"] = bool(valid_b and closed_b and n_solids_b == 1 and n_free_b == 0)
    rec["step_uncertainty"] = step_uncertainty(step)
    rec["gmsh_ok"] = gmsh_imports_volume(step)
    sec["step"] = time.perf_counter() - t
    t = time.perf_counter()
    try:
        rec["to_truth"] = _truth_distance(brep.solid, gt_v, gt_f, seed)
    except GeometryError as exc:  # e.g. a face OCCT cannot triangulate: the B-Rep figures above still stand
        rec["to_truth_error"] = str(exc)[:300]
    sec["to_truth"] = time.perf_counter() - t
    return rec


def _kept_mesh(path: Path) -> Any:
    """A mesh an earlier run kept (``meshes/NAME.npz``), checked closed and manifold as the mesh
    stage checks its own (:func:`paramcad.brep.mesh.check_closed_mesh` raises otherwise)."""
    from types import SimpleNamespace

    from paramcad.brep.mesh import check_closed_mesh
    from paramcad.errors import PointCloudError
    from paramcad.reconstruct.handles import genus

    try:
        with np.load(path) as data:
            v, f = np.asarray(data["vertices"], dtype=np.float64), np.asarray(data["faces"], dtype=np.int64)
    except (OSError, KeyError, ValueError) as exc:
        raise PointCloudError(f"{path}: not a kept mesh (vertices, faces): {exc}") from exc
    v, f = check_closed_mesh(v, f)
    euler = 2 - 2 * genus(v, f)
    return SimpleNamespace(vertices=v, faces=f, report={"checks": {"failed": [], "euler": euler}})


def _child(args: tuple, path: str) -> None:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from paramcad.io.atomic import write_json_atomic

    # the stages' INFO log (rounds, repairs, STEP round trips) beside the record: NAME.log
    handler = logging.FileHandler(str(Path(path).with_suffix(".log")), mode="w")
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(message)s"))
    logger = logging.getLogger("paramcad")
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        flags = dict(zip(("mesh_only", "densify", "meshes"), args[5:]))
        rec = run_case(*args[:5], partial=path + ".partial", **flags)
    except Exception as exc:  # recorded per case: the benchmark reports crashes, it does not hide them
        rec = {"family": args[0], "seed": args[1], "points": args[2],
               "watertight": False, "valid_solid": False, "hausdorff_ok": False, "gmsh_ok": False, "seconds": {}}
        partial = Path(path + ".partial")
        if partial.exists():  # keep the stages that finished before the crash
            import json

            rec.update(json.loads(partial.read_text()))
            rec.pop("running", None)
        rec.update(stage_failed="crash", error=f"{type(exc).__name__}: {exc}"[:300],
                   trace=traceback.format_exc()[-2000:])
    handler.close()
    write_json_atomic(path, rec)


def run_with_limit(target: Any, args: tuple, path: Path, timeout: float) -> dict[str, Any]:
    """Run ``target(args, str(path))`` in a forked child that writes its JSON record to ``path``;
    after ``timeout`` seconds kill it. Returns the record, or a ``timeout`` / ``crash`` record
    (written to ``path`` too) when the child left none."""
    import json

    from paramcad.io.atomic import write_json_atomic

    t = time.perf_counter()
    proc = mp.get_context("fork").Process(target=target, args=(args, str(path)))
    proc.start()
    proc.join(timeout)
    timed_out = proc.is_alive()
    if timed_out:
        proc.kill()
        proc.join()
    partial = Path(str(path) + ".partial")
    if not path.exists():
        rec = {"family": args[0], "seed": args[1], "points": args[2], "watertight": False, "valid_solid": False,
               "hausdorff_ok": False, "gmsh_ok": False, "seconds": {}}
        if partial.exists():  # the stages that finished before the limit
            rec.update(json.loads(partial.read_text()))
        # killed by us at the limit: "timeout"; killed by someone else (the kernel's OOM killer
        # sends SIGKILL too) or died: "crash"
        rec.update(stage_failed="timeout" if timed_out else "crash",
                   error=f"no result after {time.perf_counter() - t:.0f} s (exit code {proc.exitcode}"
                         + (", killed at the time limit)" if timed_out else
                            ", SIGKILL before the time limit: out of memory?)" if proc.exitcode == -9 else ")")
                         + (f", while running {rec.pop('running')}" if "running" in rec else ""))
        write_json_atomic(path, rec)
    partial.unlink(missing_ok=True)
    return json.loads(path.read_text())


def run_benchmark(out: str | Path, per_family: int = 10, sizes: Sequence[int] = (2048, 25000),
                  families: Sequence[str] | None = None, timeout: float = 600.0,
                  given_normals: bool = False, progress: bool = True, run_new: bool = True,
                  mesh_only: bool = False, densify: bool = True, first_part: int = 0,
                  meshes: str | Path | None = None) -> dict[str, Any]:
    """Run (or resume) the benchmark; write results.json, results.md and results.png under ``out``.

    first_part : run (and summarise) only parts ``first_part .. per_family - 1`` of each family.

    run_new=False runs no case and summarises the per-case results already there.
    mesh_only : stop every case after the mesh stage (results-mesh.* and ``-mesh`` cases).
    densify=False : the mesh stage without densification (``-nodensify`` cases and results).
    meshes : take the meshes from this folder where it has them (:func:`run_case`).
    """
    from tqdm import tqdm

    from paramcad.io.atomic import write_json_atomic, write_text_atomic

    out = Path(out)
    (out / "cases").mkdir(parents=True, exist_ok=True)
    _preload()
    tag = ("-given" if given_normals else "") + ("" if densify else "-nodensify") + ("-mesh" if mesh_only else "")
    # round-robin (part index, size, family): a run stopped early still covers every family and size
    ev = evaluation_set(per_family, families, first_part)
    n_fam = len({f for f, _ in ev})
    cases = [(f, s, n) for i in range(per_family - first_part) for n in sizes
             for f, s in ev[i * n_fam:(i + 1) * n_fam]]
    records = []
    wall = time.perf_counter()
    for fam, seed, n in tqdm(cases, desc="reconstruct benchmark", unit="case", disable=not progress):
        path = out / "cases" / f"{fam}-{seed:04d}-{n}{tag}.json"
        if path.exists():
            import json

            records.append(json.loads(path.read_text()))
            continue
        if not run_new:
            continue
        records.append(run_with_limit(_child, (fam, seed, n, str(out), given_normals, mesh_only, densify,
                                               None if meshes is None else str(meshes)), path, timeout))
    rows = summarise(records)
    text = markdown(rows)
    name = "results" + ("" if densify else "-nodensify") + ("-mesh" if mesh_only else "")
    write_json_atomic(out / f"{name}.json", {"records": records, "summary": rows, "targets": TARGETS,
                                              "per_family": per_family, "first_part": first_part,
                                              "sizes": list(sizes),
                                              "given_normals": given_normals, "mesh_only": mesh_only,
                                              "densify": densify, "meshes": None if meshes is None else str(meshes),
                                              "timeout_s": timeout, "cases_done": len(records),
                                              "cases_planned": len(cases),
                                              "wall_seconds_this_run": time.perf_counter() - wall})
    write_text_atomic(out / f"{name}.md", text)
    _plot(records, out / f"{name}.png")
    return {"summary": rows, "markdown": text, "records": records}


def _share(recs: Sequence[Mapping[str, Any]], key: str) -> float:
    return float(np.mean([bool(r.get(key)) for r in recs])) if recs else float("nan")


def _median(values: Iterable[float]) -> float:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else float("nan")


def summarise(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per (family, points) plus an ``all`` row per size: shares, medians, failures."""
    groups: dict[tuple[str, int], list[Mapping[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["family"], int(r["points"])), []).append(r)
        groups.setdefault(("all", int(r["points"])), []).append(r)
    rows = []
    for (fam, n), recs in sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][0] == "all", kv[0][0])):
        done = [r for r in recs if r.get("n_patches") is not None]
        fails: dict[str, int] = {}
        for r in recs:
            if r.get("stage_failed"):  # a mesh the checks rejected: by its first failed check
                key = r["stage_failed"] + (f" ({r['mesh_failed_checks'][0]})" if r.get("mesh_failed_checks") else "")
                fails[key] = fails.get(key, 0) + 1
        total = [sum(v for k, v in r.get("seconds", {}).items() if k in ("mesh", "brep")) for r in done]
        rows.append({
            "family": fam, "points": n, "parts": len(recs),
            "watertight": _share(recs, "watertight"), "valid_solid": _share(recs, "valid_solid"),
            "hausdorff_ok": _share(recs, "hausdorff_ok"), "gmsh_ok": _share(recs, "gmsh_ok"),
            "step_valid": _share(recs, "step_valid"),
            "step_healed": sum(bool(r.get("step_healed")) for r in recs),
            "patches_median": _median(r["n_patches"] for r in done),
            "patches_max": max((r["n_patches"] for r in done), default=float("nan")),
            "facets_median": _median(r.get("n_facets") for r in done),
            "facet_area_max": max((r.get("facet_area_share", 0.0) for r in done), default=float("nan")),
            "hausdorff_median": _median(r.get("hausdorff") for r in done),
            "to_truth_mean": _median(r["to_truth"]["mean"] for r in done if "to_truth" in r),
            "to_truth_max": _median(r["to_truth"]["max"] for r in done if "to_truth" in r),
            "floor_chamfer": _median(r.get("floor_chamfer") for r in recs),
            "normals_ok": _median(r.get("normal_sign_ok") for r in recs),
            "genus_median": _median(r.get("mesh_genus") for r in recs),
            "genus_poisson_median": _median(r.get("mesh_genus_poisson") for r in recs),
            "true_genus_median": _median(r.get("true_genus") for r in recs),
            "mesh_truth_mean": _median(r["mesh_to_truth"]["mean"] for r in recs if "mesh_to_truth" in r),
            "truth_mesh_mean": _median(r["truth_to_mesh"]["mean"] for r in recs if "truth_to_mesh" in r),
            "mesh_faces": _median(r.get("mesh_faces") for r in recs),
            "s_mesh": _median(r["seconds"].get("mesh") for r in recs),
            "s_brep": _median(r["seconds"].get("brep") for r in done),
            "s_total": _median(total),
            "failures": ", ".join(f"{k} {v}" for k, v in sorted(fails.items())) or "-",
        })
    return rows


def _f(x: Any, fmt: str) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The results table (Markdown)."""
    head = ("| family | points | parts | watertight | valid closed solid | Hausdorff ≤ 0.05 | gmsh import | "
            "STEP read back valid | "
            "patches median / max | facets median / area max | Hausdorff median mm | B-Rep→truth mean / max mm (median) | "
            "Chamfer floor mm | normal signs right (median) | genus: Poisson / mesh / true (median) | mesh faces (median) | "
            "mesh→truth / truth→mesh mean mm (median) | s mesh / B-Rep / total (median) | failed at |")
    lines = [head, "|" + "---|" * 19]
    for r in rows:
        pct = lambda k: _f(100 * r[k], ".0f") + "%"  # noqa: E731
        lines.append(
            f"| {r['family']} | {r['points']} | {r['parts']} | {pct('watertight')} | {pct('valid_solid')}"
            f"{f' ({healed} healed)' if (healed := r.get('step_healed')) else ''} | "
            f"{pct('hausdorff_ok')} | {pct('gmsh_ok')} | {pct('step_valid')} | {_f(r['patches_median'], '.0f')} / "
            f"{_f(r['patches_max'], '.0f')} | {_f(r.get('facets_median'), '.0f')} / "
            f"{_f(100 * r.get('facet_area_max', float('nan')), '.2f')}% | {_f(r['hausdorff_median'], '.3f')} | "
            f"{_f(r['to_truth_mean'], '.3f')} / {_f(r['to_truth_max'], '.3f')} | {_f(r['floor_chamfer'], '.2f')} | "
            f"{_f(r['normals_ok'], '.3f')} | {_f(r.get('genus_poisson_median'), '.1f')} / {_f(r['genus_median'], '.1f')} / "
            f"{_f(r.get('true_genus_median'), '.1f')} | {_f(r['mesh_faces'], '.0f')} | "
            f"{_f(r['mesh_truth_mean'], '.3f')} / {_f(r.get('truth_mesh_mean'), '.3f')} | "
            f"{_f(r['s_mesh'], '.1f')} / {_f(r['s_brep'], '.1f')} / {_f(r['s_total'], '.1f')} | {r['failures']} |")
    return "\n".join(lines) + "\n"


def _plot(records: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """Two panels: how far each case got (stage reached) and Hausdorff vs seconds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from paramcad.io.atomic import atomic_path

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    sizes = sorted({int(r["points"]) for r in records})
    stages = ["mesh failed", "B-Rep failed", "B-Rep fitted, > 0.05 mm", "B-Rep fitted, ≤ 0.05 mm", "timeout/crash"]
    for k, n in enumerate(sizes):
        rs = [r for r in records if int(r["points"]) == n]
        counts = [sum(r.get("stage_failed") == "mesh" for r in rs), sum(r.get("stage_failed") == "brep" for r in rs),
                  sum(r.get("n_patches") is not None and not r.get("hausdorff_ok") for r in rs),
                  sum(bool(r.get("hausdorff_ok")) for r in rs),
                  sum(r.get("stage_failed") in ("timeout", "crash") for r in rs)]
        left = 0
        for j, c in enumerate(counts):
            a.barh(k, c, left=left, color=plt.cm.tab10(j), label=stages[j] if k == 0 else None)
            left += c
        done = [r for r in rs if r.get("hausdorff") is not None]
        b.scatter([sum(r["seconds"].get(s, 0) for s in ("mesh", "brep")) for r in done],
                  [r["hausdorff"] for r in done], label=f"{n} points", s=14)
    a.set_yticks(range(len(sizes)), labels=[f"{n} pts" for n in sizes])
    a.set_xlabel("cases")
    a.legend(fontsize=7)
    a.set_title("how far each case got")
    b.axhline(0.05, color="k", linestyle="--", linewidth=0.8)
    b.set_xlabel("seconds (mesh + B-Rep)")
    b.set_ylabel("Hausdorff(B-Rep, mesh) mm")
    b.set_yscale("log")
    b.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path
