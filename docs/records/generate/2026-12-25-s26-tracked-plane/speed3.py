"""Seconds of one corrected generate (2,048 points, 200 DDIM steps, one thread) by what the request gives:
g computes only the given terms (sample's default g)."""
import time, json, sys, torch
torch.set_num_threads(1)
from paramcad.generate.generator import generate
reqs = {"length": {"category": "electronics", "length": 180.0},
        "length+thickness": {"category": "electronics", "length": 180.0, "thickness": 2.5},
        "all six": {"category": "electronics", "length": 180.0, "curvature": 0.02, "thickness": 2.5, "symmetry": 0.9,
                    "volume": 60.0, "local_thickness": 2.0}}
generate(reqs["length"], n=1, steps=20, correction=False)
out = {}
for name, req in reqs.items():
    for pr in (10, None):
        t = time.perf_counter(); g = generate(req, n=1, points=2048, steps=200, plane_refresh=pr)
        out[f"{name}, plane_refresh {pr}"] = time.perf_counter() - t
        print(name, pr, round(out[f"{name}, plane_refresh {pr}"], 2), flush=True)
t = time.perf_counter(); generate(reqs["length"], n=1, points=2048, steps=200, correction=False); out["uncorrected"] = time.perf_counter() - t
print(out); json.dump(out, open(sys.argv[1], "w"), indent=1)
