"""Our RANSAC (``paramcad.primitives``) beside maintained implementations, on family parts.

``python -m paramcad.benchmarks.ransac_compare --out DIR`` scores, on the
primitive table's parts (3 per family, seeds 7000-7002, points sampled on the
exact B-Rep faces, truth from ``paramcad.semantics.primitive_eval``):

- ours: ``detect_primitives`` (planes and cylinders; and planes only);
- Open3D ``PointCloud.segment_plane`` (3-point RANSAC on positions), run
  sequentially: the largest plane, its inliers removed, again;
- pyransac3d ``Plane`` and ``Cylinder`` (3-point RANSAC), sequentially, the
  larger of the two inlier sets kept each round.

Same inlier distance (0.6 % of the diagonal), least support (1.5 % of the
points) and model cap (24) for all; Open3D and pyransac3d use no normals
(they take none). A package that is not installed is reported as skipped:
neither is a dependency of paramcad (measurement only).
"""

from __future__ import annotations

import argparse
import json
import random
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["CompareConfig", "compare", "main"]


@dataclass(frozen=True)
class CompareConfig:
    """Parts, point counts and RANSAC budgets of the comparison (lengths relative to the diagonal)."""

    parts_per_family: int = 3
    seed: int = 7000
    counts: tuple[int, ...] = (2048, 16384)
    distance: float = 0.006  # inlier distance / diagonal
    min_support: float = 0.015  # least share of the points per model
    max_models: int = 24
    iterations: int = 1000  # RANSAC iterations per model (Open3D, pyransac3d)
    pyransac_max_points: int = 16384  # pyransac3d (a Python loop) only up to this many points


def _plane_detection(normal: np.ndarray, offset: float, inliers: np.ndarray, pts: np.ndarray) -> Any:
    from paramcad.primitives import Detection, Plane

    n = np.asarray(normal, dtype=np.float64)
    s = float(np.linalg.norm(n))
    model = Plane(normal=n / s, offset=float(offset) / s)
    d = model.signed_distance(pts[inliers])
    return Detection("plane", model, np.sort(inliers), float(len(inliers)), float(np.sqrt(np.mean(d * d))))


def _open3d_planes(pts: np.ndarray, thr: float, min_support: float, cfg: CompareConfig) -> list[Any]:
    import open3d as o3d

    o3d.utility.random.seed(0)
    left = np.arange(len(pts))
    out: list[Any] = []
    while len(out) < cfg.max_models and len(left) >= max(3, min_support):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[left]))
        (a, b, c, d), inl = pc.segment_plane(distance_threshold=thr, ransac_n=3, num_iterations=cfg.iterations)
        inl = np.asarray(inl, dtype=np.intp)
        if len(inl) < min_support:
            break
        out.append(_plane_detection(np.array([a, b, c]), -d, left[inl], pts))
        left = np.delete(left, inl)
    return out


def _pyransac(pts: np.ndarray, thr: float, min_support: float, cfg: CompareConfig, cylinders: bool) -> list[Any]:
    import pyransac3d as pyrsc

    from paramcad.primitives import Cylinder, Detection

    random.seed(0)  # pyransac3d samples with the random module
    left = np.arange(len(pts))
    out: list[Any] = []
    while len(out) < cfg.max_models and len(left) >= max(3, min_support):
        q = pts[left]
        pl = pyrsc.Plane().fit(q, thresh=thr, maxIteration=cfg.iterations)
        best = ("plane", np.asarray(pl.inliers, dtype=np.intp), pl)
        if cylinders:
            cy = pyrsc.Cylinder().fit(q, thresh=thr, maxIteration=cfg.iterations)
            ci = np.asarray(cy.inliers, dtype=np.intp)
            if len(ci) > len(best[1]) and np.isfinite(cy.radius) and np.all(np.isfinite(cy.axis)):
                best = ("cylinder", ci, cy)
        kind, inl, res = best
        if len(inl) < min_support:
            break
        glob = left[inl]
        if kind == "plane":
            eq = np.asarray(res.equation, dtype=np.float64)
            out.append(_plane_detection(eq[:3], -eq[3], glob, pts))
        else:
            axis = np.asarray(res.axis, dtype=np.float64)
            model = Cylinder(point=np.asarray(res.center, dtype=np.float64), direction=axis / np.linalg.norm(axis),
                             radius=float(res.radius))
            d = model.signed_distance(pts[glob])
            out.append(Detection("cylinder", model, np.sort(glob), float(len(glob)), float(np.sqrt(np.mean(d * d)))))
        left = np.delete(left, inl)
    return out


def _by_kind(dets: list[Any], surfaces: list[Any], sid: np.ndarray, min_support: float) -> dict[str, int]:
    """Detectable true surfaces and those found, per kind (matching of ``score_detections``)."""
    counts = np.bincount(sid[sid >= 0], minlength=len(surfaces))
    found: set[int] = set()
    for d in dets:
        own = sid[d.inliers]
        own = own[own >= 0]
        if len(own) == 0:
            continue
        si = int(np.bincount(own).argmax())
        if surfaces[si].kind == d.kind and (own == si).sum() >= 0.5 * len(d.inliers):
            found.add(si)
    out: dict[str, int] = {}
    for kind in ("plane", "cylinder"):
        det = [i for i, s in enumerate(surfaces) if s.kind == kind and counts[i] >= min_support]
        out[f"true_{kind}s"] = len(det)
        out[f"found_{kind}s"] = len(found & set(det))
    return out


def _methods(cfg: CompareConfig) -> dict[str, Callable[[np.ndarray, np.ndarray, float, float, int], list[Any]] | str]:
    """name -> detector(points, normals, distance, min_support, count), or the reason it is skipped."""
    from paramcad.primitives import detect_primitives

    def ours(kinds: tuple[str, ...]) -> Callable[[np.ndarray, np.ndarray, float, float, int], list[Any]]:
        return lambda p, n, thr, ms, count: detect_primitives(p, n, kinds=kinds, distance_threshold=thr,  # type: ignore[arg-type]
                                                               min_support=ms, max_models=cfg.max_models, seed=0)

    out: dict[str, Any] = {"paramcad planes+cylinders": ours(("plane", "cylinder")),
                           "paramcad planes": ours(("plane",))}
    try:
        import open3d  # noqa: F401

        out["open3d segment_plane"] = lambda p, n, thr, ms, count: _open3d_planes(p, thr, ms, cfg)
    except ImportError as e:
        out["open3d segment_plane"] = f"skipped: {e}"
    try:
        import pyransac3d  # noqa: F401

        out["pyransac3d planes"] = lambda p, n, thr, ms, count: _pyransac(p, thr, ms, cfg, cylinders=False)
        out["pyransac3d planes+cylinders"] = lambda p, n, thr, ms, count: _pyransac(p, thr, ms, cfg, cylinders=True)
    except ImportError as e:
        out["pyransac3d planes"] = out["pyransac3d planes+cylinders"] = f"skipped: {e}"
    return out


def compare(cfg: CompareConfig = CompareConfig()) -> dict[str, Any]:
    """Per method and point count: found shares per kind, false share, errors, seconds per cloud."""
    from generators import FAMILIES
    from paramcad.parts import make_part
    from paramcad.semantics.primitive_eval import sample_faces, score_detections, truth_surfaces

    methods = _methods(cfg)
    acc: dict[tuple[str, int], dict[str, list[float]]] = {}
    for fam in FAMILIES:
        for k in range(cfg.parts_per_family):
            part = make_part(fam, cfg.seed + k)
            surfaces, faces, owner = truth_surfaces(part.solid)
            for count in cfg.counts:
                pts, nrm, sid = sample_faces(faces, owner, count, seed=k)
                diag = float(np.linalg.norm(np.ptp(pts, axis=0)))
                thr, ms = cfg.distance * diag, cfg.min_support * count
                for name, fn in methods.items():
                    if isinstance(fn, str) or (name.startswith("pyransac3d") and count > cfg.pyransac_max_points):
                        continue
                    t0 = time.perf_counter()
                    dets = fn(pts, nrm, thr, ms, count)
                    dt = time.perf_counter() - t0
                    sc = score_detections(dets, surfaces, sid, pts, ms, float(part.measurement.length))
                    a = acc.setdefault((name, count), {})
                    for key, v in {**_by_kind(dets, surfaces, sid, ms), "n_detected": sc.n_detected,
                                   "n_false": sc.n_false, "seconds": dt}.items():
                        a.setdefault(key, []).append(float(v))
                    for key in ("plane_normal_deg", "cylinder_axis_deg", "cylinder_radius_mm", "hole_radius_mm"):
                        a.setdefault(key, []).extend(getattr(sc, key))
    rows = []
    for (name, count), a in acc.items():
        def share(f: str, t: str) -> str:
            return f"{sum(a[f]) / max(sum(a[t]), 1):.3f}"

        def stat(key: str) -> str:
            v = np.asarray(a.get(key, []))
            return "–" if len(v) == 0 else f"{np.median(v):.3f} / {np.percentile(v, 90):.3f} ({len(v)})"

        rows.append([name, count, f"{share('found_planes', 'true_planes')} of {int(sum(a['true_planes']))}",
                     f"{share('found_cylinders', 'true_cylinders')} of {int(sum(a['true_cylinders']))}",
                     share("n_false", "n_detected"), stat("plane_normal_deg"),
                     stat("cylinder_radius_mm") if a.get("cylinder_radius_mm") or a.get("hole_radius_mm") else "–",
                     f"{np.mean(a['seconds']):.2f}"])
    head = ["method", "points", "planes found", "cylinders found", "false share", "plane normal ° (median / P90 (n))",
            "cylinder radius mm", "s / cloud"]
    md = "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
                   + ["| " + " | ".join(str(x) for x in r) + " |" for r in rows])
    skipped = {k: v for k, v in methods.items() if isinstance(v, str)}
    if skipped:
        md += "\n\n" + "\n".join(f"- {k}: {v}" for k, v in skipped.items())
    return {"config": asdict(cfg), "raw": {f"{n}@{c}": a for (n, c), a in acc.items()}, "skipped": skipped,
            "markdown": md}


def main(argv: list[str] | None = None) -> int:
    """CLI: write ``ransac_compare.md`` and ``.json`` under ``--out``."""
    from paramcad.io.atomic import write_text_atomic

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/benchmark/semantics")
    ap.add_argument("--parts-per-family", type=int, default=CompareConfig.parts_per_family)
    ap.add_argument("--counts", default=",".join(map(str, CompareConfig.counts)))
    ap.add_argument("--iterations", type=int, default=CompareConfig.iterations)
    ap.add_argument("--pyransac-max-points", type=int, default=CompareConfig.pyransac_max_points)
    a = ap.parse_args(argv)
    cfg = CompareConfig(parts_per_family=a.parts_per_family, counts=tuple(int(c) for c in a.counts.split(",")),
                        iterations=a.iterations, pyransac_max_points=a.pyransac_max_points)
    res = compare(cfg)
    out = Path(a.out)
    write_text_atomic(out / "ransac_compare.md", res["markdown"] + "\n")
    write_text_atomic(out / "ransac_compare.json", json.dumps({k: v for k, v in res.items() if k != "markdown"},
                                                              indent=1, default=float))
    print(res["markdown"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
