"""Measure :func:`paramcad.reconstruct.reconstruct_mesh` on the analytic clouds.

``python -m paramcad.reconstruct._bench_pipeline [--seeds 3] [--noise 0,0.1] [--outliers 0.02]``
prints one JSON line per run: watertight/checks, seconds per sub-stage, and the
exact distance from the mesh vertices to the true surface (mm), volume error.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from paramcad.errors import GeometryError
from paramcad.reconstruct import CheckConfig, ReconstructConfig, reconstruct_mesh
from paramcad.reconstruct import _analytic as A

TRUE_VOLUME = {"sphere": 4 / 3 * np.pi * 40**3, "torus": 2 * np.pi**2 * 40 * 12**2, "shell": 27072.0}
GEN = {"sphere": A.sphere, "torus": A.torus, "shell": A.box_shell}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shapes", default="sphere,torus,shell")
    ap.add_argument("--sizes", default="2048,25000")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--noise", default="0")
    ap.add_argument("--outliers", type=float, default=0.0, help="planted outliers, share of n")
    ap.add_argument("--depth", type=int, default=12)
    a = ap.parse_args()
    cfg = ReconstructConfig(checks=CheckConfig(raise_on_failure=False))
    if a.depth != 12:
        from dataclasses import replace
        cfg = replace(cfg, poisson=replace(cfg.poisson, depth=a.depth))
    for shape in a.shapes.split(","):
        for n in map(int, a.sizes.split(",")):
            for noise in map(float, a.noise.split(",")):
                for seed in range(a.seeds):
                    p, _, dist = GEN[shape](n, seed=seed)
                    rng = np.random.default_rng(100 + seed)
                    p = p + noise * rng.normal(size=p.shape)
                    m = int(round(a.outliers * n))
                    if m:
                        lo, hi = p.min(0) - 10, p.max(0) + 10
                        p = np.vstack([p, rng.uniform(lo, hi, (m, 3))])
                    row = {"shape": shape, "n": n, "noise": noise, "outliers": m, "seed": seed}
                    try:
                        res = reconstruct_mesh(p, cfg)
                    except GeometryError as exc:  # only non-check failures reach here
                        row["error"] = str(exc)
                        print(json.dumps(row), flush=True)
                        continue
                    rep = res.report
                    d = dist(res.vertices)
                    row.update({
                        "failed": rep["checks"]["failed"],
                        "V": rep["n_vertices"], "F": rep["n_faces"],
                        "removed": rep["n_outliers"],
                        "components": rep["poisson"].get("components"),
                        "holes_edges": rep["poisson"].get("boundary_edges_before"),
                        "dist_mean": round(float(d.mean()), 4), "dist_max": round(float(d.max()), 3),
                        "dV_pct": round(100 * (rep["checks"].get("volume", 0) / TRUE_VOLUME[shape] - 1), 2),
                        "seconds": {k: round(v, 2) for k, v in rep["seconds"].items()},
                    })
                    print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
