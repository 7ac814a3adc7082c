import numpy as np, time, sys
from dataclasses import replace
from paramcad.reconstruct import reconstruct_mesh, ReconstructConfig
from paramcad.reconstruct.config import CheckConfig
d = np.load(sys.argv[1])
pts = d["pts"]
for arg in sys.argv[2:]:
    pw, spn = map(float, arg.split(","))
    t = time.time()
    base = ReconstructConfig(checks=CheckConfig(raise_on_failure=False))
    cfg = replace(base, poisson=replace(base.poisson, point_weight=pw, samples_per_node=spn))
    m = reconstruct_mesh(pts, cfg)
    r = m.report
    print(pw, spn, "s %.0f" % (time.time() - t), "faces", len(m.faces), "failed", r["checks"]["failed"], "coverage far", r["checks"]["coverage"]["far_share"],
          "fidelity far", r["checks"]["fidelity"]["far_share"], "poisson comps", r["poisson"]["components"], "genus before/after", r["handles"]["genus_before"], r["handles"]["genus_after"], flush=True)
