import sys, json, numpy as np, time, torch
torch.set_num_threads(1)
from scipy.spatial import cKDTree
from paramcad.generate.generator import generate
from paramcad.reconstruct import reconstruct_mesh, ReconstructConfig, CheckConfig
cfg = ReconstructConfig(checks=CheckConfig(raise_on_failure=False))
out = open(sys.argv[1], "a")
from paramcad.spec import CATEGORIES
for cat in CATEGORIES:
    g = generate({"category": cat}, n=3, points=2048, steps=50, seed=7)
    clouds = getattr(g, "clouds", None) or getattr(g, "points", None)
    for i, pts in enumerate(clouds):
        pts = np.asarray(pts, float)
        try:
            m = reconstruct_mesh(pts, cfg)
        except Exception as e:
            print(cat, i, "error", str(e)[:150], flush=True); continue
        v, f = m.vertices, m.faces
        tree = cKDTree(pts); sp = float(np.median(tree.query(pts, 2)[0][:, 1]))
        tri = v[f]; c = tri.mean(1); a = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        r = tree.query(c)[0] / sp
        shares = {str(k): float(a[r > k].sum() / a.sum()) for k in (2, 2.5, 3, 3.5, 4, 5, 6)}
        out.write(json.dumps({"case": f"gen-{cat}-{i}", "far": shares, "support": m.report["checks"]["support"]["far_share"], "failed": m.report["checks"]["failed"]}) + "\n"); out.flush()
        print(cat, i, {k: round(x, 4) for k, x in shares.items()}, m.report["checks"]["support"]["far_share"], m.report["checks"]["failed"], flush=True)
