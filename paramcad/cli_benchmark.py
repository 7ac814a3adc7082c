"""``paramcad benchmark <topic>``: the commands that regenerate docs/benchmarks.md."""

from __future__ import annotations

import argparse
import importlib

__all__ = ["register", "BENCHMARK_MODULES"]

# Each module has ``register(subparsers)`` adding one ``paramcad benchmark <topic>``.
BENCHMARK_MODULES: tuple[str, ...] = ("paramcad.benchmarks.generate", "paramcad.benchmarks.generate_speed",
                                     "paramcad.benchmarks.semantics",
                                     "paramcad.benchmarks.reconstruct", "paramcad.benchmarks.reconstruct_combine")


def register(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("benchmark", help="measure speed and quality; write tables for docs/benchmarks.md")
    bsub = b.add_subparsers(dest="benchmark_command", required=True)
    for module in BENCHMARK_MODULES:
        importlib.import_module(module).register(bsub)
