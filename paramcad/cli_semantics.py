"""``paramcad parse``, ``paramcad classify`` and ``paramcad eval semantics``."""

from __future__ import annotations

import argparse
import json

__all__ = ["register"]


def _cmd_parse(args: argparse.Namespace) -> int:
    from paramcad.spec.design import DesignSpec

    spec = DesignSpec.parse(args.text, mapping=not args.no_mapping)
    out = spec.as_dict()
    parsed = spec.parsed.as_dict()
    out.update({k: parsed[k] for k in ("excluded", "explicit", "mapped", "unplaced", "nouns", "notes", "matches")})
    print(json.dumps(out, indent=2))
    return 0


def _read_cloud(path: str):
    import numpy as np

    from paramcad.io import read_point_cloud

    return np.asarray(read_point_cloud(path), dtype=np.float64)


def _cmd_classify(args: argparse.Namespace) -> int:
    from paramcad.semantics.classifier import classify_points
    from paramcad.spec.labels import LABEL_NAMES

    probs = classify_points(_read_cloud(args.file), weights=args.weights)
    on = [(n, float(p)) for n, p in zip(LABEL_NAMES, probs) if p >= args.threshold]
    if args.all:
        print(json.dumps({n: round(float(p), 4) for n, p in zip(LABEL_NAMES, probs)}, indent=2))
    else:
        print(json.dumps({"labels": [n for n, _ in on], "probabilities": {n: round(p, 4) for n, p in on}}, indent=2))
    return 0


def add_eval_arguments(s: argparse.ArgumentParser) -> None:
    """Arguments shared by ``paramcad eval semantics`` and ``paramcad benchmark semantics``."""
    s.add_argument("--data", default="data/dataset", help="built dataset directory")
    s.add_argument("--out", default="out/benchmark/semantics")
    s.add_argument("--split", default="test")
    s.add_argument("--primitive-parts", type=int, default=3, help="parts per family for the primitive table")
    s.add_argument("--no-primitives", action="store_true")
    s.add_argument("--features-cache", default=None, help="cache of structured vectors (.npz; default: under --out)")


def _cmd_eval(args: argparse.Namespace) -> int:
    from paramcad.benchmarks.semantics import run_semantics_benchmark

    result = run_semantics_benchmark(args.data, args.out, split=args.split,
                                     primitive_parts=0 if args.no_primitives else args.primitive_parts,
                                     features_cache=args.features_cache)
    print(result["markdown"])
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("parse", help="parse a design sentence into a DesignSpec (JSON)")
    s.add_argument("text")
    s.add_argument("--no-mapping", action="store_true", help="explicit numbers only, no mapped parameters")
    s.set_defaults(func=_cmd_parse)

    s = sub.add_parser("classify", help="semantic labels of a point cloud (PLY/NPZ/XYZ)")
    s.add_argument("file")
    s.add_argument("--threshold", type=float, default=0.5)
    s.add_argument("--all", action="store_true", help="print all 50 probabilities")
    s.add_argument("--weights", default=None, help="classifier weights directory (default: shipped)")
    s.set_defaults(func=_cmd_classify)

    e = sub.add_parser("eval", help="evaluate a stage on the test split")
    esub = e.add_subparsers(dest="eval_command", required=True)
    s = esub.add_parser("semantics", help="classifier, mapping and primitive detection (docs/benchmarks.md)")
    add_eval_arguments(s)
    s.set_defaults(func=_cmd_eval)
