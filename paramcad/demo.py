"""``make demo``: the main job on the shipped defaults.

1. Build ``per_family`` parts of every family and write their STEP AP242 /
   STL / PNG previews and measured parameters under ``out/parts``.
2. Reconstruct the first part of every family from a cloud sampled on it
   (points -> watertight mesh -> B-Rep -> STEP AP242), written beside the
   family STEP as ``<name>.reconstructed.step`` with a deviation colour map
   ``<name>.deviation.png``. Each reconstruction runs in a child process with
   a time limit (``reconstruct_timeout``) so the demo stays within minutes;
   a part that fails or runs out of time is reported in ``summary.json``
   with the stage and the reason, not hidden.
3. Generate a part with the shipped diffusion model from a request
   (an electronics housing, 180 mm long, 2.5 mm walls, "symmetrical
   structure" and "streamlined"; 200 DDIM steps with the Formula 10
   correction) and write its cloud (PLY, NPZ), a PNG preview and the JSON of
   requested and measured parameters under ``out/generated``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["run_demo", "reconstruct_demo_part", "generate_demo_part", "DEMO_REQUEST"]

DEMO_REQUEST: dict[str, Any] = {"category": "electronics", "length": 180.0, "thickness": 2.5,
                                "labels": ["symmetrical structure", "streamlined"]}


def generate_demo_part(out_dir: str | Path, request: dict[str, Any] | None = None, steps: int = 200,
                       seed: int = 0) -> dict[str, Any]:
    """Generate one cloud for ``request`` (default ``DEMO_REQUEST``) and write PLY/NPZ/PNG/JSON; returns the JSON."""
    from paramcad.generate.generator import generate
    from paramcad.io import write_point_cloud
    from paramcad.io.atomic import write_json_atomic
    from paramcad.viz import plot_points

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    g = generate(dict(request or DEMO_REQUEST), n=1, points=2048, steps=steps, seed=seed)
    summary = g.as_dict()
    cloud = g.points[0]
    files = {"ply": str(write_point_cloud(out / "generated_000.ply", cloud)),
             "npz": str(write_point_cloud(out / "generated_000.npz", cloud)),
             "png": str(plot_points(cloud, out / "generated_000.png", title="generated: electronics housing, "
                                    "180 mm, 2.5 mm walls"))}
    summary["samples"][0]["files"] = files
    write_json_atomic(out / "generated.json", summary)
    return summary


def reconstruct_demo_part(part: Any, out_dir: str | Path, points: int = 2048, seed: int = 0) -> dict[str, Any]:
    """Sample ``points`` on a family part, reconstruct it, write its STEP and deviation PNG.

    Returns a JSON-able record: files, fit figures, seconds, or the stage that failed.
    """
    from paramcad.errors import GeometryError, PointCloudError
    from paramcad.pipeline import PipelineConfig, reconstruct_part
    from paramcad.sampling import sample_solid
    from paramcad.viz import plot_deviation

    out = Path(out_dir)
    pts, _ = sample_solid(part.solid, points, seed=seed)
    rec: dict[str, Any] = {"name": part.name, "points": points}
    try:
        rp = reconstruct_part(pts, config=PipelineConfig(measure_parameters=False), name=part.name,
                              category=part.category, labels=part.labels)
    except (GeometryError, PointCloudError) as exc:
        return {**rec, "failed": str(exc)[:300]}
    rep = rp.fit_report
    step = rp.export_step(out / f"{part.name}.reconstructed.step",
                          metadata={"family": part.family, "points": points})
    png = plot_deviation(rp.mesh.vertices, rp.mesh.faces, rp.deviation, out / f"{part.name}.deviation.png",
                         tolerance=rep.tolerance, title=f"{part.name} from {points} points")
    return {**rec, "step": str(step), "png": str(png), "patches": rep.n_patches, "valid": bool(rep.valid),
            "closed": bool(rep.closed), "hausdorff_mm": float(rep.hausdorff), "met": bool(rep.met),
            "seconds": {k: round(float(v), 2) for k, v in rp.seconds.items()}}


def _child(args: tuple, path: str) -> None:
    from paramcad.io.atomic import write_json_atomic

    part, out_dir, points = args[3], args[4], args[2]
    write_json_atomic(path, reconstruct_demo_part(part, out_dir, points))


def run_demo(out: str | Path, per_family: int = 2, progress: bool = True, reconstruct: bool = True,
             points: int = 2048, reconstruct_timeout: float = 150.0, generate: bool = True) -> dict[str, Any]:
    """Write ``per_family`` parts of every family to ``out/parts`` and reconstruct the
    first of each from ``points`` sampled points; returns the summary (also in summary.json)."""
    import tempfile

    from tqdm import tqdm

    from generators import FAMILIES
    from paramcad.io.atomic import write_json_atomic
    from paramcad.parts import make_part, write_part_files

    out = Path(out)
    jobs = [(name, seed) for name in FAMILIES for seed in range(per_family)]
    summary: dict[str, Any] = {"parts": [], "reconstructed": []}
    first: list[Any] = []
    for name, seed in tqdm(jobs, desc="demo parts", unit="part", disable=not progress):
        part = make_part(name, seed)
        paths = write_part_files(part, out / "parts")
        if seed == 0:
            first.append(part)
        summary["parts"].append({
            "name": part.name, "category": part.category, "labels": list(part.labels),
            "parameters": {k: round(float(v), 4) for k, v in part.measurement.as_dict().items()
                           if isinstance(v, float)},
            "files": {k: str(p) for k, p in paths.items()},
        })
    if reconstruct:
        from paramcad.benchmarks.reconstruct import run_with_limit

        with tempfile.TemporaryDirectory() as tmp:
            for part in tqdm(first, desc="demo reconstruction", unit="part", disable=not progress):
                rec = run_with_limit(_child, (part.family, 0, points, part, out / "parts"),
                                     Path(tmp) / f"{part.name}.json", reconstruct_timeout)
                if rec.get("stage_failed") == "timeout":
                    rec = {"name": part.name, "points": points,
                           "failed": f"time limit of {reconstruct_timeout:g} s reached"}
                summary["reconstructed"].append(rec)
    if generate:
        summary["generated"] = generate_demo_part(out / "generated")
    write_json_atomic(out / "summary.json", summary)
    return summary
