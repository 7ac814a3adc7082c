import numpy as np, trimesh
from paramcad.metrics import point_to_surface
d = np.load("/tmp/s26/radome-4000-25000.npz")
v, f, pts, nrm = d["vertices"], d["faces"], d["pts"], d["nrm"]
dist = point_to_surface(pts, v, f)
far = dist > 6 * 1.4638
print("far", far.mean(), "z of far: pct", np.percentile(pts[far, 2], [0, 10, 50, 90, 100]).round(1))
r = np.linalg.norm(pts[:, :2], axis=1)
print("r of far", np.percentile(r[far], [0, 10, 50, 90, 100]).round(1))
print("normals z of far (mean)", nrm[far, 2].mean().round(3), "outward radial share", (np.einsum("ij,ij->i", nrm[far, :2], pts[far, :2]) > 0).mean())
from scipy.spatial import cKDTree
t = cKDTree(pts)
# wall thickness estimate: distance from each point to nearest point with opposite normal
dd, ii = t.query(pts, k=30)
opp = np.einsum("ij,ikj->ik", nrm, nrm[ii]) < -0.5
th = np.where(opp, dd, np.inf).min(1)
print("opposite-skin nearest distance pct (all)", np.percentile(th[np.isfinite(th)], [5, 25, 50, 75, 95]).round(2), "finite share", np.isfinite(th).mean())
print("opposite-skin nearest (far pts)", np.percentile(th[far & np.isfinite(th)], [5, 25, 50, 75, 95]).round(2))
m = trimesh.Trimesh(v, f)
print("mesh components", len(m.split(only_watertight=False)))
from paramcad.reconstruct import estimate_normals
est, info = estimate_normals(pts)
ok = np.einsum("ij,ij->i", est, nrm) > 0
print("sign ok all", ok.mean(), "far", ok[far].mean(), "near-but-nose (z>170, not far)", ok[(pts[:,2]>170) & ~far].mean())
ang = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", est, nrm)), 0, 1)))
print("unsigned angle err deg: all median", np.median(ang).round(2), "far median", np.median(ang[far]).round(2), "far p90", np.percentile(ang[far], 90).round(1))
