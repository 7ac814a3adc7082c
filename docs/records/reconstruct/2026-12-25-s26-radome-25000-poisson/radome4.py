import numpy as np, time, sys, json, logging
from paramcad.reconstruct import reconstruct_mesh, ReconstructConfig, DensifyConfig
from paramcad.reconstruct.config import CheckConfig
d = np.load("/tmp/s26/radome-4000-25000.npz")
pts = d["pts"]
for tgt in [int(a) for a in sys.argv[1:]]:
    t = time.time()
    cfg = ReconstructConfig(densify=DensifyConfig(target_points=tgt), checks=CheckConfig(raise_on_failure=False))
    m = reconstruct_mesh(pts, cfg)
    r = m.report
    print(tgt, "s %.0f" % (time.time() - t), "faces", len(m.faces), "failed", r["checks"]["failed"], "coverage far", r["checks"]["coverage"]["far_share"],
          "poisson comps", r["poisson"]["components"], "dropped", r["poisson"]["faces_dropped"], "genus before/after", r["handles"]["genus_before"], r["handles"]["genus_after"], "euler", r["checks"]["euler"], flush=True)
