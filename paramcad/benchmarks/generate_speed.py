"""``paramcad benchmark generate-speed``: seconds per generated shape, without a dataset.

The speed section of ``paramcad benchmark generate`` on its own, so that it can be
rerun on a quiet machine in a few minutes (the full benchmark needs the dataset's
test split and an hour). For the shipped model (or ``--checkpoint``), at each torch
thread count:

* ``paramcad.generate`` without the Formula 10 correction at 200 / 50 / 20 DDIM
  steps for 1,000 - 25,000 points (median of ``repeats``; one warm-up call first);
* with the correction at every step, 2,048 points, one run each: the request
  ``SPEED_REQUEST`` (the length given: g is the length's alone) with g's mirror
  plane searched at every step (the paper) and tracked (``TRACKED_REFRESH``, the
  ``generate`` default), and ``SIX_REQUEST`` (all six parameters given, plane
  tracked: what a full request costs).

Outputs ``OUT/speed.json`` (rows, and where and when they ran), ``OUT/speed.md``
(the table of docs/benchmarks.md) and ``OUT/speed.png``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["register", "measure_speed", "speed_markdown", "run_speed_benchmark", "SPEED_STEPS", "SPEED_POINTS",
           "TRACKED_REFRESH", "SPEED_REQUEST", "SIX_REQUEST"]

SPEED_STEPS = (200, 50, 20)
SPEED_POINTS = (1000, 2048, 5000, 10000, 25000)
TRACKED_REFRESH = 10  # plane_refresh of the tracked-plane rows
SPEED_REQUEST: dict[str, Any] = {"category": "electronics", "length": 180.0}
# all six given (inside the electronics bounds; a 180 mm housing with 2.5 mm walls)
SIX_REQUEST: dict[str, Any] = {"category": "electronics", "length": 180.0, "curvature": 0.02, "thickness": 2.5,
                               "symmetry": 0.9, "volume": 120.0, "local_thickness": 3.0}


def measure_speed(ck: Any, threads: Sequence[int] = (1, 2), repeats: int = 3,
                  steps: Sequence[int] = SPEED_STEPS, points: Sequence[int] = SPEED_POINTS,
                  corrected: bool = True) -> dict[str, Any]:
    """Seconds per shape of ``generate`` with the checkpoint ``ck`` (a loaded one, ``.path``).

    Returns ``{"rows": [...], "threads", "repeats"}``; a row has ``steps``, ``points``,
    ``correction``, ``threads``, ``seconds`` (median), and ``all`` (every repeat) or, for the
    corrected rows, ``plane_refresh`` and ``request`` ("length" or "six").
    The torch thread count is restored afterwards.
    """
    import torch
    from tqdm import tqdm

    from paramcad.generate.generator import generate

    runs = [(th, st, p) for th in threads for st in steps for p in points]
    rows: list[dict[str, Any]] = []
    before = torch.get_num_threads()
    bar = tqdm(total=len(runs) * repeats + (3 * len(threads) * len(steps) if corrected else 0),
               desc="generate speed", unit="shape")
    try:
        for th in threads:
            torch.set_num_threads(th)
            generate(SPEED_REQUEST, n=1, steps=20, correction=False, checkpoint=ck.path)  # warm-up
            for st in steps:
                for p in points:
                    ts = []
                    for _ in range(repeats):
                        t = time.perf_counter()
                        generate(SPEED_REQUEST, n=1, points=p, steps=st, correction=False, checkpoint=ck.path)
                        ts.append(time.perf_counter() - t)
                        bar.update()
                    rows.append({"steps": st, "points": p, "correction": False, "threads": th,
                                 "seconds": float(np.median(ts)), "all": ts})
                if not corrected:
                    continue
                for req, name, refresh in ((SPEED_REQUEST, "length", None), (SPEED_REQUEST, "length", TRACKED_REFRESH),
                                           (SIX_REQUEST, "six", TRACKED_REFRESH)):
                    t = time.perf_counter()
                    generate(req, n=1, points=2048, steps=st, correction=True, checkpoint=ck.path,
                             plane_refresh=refresh)
                    rows.append({"steps": st, "points": 2048, "correction": True, "threads": th,
                                 "plane_refresh": refresh, "request": name, "seconds": time.perf_counter() - t})
                    bar.update()
    finally:
        bar.close()
        torch.set_num_threads(before)
    return {"rows": rows, "threads": list(threads), "repeats": repeats}


def speed_markdown(speed: dict[str, Any]) -> list[str]:
    """The table rows (markdown lines) of a :func:`measure_speed` result; records written before
    the six-parameter row existed read as length-only requests."""
    lines = [f"Seconds per shape (median of {speed.get('repeats', 1)}; correction: one run)", "",
             "| threads | steps | correction | " + " | ".join(f"{p:,} pts" for p in SPEED_POINTS) + " |",
             "|---|---|---|" + "---|" * len(SPEED_POINTS)]
    rows = speed["rows"]
    kinds = ((False, None, "length", "off"), (True, None, "length", "every step"),
             (True, TRACKED_REFRESH, "length", f"every step, plane tracked ({TRACKED_REFRESH})"),
             (True, TRACKED_REFRESH, "six", f"every step, all six given, plane tracked ({TRACKED_REFRESH})"))
    for th in speed.get("threads", [1]):
        for st in SPEED_STEPS:
            for corr, refresh, req, label in kinds:
                match = [r for r in rows if r["steps"] == st and r["correction"] == corr
                         and r.get("plane_refresh") == refresh and r.get("request", "length") == req
                         and r.get("threads", 1) == th]
                if req == "six" and not match:
                    continue  # an older record: no such row
                cells = [next((f"{r['seconds']:.2f}" for r in match if r["points"] == p), "–") for p in SPEED_POINTS]
                lines.append(f"| {th} | {st} | {label} | " + " | ".join(cells) + " |")
    return lines


def _plot(speed: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from paramcad.io.atomic import atomic_path

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for th in speed["threads"]:
        for st, style in zip(SPEED_STEPS, ("-", "--", ":")):
            pts = [(r["points"], r["seconds"]) for r in speed["rows"]
                   if r["threads"] == th and r["steps"] == st and not r["correction"]]
            if pts:
                x, y = zip(*sorted(pts))
                ax.plot(x, y, style, marker="o", label=f"{st} steps, {th} thread{'s' if th > 1 else ''}")
    ax.axhline(3.0, color="grey", lw=0.8)
    ax.text(1000, 3.05, "target 3 s (2,048 points, 200 steps)", fontsize=8, color="grey")
    ax.set_xscale("log")
    ax.set_xlabel("points")
    ax.set_ylabel("seconds per shape (no correction)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def run_speed_benchmark(out: str | Path, checkpoint: str | None = None, threads: Sequence[int] = (1, 2),
                        repeats: int = 3, steps: Sequence[int] = SPEED_STEPS, points: Sequence[int] = SPEED_POINTS,
                        corrected: bool = True) -> dict[str, Any]:
    """Measure (:func:`measure_speed`) and write ``speed.json``, ``speed.md`` and ``speed.png`` under ``out``."""
    from paramcad.benchmarks.provenance import run_info
    from paramcad.generate.generator import load_default_model
    from paramcad.io.atomic import write_json_atomic, write_text_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    info = run_info()
    ck = load_default_model(checkpoint)
    res = {"run": info, "checkpoint": str(ck.path),
           **measure_speed(ck, threads, repeats, steps, points, corrected)}
    write_json_atomic(out / "speed.json", res)
    write_text_atomic(out / "speed.md", "\n".join(speed_markdown(res)) + "\n")
    _plot(res, out / "speed.png")
    return res


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"need a positive integer, got {text!r}")
    return v


def _cmd(args: argparse.Namespace) -> int:
    res = run_speed_benchmark(args.out, args.checkpoint, tuple(args.threads), args.repeats)
    print("\n".join(speed_markdown(res)))
    return 0


def register(bsub: argparse._SubParsersAction) -> None:
    s = bsub.add_parser("generate-speed", help="seconds per generated shape (the generate benchmark's speed "
                                               "section alone; no dataset needed)")
    s.add_argument("--out", default="out/benchmark/generate-speed")
    s.add_argument("--checkpoint", help="checkpoint folder (default: the shipped model)")
    s.add_argument("--threads", type=_positive, nargs="+", default=[1, 2], help="torch thread counts")
    s.add_argument("--repeats", type=_positive, default=3, help="runs per uncorrected cell (the median is kept)")
    s.set_defaults(func=_cmd)
