"""``paramcad`` command line: a thin layer over the public API."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

__all__ = ["main", "build_parser"]


def _cmd_families(args: argparse.Namespace) -> int:
    from generators import FAMILIES

    for fam in FAMILIES.values():
        print(f"{fam.name} ({fam.category}): {fam.description}")
        for pname, r in fam.ranges().items():
            unit = f" {r.unit}" if r.unit else ""
            print(f"    {pname:<24} [{r.lower:g}, {r.upper:g}]{unit}")
    return 0


def _cmd_labels(args: argparse.Namespace) -> int:
    from paramcad.spec.labels import LABELS

    for i, lab in enumerate(LABELS):
        syn = f"  (also: {', '.join(lab.synonyms)})" if lab.synonyms else ""
        print(f"{i:2d} {lab.name}: {lab.definition}{syn}")
    return 0


def _cmd_part(args: argparse.Namespace) -> int:
    from paramcad.parts import make_part, write_part_files

    part = make_part(args.family, args.seed)
    paths = write_part_files(part, args.out)
    print(json.dumps({"name": part.name, "labels": list(part.labels), "files": {k: str(v) for k, v in paths.items()},
                      "parameters": {k: v for k, v in part.measurement.as_dict().items() if isinstance(v, float)}},
                     indent=2))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from paramcad.demo import run_demo

    summary = run_demo(args.out, per_family=args.per_family)
    print(f"wrote {len(summary['parts'])} parts under {args.out}")
    ok = [r for r in summary.get("reconstructed", []) if "failed" not in r]
    if summary.get("reconstructed"):
        print(f"reconstructed {len(ok)} of {len(summary['reconstructed'])} parts to STEP (see summary.json)")
    gen = summary.get("generated")
    if gen:
        dev = ", ".join(f"{k} {v:.3g}" for k, v in gen["samples"][0]["deviation"].items() if v is not None)
        print(f"generated 1 part in {gen['seconds']:.1f} s under {args.out}/generated; |g - c|: {dev}")
    return 0


def _cmd_dataset_build(args: argparse.Namespace) -> int:
    from paramcad.dataset import BuildConfig, build_dataset

    config = BuildConfig(per_category=args.per_category, points=args.points, dense_points=args.dense_points,
                         seed=args.seed, step=args.step)
    result = build_dataset(args.out, config, workers=args.workers, backend=args.backend,
                           scheduler=args.scheduler, limit=args.limit)
    if not result.get("complete", True):
        print(f"built {result['built_now']} parts; {result['missing']} still missing (rerun to continue)")
        return 0
    print(f"dataset complete: {result['counts']['total']} parts under {args.out}")
    return 0


def _cmd_dataset_report(args: argparse.Namespace) -> int:
    from paramcad.dataset import load
    from paramcad.dataset.report import (agreement_markdown, label_frequency, markdown_table,
                                         parameter_agreement, parameter_ranges)
    from paramcad.io.atomic import write_text_atomic
    from paramcad.viz import plot_bars

    ds = load(args.data)
    out = Path(args.out)
    freq = label_frequency(ds)
    plot_bars(list(freq), list(freq.values()), out / "label_frequency.png", title="label frequency", ylabel="parts")
    sections = ["## Label frequency", markdown_table(["label", "parts", "share"],
                [(n, c, f"{100 * c / len(ds):.1f}%") for n, c in freq.items()])]
    ranges = parameter_ranges(ds)
    rows = [(cat, p, f"{lo:.4g}", f"{med:.4g}", f"{hi:.4g}", f"{100 * inside:.0f}%")
            for cat, d in ranges.items() for p, (lo, med, hi, inside) in d.items()]
    sections += ["## Measured parameters per category", markdown_table(
        ["category", "parameter", "min", "median", "max", "inside bound"], rows)]
    if not args.no_agreement:
        agree = parameter_agreement(ds, limit_per_family=args.agreement_per_family)
        sections += ["## Point-cloud (2,048 points) vs exact B-Rep measurement", agreement_markdown(agree)]
    text = "\n\n".join(sections) + "\n"
    write_text_atomic(out / "dataset_report.md", text)
    print(text)
    return 0


def _cmd_measure(args: argparse.Namespace) -> int:
    from paramcad.measure import measure_mesh, measure_points, measure_solid

    path = Path(args.file)
    suffix = path.suffix.lower()
    if suffix in (".step", ".stp"):
        from paramcad.io.step import read_step

        m = measure_solid(read_step(path).shape)
    elif suffix in (".stl", ".ply", ".obj", ".off") and not args.as_points:
        import trimesh

        mesh = trimesh.load(path, process=False, force="mesh")
        m = measure_mesh(mesh.vertices, mesh.faces)
    elif suffix == ".npz":
        import numpy as np

        with np.load(path) as data:
            m = measure_points(data["points"])
    else:
        import trimesh

        m = measure_points(trimesh.load(path, process=False).vertices)
    print(json.dumps({k: v for k, v in m.as_dict().items() if isinstance(v, float)}, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="paramcad", description="Design intent -> editable CAD (OpenCascade).")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("families", help="list the part families and their parameter ranges")
    s.set_defaults(func=_cmd_families)
    s = sub.add_parser("labels", help="list the 50-label semantic dictionary")
    s.set_defaults(func=_cmd_labels)

    s = sub.add_parser("part", help="build one family part and write STEP/STL/PNG/JSON")
    s.add_argument("family")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("-o", "--out", default="out/parts")
    s.set_defaults(func=_cmd_part)

    s = sub.add_parser("demo", help="run the demo on the shipped defaults")
    s.add_argument("--out", default="out/demo")
    s.add_argument("--per-family", type=int, default=2)
    s.set_defaults(func=_cmd_demo)

    s = sub.add_parser("measure", help="measure the six parameters of a STEP, mesh or point-cloud file")
    s.add_argument("file")
    s.add_argument("--as-points", action="store_true", help="treat a mesh file's vertices as a point cloud")
    s.set_defaults(func=_cmd_measure)

    ds = sub.add_parser("dataset", help="build or report on the open dataset")
    dsub = ds.add_subparsers(dest="dataset_command", required=True)
    s = dsub.add_parser("build", help="build (or resume) the dataset from the part families")
    s.add_argument("--out", required=True)
    s.add_argument("--per-category", type=int, default=400)
    s.add_argument("--points", type=int, default=2048)
    s.add_argument("--dense-points", type=int, default=16384)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    s.add_argument("--backend", choices=("process", "dask"), default="process")
    s.add_argument("--scheduler", default=None, help="dask scheduler address (default: a local cluster)")
    s.add_argument("--step", action="store_true", help="also write ground-truth STEP files")
    s.add_argument("--limit", type=int, default=None, help="build at most this many parts, then stop")
    s.set_defaults(func=_cmd_dataset_build)
    s = dsub.add_parser("report", help="label frequencies, parameter ranges and measurement agreement")
    s.add_argument("data")
    s.add_argument("--out", default="out/dataset_report")
    s.add_argument("--no-agreement", action="store_true")
    s.add_argument("--agreement-per-family", type=int, default=None)
    s.set_defaults(func=_cmd_dataset_report)
    for module in _COMMAND_MODULES:
        import importlib

        importlib.import_module(module).register(sub)
    return p


# Topic modules that add their own subcommands: each has ``register(subparsers)``
# and imports its heavy dependencies inside the command functions only.
_COMMAND_MODULES: tuple[str, ...] = ("paramcad.cli_benchmark", "paramcad.cli_reconstruct", "paramcad.cli_generate", "paramcad.cli_semantics")


def main(argv: Sequence[str] | None = None) -> int:
    from paramcad.errors import ParamCadError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ParamCadError as exc:
        print(f"paramcad: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
