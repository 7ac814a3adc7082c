"""Far-area share of default reconstructions: out JSON lines per case."""
import sys, json, numpy as np, time
from scipy.spatial import cKDTree
import trimesh
from paramcad.benchmarks.reconstruct import ground_truth_solid, GT_DEFLECTION
from paramcad.sampling import sample_surface, tessellate
from paramcad.reconstruct import reconstruct_mesh, ReconstructConfig, CheckConfig
from paramcad.reconstruct.outliers import density_outlier_mask
cfg = ReconstructConfig(checks=CheckConfig(raise_on_failure=False))
out = open(sys.argv[1], "a")
npts = int(sys.argv[2])
for case in sys.argv[3:]:
    fam, seed = case.rsplit("-", 1); seed = int(seed)
    t = time.time()
    solid = ground_truth_solid(fam, seed)
    gt_v, gt_f = tessellate(solid, deflection=GT_DEFLECTION)
    pts, nrm, _ = sample_surface(gt_v, gt_f, npts, np.random.default_rng(seed))
    try:
        m = reconstruct_mesh(pts, cfg)
    except Exception as e:
        out.write(json.dumps({"case": case, "points": npts, "error": str(e)[:200]}) + "\n"); out.flush(); continue
    v, f = m.vertices, m.faces
    keep = density_outlier_mask(pts, 16, 2.0, 0.0) if False else np.ones(len(pts), bool)
    tree = cKDTree(pts); sp = float(np.median(tree.query(pts, 2)[0][:, 1]))
    tri = v[f]; c = tri.mean(1); a = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    r = tree.query(c)[0] / sp
    shares = {str(k): float(a[r > k].sum() / a.sum()) for k in (2, 2.5, 3, 3.5, 4, 5, 6)}
    gt = trimesh.Trimesh(gt_v, gt_f, process=False)
    ms, _, _ = sample_surface(v, f, 20000, np.random.default_rng(0))
    _, dt, _ = trimesh.proximity.closest_point(gt, ms)
    rec = {"case": case, "points": npts, "spacing": sp, "far": shares, "m2t_mean": float(dt.mean()),
           "m2t_p90": float(np.percentile(dt, 90)), "failed": m.report["checks"]["failed"], "faces": int(len(f)),
           "seconds": time.time() - t}
    out.write(json.dumps(rec) + "\n"); out.flush()
    print(case, npts, f"far3 {shares['3']:.4f} far4 {shares['4']:.4f} m2t {dt.mean():.2f}", flush=True)
