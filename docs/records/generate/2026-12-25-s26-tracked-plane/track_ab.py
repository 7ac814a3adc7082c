"""Tracked mirror plane (plane_refresh) against the full search at every step: 12 validation parts,
v5, 200 DDIM steps, generate's sampler otherwise (paper's eta_c = 1e-3), seed 0, one thread."""
import sys, json, time, numpy as np, torch
torch.set_num_threads(1)
from paramcad.generate.generator import load_default_model, sampling_scheduler, CLIP_X0, CONDITION_T_MAX, LENGTH_BOX_MARGIN
from paramcad.generate.sampling import sample
from paramcad.generate.train import load_train_data
from paramcad.measure.cloud import measure_cloud
val = load_train_data(sys.argv[1], "val")
print(val.ids, flush=True)
cond = val.condition(torch.arange(len(val.ids))); truth = val.params.numpy()
ck = load_default_model(None)
out = {}
for v in sys.argv[3:]:
    name, refresh, eta = v.split(":")
    refresh = None if refresh == "none" else int(refresh)
    t = time.time(); xs = []
    for i in range(0, len(val.ids), 6):
        s = sample(ck.model, sampling_scheduler(ck), cond[slice(i, i + 6)], n_points=2048, steps=200,
                   eta_correction=float(eta), measure_fn=measure_cloud, generator=torch.Generator().manual_seed(i),
                   clip_x0=CLIP_X0, condition_t_max=CONDITION_T_MAX, length_box=LENGTH_BOX_MARGIN, plane_refresh=refresh)
        xs.append(s.points_mm.double())
    x = torch.cat(xs)
    sec = (time.time() - t) / len(val.ids)
    with torch.no_grad():
        g = measure_cloud(x).numpy()
    dev = np.abs(g - truth)
    out[name] = {"plane_refresh": refresh, "eta_correction": float(eta), "mean_abs": dev.mean(0).tolist(),
                 "per_part": dev.tolist(), "seconds_per_cloud": sec}
    print(name, np.round(dev.mean(0), 4), "%.1f s a cloud" % sec, flush=True)
    json.dump(out, open(sys.argv[2], "w"), indent=1)
