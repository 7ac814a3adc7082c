import sys, time, numpy as np
from paramcad.brep import fit_brep
d = np.load(sys.argv[1])
t = time.perf_counter()
r = fit_brep(d['vertices'], d['faces'])
rep = r.report
print(sys.argv[2], 'total %.1f' % (time.perf_counter() - t), rep.seconds, 'H %.5f' % rep.hausdorff, 'patches', rep.n_patches, 'valid', rep.valid, flush=True)
