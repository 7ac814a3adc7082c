"""Per-term weights of L_cons (Formula 8) on the validation split: can the correction move thickness?"""
import sys, json, time, numpy as np, torch
torch.set_num_threads(1)
import paramcad.generate.sampling as S
from paramcad.benchmarks.generate import _sample, _measure
from paramcad.generate.generator import load_default_model
from paramcad.generate.train import load_train_data
from paramcad.spec.params import normalisation_vector

orig = S.consistency_loss
W = None
def weighted(points_mm, cond, measure_fn):
    g = measure_fn(points_mm)
    s = torch.as_tensor(normalisation_vector(), dtype=g.dtype)
    diff = g * s - cond.params.to(g.dtype)
    keep = cond.param_mask & torch.isfinite(diff)
    diff = torch.where(keep, diff, torch.zeros_like(diff)) * torch.as_tensor(W, dtype=g.dtype)
    return (diff ** 2).sum(-1)

val = load_train_data("/root/paramcad-data/dataset", "val")
idx = torch.as_tensor(np.unique(np.linspace(0, len(val) - 1, 12).round().astype(int)))
cond = val.condition(idx); truth = val.params[idx].numpy()
ck = load_default_model(None)
variants = [(v.split(':')[0], float(v.split(':')[1]), [float(a) for a in v.split(':')[2].split(',')]) for v in sys.argv[2:]]
out = {}
for name, eta, w in variants:
    t = time.time()
    if w == [1.0] * 6:
        S.consistency_loss = orig
    else:
        W = w; S.consistency_loss = weighted
    x = _sample(ck, cond, 200, 0, correction=eta > 0, eta_correction=max(eta, 1e-12))
    g = _measure(x)
    dev = np.abs(g - truth)
    out[name] = {"eta": eta, "w": w, "mean_abs": dev.mean(0).tolist(), "signed_thick": float((g[:, 2] - truth[:, 2]).mean()),
                 "s": time.time() - t}
    print(name, np.round(dev.mean(0), 4), "signed thick %.2f" % out[name]["signed_thick"], "%.0f s" % out[name]["s"], flush=True)
    json.dump(out, open(sys.argv[1], "w"), indent=1)
