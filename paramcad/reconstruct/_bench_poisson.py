"""Benchmark: screened Poisson from open3d vs adobe-lagrange (``docs/reconstruct.md``).

Run single-threaded, e.g. ``taskset -c 0 python -m paramcad.reconstruct._bench_poisson``.
open3d is not a project dependency: for the comparison it was installed into a scratch
directory (``pip install --no-deps --target /tmp/o3d open3d-cpu``, then
``pip install --target /tmp/o3d plotly dash``, plus
``apt-get install libusb-1.0-0``) and put on ``PYTHONPATH``; ``--libs lagrange`` needs
nothing extra.
Inputs are the analytic clouds of :mod:`paramcad.reconstruct._analytic` with their
TRUE normals, so the comparison isolates the Poisson solver. Per run it prints
seconds, vertex/face counts, watertight (trimesh ``process=False`` and manifold3d),
number of components, and exact distances to the true surface (mm):
reconstruction -> truth over the vertices of the largest component, and
truth -> reconstruction (coverage: a missing wall shows here) from 10,000 fresh
samples of the truth to the largest component (point-to-triangle).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from paramcad.reconstruct import _analytic as A


def run_open3d(p: np.ndarray, n: np.ndarray, depth: int, weight: float):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pc.normals = o3d.utility.Vector3dVector(n)
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pc, depth=depth, n_threads=1, point_weight=weight
    )
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def run_lagrange(p: np.ndarray, n: np.ndarray, depth: int, weight: float):
    import lagrange

    m = lagrange.poisson.mesh_from_oriented_points(
        np.ascontiguousarray(p, float), np.ascontiguousarray(n, float),
        octree_depth=depth, interpolation_weight=weight,
    )
    return np.asarray(m.vertices).copy(), np.asarray(m.facets).copy()


def evaluate(v: np.ndarray, f: np.ndarray, truth, shape: str) -> dict:
    import manifold3d
    import trimesh

    tm = trimesh.Trimesh(v, f, process=False)
    comps = trimesh.graph.connected_components(tm.face_adjacency, nodes=np.arange(len(f)))
    big = max(comps, key=len)
    part = trimesh.Trimesh(v, f[big], process=False)
    part.remove_unreferenced_vertices()
    try:
        man = manifold3d.Manifold(manifold3d.Mesh(
            part.vertices.astype(np.float32), part.faces.astype(np.uint32)))
        man_ok = man.status() == manifold3d.Error.NoError and not man.is_empty()
    except (RuntimeError, ValueError, TypeError, getattr(manifold3d, "ManifoldError", RuntimeError)):  # rejected outright
        man_ok = False
    d_rt = truth(part.vertices)
    gen = {"sphere": A.sphere, "torus": A.torus, "shell": A.box_shell}[shape]
    probe = gen(10_000, seed=7)[0]
    d_tr = np.asarray(trimesh.proximity.closest_point(part, probe)[1])
    return {
        "V": int(len(part.vertices)), "F": int(len(part.faces)),
        "components": len(comps),
        "watertight_trimesh": bool(part.is_watertight),
        "manifold3d": bool(man_ok),
        "volume": float(part.volume),
        "rec_to_true_mean": float(d_rt.mean()), "rec_to_true_max": float(d_rt.max()),
        "true_to_rec_mean": float(d_tr.mean()), "true_to_rec_max": float(d_tr.max()),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--libs", default="lagrange,open3d")
    ap.add_argument("--shapes", default="sphere,torus,shell")
    ap.add_argument("--sizes", default="2048,25000")
    ap.add_argument("--depths", default="8,10,12")
    ap.add_argument("--weight", type=float, default=0.001)
    ap.add_argument("--out", default="")
    a = ap.parse_args()
    runners = {"lagrange": run_lagrange, "open3d": run_open3d}
    rows = []
    for shape in a.shapes.split(","):
        gen = {"sphere": A.sphere, "torus": A.torus, "shell": A.box_shell}[shape]
        for size in map(int, a.sizes.split(",")):
            p, n, truth = gen(size, seed=0)
            for depth in map(int, a.depths.split(",")):
                for lib in a.libs.split(","):
                    t = time.perf_counter()
                    v, f = runners[lib](p, n, depth, a.weight)
                    sec = time.perf_counter() - t
                    row = {"lib": lib, "shape": shape, "n": size, "depth": depth,
                           "seconds": round(sec, 3), **evaluate(v, f, truth, shape)}
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
