import numpy as np, time, sys
from paramcad.reconstruct import reconstruct_mesh, ReconstructConfig
from paramcad.reconstruct.config import CheckConfig
d = np.load(sys.argv[1])
t = time.time()
m = reconstruct_mesh(d["pts"], ReconstructConfig(checks=CheckConfig(raise_on_failure=False)), normals=d["nrm"])
r = m.report
print("true normals s %.0f" % (time.time() - t), "faces", len(m.faces), "failed", r["checks"]["failed"], "coverage far", r["checks"]["coverage"]["far_share"],
      "poisson comps", r["poisson"]["components"], "genus before/after", r["handles"]["genus_before"], r["handles"]["genus_after"], flush=True)
