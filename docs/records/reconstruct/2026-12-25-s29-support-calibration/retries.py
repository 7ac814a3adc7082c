"""Candidate retry settings on the sheeted / torn 2,048-point meshes: checks, support share, mesh->truth."""
import sys, json, numpy as np, time
from dataclasses import replace
import trimesh
from paramcad.benchmarks.reconstruct import ground_truth_solid, GT_DEFLECTION
from paramcad.sampling import sample_surface, tessellate
from paramcad.reconstruct import reconstruct_mesh, ReconstructConfig, CheckConfig
base = ReconstructConfig(checks=CheckConfig(raise_on_failure=False))
P = base.poisson
CANDS = {
    "w1": replace(base, poisson=replace(P, point_weight=1.0)),
    "w4": replace(base, poisson=replace(P, point_weight=4.0)),
    "w0.1": replace(base, poisson=replace(P, point_weight=0.1)),
    "spn1": replace(base, poisson=replace(P, samples_per_node=1.0)),
    "nodensify": replace(base, densify=replace(base.densify, enabled=False)),
    "ok12": replace(base, normals=replace(base.normals, orient_k=12)),
}
out = open(sys.argv[1], "a")
cands = sys.argv[2].split(",")
gts = {}
for case in sys.argv[3:]:
    fam, seed = case.rsplit("-", 1); seed = int(seed)
    solid = ground_truth_solid(fam, seed)
    gt_v, gt_f = tessellate(solid, deflection=GT_DEFLECTION)
    gt = trimesh.Trimesh(gt_v, gt_f, process=False)
    pts, nrm, _ = sample_surface(gt_v, gt_f, 2048, np.random.default_rng(seed))
    for c in cands:
        t = time.time()
        try:
            m = reconstruct_mesh(pts, CANDS[c])
        except Exception as e:
            out.write(json.dumps({"case": case, "cand": c, "error": str(e)[:200]}) + "\n"); out.flush(); continue
        ms, _, _ = sample_surface(m.vertices, m.faces, 20000, np.random.default_rng(0))
        _, dt, _ = trimesh.proximity.closest_point(gt, ms)
        ch = m.report["checks"]
        rec = {"case": case, "cand": c, "failed": ch["failed"], "support": ch["support"]["far_share"],
               "coverage": ch["coverage"]["far_share"], "m2t": float(dt.mean()), "euler": ch.get("euler"),
               "faces": len(m.faces), "s": time.time() - t}
        out.write(json.dumps(rec) + "\n"); out.flush()
        print(case, c, rec["failed"], f"sup {rec['support']:.3f} cov {rec['coverage']:.3f} m2t {rec['m2t']:.2f}", flush=True)
