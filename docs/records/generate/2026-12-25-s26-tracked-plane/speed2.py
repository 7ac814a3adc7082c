"""Seconds of one corrected generate (2,048 points, 200 DDIM steps, one thread): mirror plane searched every
step (plane_refresh None) against tracked (10), alternating, twice each; then uncorrected once."""
import time, json, sys, torch
torch.set_num_threads(1)
from paramcad.generate.generator import generate
req = {"category": "electronics", "length": 180.0}
generate(req, n=1, steps=20, correction=False)
out = {"none": [], "10": [], "off": []}
for _ in range(2):
    for pr in (None, 10):
        t = time.perf_counter(); generate(req, n=1, points=2048, steps=200, plane_refresh=pr)
        out["none" if pr is None else "10"].append(time.perf_counter() - t); print(pr, out, flush=True)
t = time.perf_counter(); generate(req, n=1, points=2048, steps=200, correction=False); out["off"].append(time.perf_counter() - t)
print(out); json.dump(out, open(sys.argv[1], "w"))
