import numpy as np, time, logging, sys, json
from dataclasses import replace
logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
from paramcad.benchmarks.reconstruct import ground_truth_solid, GT_DEFLECTION
from paramcad.sampling import sample_surface, tessellate
from paramcad.reconstruct import reconstruct_mesh, ReconstructConfig
from paramcad.reconstruct.config import CheckConfig
fam, seed, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
solid = ground_truth_solid(fam, seed)
gt_v, gt_f = tessellate(solid, deflection=GT_DEFLECTION)
pts, nrm, _ = sample_surface(gt_v, gt_f, n, np.random.default_rng(seed))
print("bbox", pts.min(0), pts.max(0))
cfg = ReconstructConfig(checks=CheckConfig(raise_on_failure=False))
t = time.time()
mesh = reconstruct_mesh(pts, cfg)
print("s", time.time() - t)
rep = mesh.report
print(json.dumps({k: v for k, v in rep.items() if k not in ("checks",)}, default=str)[:3000])
print(json.dumps(rep["checks"], default=str)[:2000])
np.savez("/tmp/s26/%s-%d-%d.npz" % (fam, seed, n), vertices=mesh.vertices, faces=mesh.faces, pts=pts, nrm=nrm)
