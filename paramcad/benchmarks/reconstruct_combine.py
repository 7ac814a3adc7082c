"""``paramcad benchmark reconstruct-combine``: one table over the record folders of several runs.

The reconstruct benchmark is run in pieces (a few families or seeds at a time, one size, a
rerun of the parts that missed after a change), each into its own folder. This command reads
the plain cases (``cases/FAMILY-SEED-POINTS.json``; not the ``-given`` or ``-nodensify``
variants) of the folders in the order given, the **later folder winning** for the same
(family, seed, points), and writes the summary table of :func:`reconstruct.summarise` over the
combined set, the list of parts that miss a target and which folder each case came from.
No case is run.

A mesh-stage case (``--mesh-only``, ``-mesh`` suffix) counts only where the mesh stage rejected
its mesh (``stage_failed == "mesh"``): a full run would have stopped at the same place, so
it wins over an earlier folder's full record of the part (e.g. one whose B-Rep was fitted to a
mesh that a check added since rejects). A passing mesh-stage case has no B-Rep figures and wins
nothing; in one folder a full record wins over a mesh-stage one.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

from paramcad.errors import FileFormatError

__all__ = ["run_folders", "combine_records", "misses", "misses_markdown", "combine_report", "register"]

CASE_NAME = re.compile(r"^(?P<family>[a-z_]+)-(?P<seed>\d{4})-(?P<points>\d+)(?P<mesh>-mesh)?\.json$")


def run_folders(folders: Sequence[str | Path]) -> tuple[list[Path], list[Path]]:
    """``folders`` split into benchmark runs (with ``cases/``) and the rest (skipped, so that a glob
    over a records folder may include notes and combined tables). FileNotFoundError when none is a run."""
    runs = [Path(f) for f in folders if (Path(f) / "cases").is_dir()]
    if not runs:
        raise FileNotFoundError(f"no cases/ folder under {', '.join(str(f) for f in folders)} "
                                "(not reconstruct benchmark runs)")
    return runs, [Path(f) for f in folders if Path(f) not in runs]


def combine_records(folders: Sequence[str | Path]) -> list[dict[str, Any]]:
    """Records of the plain cases under ``folders`` (results folders with ``cases/``; others are
    skipped, see :func:`run_folders`), one per (family, seed, points): the one of the last folder
    that has it, counting mesh-stage cases only where the mesh stage failed (module docstring).
    Each record gets ``source`` (its folder). Raises FileFormatError naming the file for a case
    file that is not a record."""
    latest: dict[tuple[str, int, int], dict[str, Any]] = {}
    for folder in run_folders(folders)[0]:
        cases = folder / "cases"
        for path in sorted(cases.iterdir()):
            m = CASE_NAME.match(path.name)
            if m is None:
                continue
            try:
                rec = json.loads(path.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as e:
                raise FileFormatError(f"{path}: not a JSON case record ({e})") from e
            if not isinstance(rec, dict) or "family" not in rec or "points" not in rec:
                raise FileFormatError(f"{path}: a case record needs 'family' and 'points'")
            key = (m["family"], int(m["seed"]), int(m["points"]))
            if m["mesh"] and rec.get("stage_failed") != "mesh":
                continue  # a mesh-stage case that passed: no B-Rep figures to stand for the part
            latest[key] = {**rec, "seed": int(rec.get("seed", key[1])), "source": str(folder)}
    return [latest[k] for k in sorted(latest, key=lambda k: (k[2], k[0], k[1]))]


def misses(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The cases that are not watertight, not a valid closed solid or over 0.05 mm (Hausdorff to
    the mesh), with what they missed."""
    out = []
    for r in records:
        missed = [k for k, name in (("watertight", "watertight"), ("valid_solid", "valid solid"),
                                    ("hausdorff_ok", "Hausdorff")) if not r.get(k)]
        if missed:
            out.append({"family": r["family"], "seed": r.get("seed"), "points": int(r["points"]),
                        "missed": missed, "hausdorff": r.get("hausdorff"), "stage_failed": r.get("stage_failed"),
                        "error": (r.get("error") or "")[:120], "source": r.get("source")})
    return out


def misses_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The misses as a Markdown table."""
    lines = ["| points | family | seed | missed | Hausdorff mm | failed at | from |", "|---|---|---|---|---|---|---|"]
    for m in rows:
        h = m.get("hausdorff")
        lines.append(f"| {m['points']} | {m['family']} | {m['seed']} | {', '.join(m['missed'])} | "
                     f"{'–' if h is None else format(h, '.4f')} | {m.get('stage_failed') or '–'} | "
                     f"{Path(str(m['source'])).name} |")
    return "\n".join(lines) + "\n"


def combine_report(out: str | Path, folders: Sequence[str | Path]) -> dict[str, Any]:
    """Combine ``folders`` (:func:`combine_records`) and write ``combined.json``, ``combined.md``
    and ``combined.png`` under ``out``; returns the summary rows, the misses and the Markdown."""
    from paramcad.benchmarks.reconstruct import TARGETS, _plot, markdown, summarise
    from paramcad.io.atomic import write_json_atomic, write_text_atomic

    runs, skipped = run_folders(folders)
    records = combine_records(runs)
    if not records:
        raise FileNotFoundError(f"no case records under {', '.join(str(f) for f in runs)}")
    rows = summarise(records)
    miss = misses(records)
    text = (markdown(rows) + f"\n{len(miss)} of {len(records)} cases miss a target:\n\n" + misses_markdown(miss)
            + "\nCases from: " + ", ".join(f"{f.name} ({sum(r['source'] == str(f) for r in records)})" for f in runs)
            + "\n" + (f"Skipped (no cases/): {', '.join(f.name for f in skipped)}\n" if skipped else ""))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "combined.json", {"folders": [str(f) for f in runs], "skipped": [str(f) for f in skipped],
                                              "summary": rows, "misses": miss,
                                              "targets": TARGETS,
                                              "cases": [{k: r.get(k) for k in ("family", "seed", "points", "source")}
                                                        for r in records]})
    write_text_atomic(out / "combined.md", text)
    _plot(records, out / "combined.png")
    return {"summary": rows, "misses": miss, "markdown": text, "records": records}


def register(bsub: argparse._SubParsersAction) -> None:
    s = bsub.add_parser("reconstruct-combine",
                        help="one table over several reconstruct benchmark folders (later folders win a case)")
    s.add_argument("folders", nargs="+", help="results folders of `benchmark reconstruct`, oldest first")
    s.add_argument("--out", required=True, help="where combined.json / .md / .png go")
    s.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    print(combine_report(args.out, args.folders)["markdown"])
    return 0
