import numpy as np, time, sys
from paramcad.reconstruct.poisson import screened_poisson, face_components
from paramcad.reconstruct import estimate_normals
from paramcad.metrics import point_to_surface
d = np.load("/tmp/s26/radome-4000-25000.npz")
pts, nrm = d["pts"], d["nrm"]
est, _ = estimate_normals(pts)
for arg in sys.argv[1:]:
    pw, spn = map(float, arg.split(","))
    t = time.time()
    v, f = screened_poisson(pts, est, point_weight=pw, samples_per_node=spn)
    lab = face_components(f, len(v)); cnt = np.bincount(lab); big = np.argmax(cnt)
    dist = point_to_surface(pts, v, f[lab == big])
    print(pw, spn, "s %.1f" % (time.time() - t), "faces", len(f), "components", len(cnt), "largest share %.3f" % (cnt[big] / len(f)), "far share of largest %.4f" % (dist > 6 * 1.4638).mean(), flush=True)
