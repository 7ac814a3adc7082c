"""The speed section of `paramcad benchmark generate` alone (one thread; the other core ran a B-Rep benchmark)."""
import json, sys
from paramcad.benchmarks.generate import _speed, _SPEED_POINTS, _SPEED_STEPS, TRACKED_REFRESH
from paramcad.generate.generator import load_default_model
res = _speed(load_default_model(None), threads=(1,), repeats=3)
json.dump(res, open(sys.argv[1], "w"), indent=1)
rows = res["rows"]
print("| steps | correction | " + " | ".join(f"{p:,} pts" for p in _SPEED_POINTS) + " |")
for steps in _SPEED_STEPS:
    for corr, refresh, label in ((False, None, "off"), (True, None, "every step"), (True, TRACKED_REFRESH, "every step, plane tracked")):
        cells = [next((f"{r['seconds']:.2f}" for r in rows if r["steps"] == steps and r["points"] == p and r["correction"] == corr
                       and r.get("plane_refresh") == refresh), "–") for p in _SPEED_POINTS]
        print(f"| {steps} | {label} | " + " | ".join(cells) + " |")
