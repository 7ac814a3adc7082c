"""``paramcad reconstruct CLOUD -o part.step``: a point cloud to a STEP AP242 solid."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

__all__ = ["register", "load_cloud", "stage_progress"]

_MESH_AS_CLOUD = (".stl",)


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "reconstruct",
        help="point cloud (PLY/NPZ/XYZ, or an STL/PLY mesh's vertices) -> watertight mesh -> B-Rep -> STEP AP242",
        description="Reconstruct a closed CAD solid from a point cloud (mm) and write it as STEP AP242 "
                    "with its measured parameters as named data.",
    )
    s.add_argument("cloud", help="input: .ply (vertices), .npz (array 'points'), .xyz/.txt, or .stl (vertices)")
    s.add_argument("-o", "--out", required=True, help="output STEP file (.step)")
    s.add_argument("--stl", default=None, help="also write the reconstructed mesh as STL")
    s.add_argument("--report", default=None, help="write the JSON report (checks, fit, deviations, seconds)")
    s.add_argument("--png", default=None, help="write the deviation colour map (B-Rep to mesh, per vertex)")
    s.add_argument("--category", default=None, help="category stored in the STEP metadata")
    s.add_argument("--name", default=None, help="product name in the STEP file (default: the output's stem)")
    s.add_argument("--normals", action="store_true",
                   help="use the normals stored in the input (PLY nx/ny/nz or NPZ 'normals') instead of PCA")
    s.add_argument("--no-support-check", action="store_true",
                   help="report the support check (share of the mesh's area far from every point) but do not "
                        "fail on it: keep a mesh that may carry sheets the part lacks")
    s.add_argument("--quiet", action="store_true",
                   help="no progress bar and no stage log on stderr (the B-Rep stage alone takes minutes)")
    s.set_defaults(func=_cmd_reconstruct)


def load_cloud(path: str | Path, with_normals: bool = False):
    """Points (n, 3) mm (and normals or None) of a cloud file, or of a mesh file's vertices."""
    from paramcad.io.clouds import read_point_cloud_normals
    from paramcad.io.meshes import read_mesh

    p = Path(path)
    if p.suffix.lower() in _MESH_AS_CLOUD:
        return read_mesh(p)[0], None
    pts, nrm = read_point_cloud_normals(p)
    return pts, (nrm if with_normals else None)


class _BarLog(logging.Handler):
    """paramcad's INFO lines on stderr above the bar, with the seconds since the start."""

    def __init__(self, start: float) -> None:
        super().__init__(logging.INFO)
        self.start = start

    def emit(self, record: logging.LogRecord) -> None:
        from tqdm import tqdm

        tqdm.write(f"[{time.perf_counter() - self.start:7.1f} s] {record.getMessage()}", file=sys.stderr)


@contextlib.contextmanager
def stage_progress(stages: tuple[str, ...], quiet: bool = False) -> Iterator[Callable[[str], None]]:
    """A tqdm bar over ``stages`` on stderr and the ``paramcad`` INFO log above it; yields the
    callback that a stage calls with its name as it starts. ``quiet``: neither."""
    from tqdm import tqdm

    bar = tqdm(total=len(stages), desc="reconstruct", unit="stage", file=sys.stderr, disable=quiet)
    logger = logging.getLogger("paramcad")
    handler, level = _BarLog(time.perf_counter()), logger.level
    if not quiet:
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
    seen: list[str] = []

    def on_stage(name: str) -> None:
        if seen:
            bar.update(1)
        seen.append(name)
        bar.set_description_str(name)

    try:
        yield on_stage
        bar.update(len(stages) - bar.n)
    finally:
        bar.close()
        if not quiet:
            logger.removeHandler(handler)
            logger.setLevel(level)


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from paramcad.errors import PointCloudError
    from paramcad.io.atomic import write_json_atomic
    from paramcad.pipeline import STAGES, PipelineConfig, reconstruct_part

    points, normals = load_cloud(args.cloud, args.normals)
    if args.normals and normals is None:
        raise PointCloudError(f"{args.cloud}: --normals given but the file has no normals")
    out = Path(args.out)
    name = args.name or out.stem
    with stage_progress(STAGES + ("files",), args.quiet) as on_stage:
        config = PipelineConfig()
        if args.no_support_check:
            from dataclasses import replace

            rc = config.reconstruct
            config = replace(config, reconstruct=replace(rc, checks=replace(rc.checks, support_share=None)))
        part = reconstruct_part(points, normals, config=config, name=name, category=args.category,
                                progress=on_stage)
        on_stage("files")
        part.export_step(out)
        if args.stl:
            part.export_stl(args.stl)
        if args.report:
            write_json_atomic(args.report, part.report())
        if args.png:
            from paramcad.viz import plot_deviation

            plot_deviation(part.mesh.vertices, part.mesh.faces, part.deviation, args.png,
                           tolerance=part.fit_report.tolerance, title=f"{name}: B-Rep to mesh deviation")
    rep = part.fit_report
    s = part.seconds
    status = "met" if rep.met else "MISSED"
    print(f"{name}: {len(points)} points -> mesh {len(part.mesh.faces)} faces -> "
          f"{rep.n_patches} patches ({rep.n_planes} planes, {rep.n_cylinders} cylinders, {rep.n_bspline} B-splines"
          f"{f'; {rep.n_facets} of the planes single-triangle facets, {100 * rep.facet_area_share:.2f}% of the area' if rep.n_facets else ''}); "
          f"valid={rep.valid} closed={rep.closed}; Hausdorff {rep.hausdorff:.4f} mm (target {rep.tolerance:g}: "
          f"{status}); volume {100 * rep.volume_error:+.3f}%; seconds mesh {s['mesh']:.1f}, B-Rep {s['brep']:.1f}, "
          f"total {s['total']:.1f}")
    print(f"wrote {out}" + "".join(f", {p}" for p in (args.stl, args.report, args.png) if p))
    return 0 if rep.met else 1
