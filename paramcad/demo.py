"""``make demo``: the main job on the shipped defaults.

For now (foundation stage): build a few parts of every family and write their
STEP AP242 / STL / PNG previews and measured parameters under ``out``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["run_demo"]


def run_demo(out: str | Path, per_family: int = 2, progress: bool = True) -> dict[str, Any]:
    """Write ``per_family`` parts of every family to ``out/parts``; returns a summary."""
    from tqdm import tqdm

    from generators import FAMILIES
    from paramcad.io.atomic import write_json_atomic
    from paramcad.parts import make_part, write_part_files

    out = Path(out)
    jobs = [(name, seed) for name in FAMILIES for seed in range(per_family)]
    summary: dict[str, Any] = {"parts": []}
    for name, seed in tqdm(jobs, desc="demo parts", unit="part", disable=not progress):
        part = make_part(name, seed)
        paths = write_part_files(part, out / "parts")
        summary["parts"].append({
            "name": part.name, "category": part.category, "labels": list(part.labels),
            "parameters": {k: round(float(v), 4) for k, v in part.measurement.as_dict().items()
                           if isinstance(v, float)},
            "files": {k: str(p) for k, p in paths.items()},
        })
    write_json_atomic(out / "summary.json", summary)
    return summary
