"""Build the 12 validation parts session 22's thick_exp.py used (every 15th-ish of the 180), into /tmp/s26/val12."""
import numpy as np, json
from paramcad.dataset.build import plan_parts, build_part, BuildConfig
cfg = BuildConfig()
tasks = [t for t in plan_parts(cfg) if t.split == "val"]
tasks.sort(key=lambda t: t.id)
idx = np.unique(np.linspace(0, len(tasks) - 1, 12).round().astype(int))
for i in idx:
    print(build_part(tasks[i], cfg, "/tmp/s26/val12")["id"], flush=True)
# (second pass) the manifest, so that paramcad.dataset.load opens the folder
from paramcad.dataset.build import _manifest
from paramcad.dataset.records import read_part
import pathlib
sums = []
for i in idx:
    t = tasks[i]
    sums.append({"id": t.id, "category": t.category, "family": t.family, "split": t.split, "labels": list(read_part(f"/tmp/s26/val12/parts/{t.id}.safetensors").labels)})
pathlib.Path("/tmp/s26/val12/manifest.json").write_text(json.dumps(_manifest(cfg, sums)))
