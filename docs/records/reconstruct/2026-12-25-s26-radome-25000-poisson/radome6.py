import numpy as np, time, sys
from dataclasses import replace
from paramcad.reconstruct import reconstruct_mesh, ReconstructConfig
from paramcad.reconstruct.config import CheckConfig
d = np.load(sys.argv[1])
pts = d["pts"]
for pw in [float(a) for a in sys.argv[2:]]:
    t = time.time()
    base = ReconstructConfig(checks=CheckConfig(raise_on_failure=False))
    cfg = replace(base, poisson=replace(base.poisson, point_weight=pw))
    m = reconstruct_mesh(pts, cfg)
    r = m.report
    print(pw, "s %.0f" % (time.time() - t), "faces", len(m.faces), "failed", r["checks"]["failed"], "coverage far", r["checks"]["coverage"]["far_share"],
          "poisson comps", r["poisson"]["components"], "dropped", r["poisson"]["faces_dropped"], "genus before/after", r["handles"]["genus_before"], r["handles"]["genus_after"], flush=True)
