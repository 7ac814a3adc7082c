"""The sampler variants of ``paramcad benchmark generate-compare``: keys and order (pure functions)."""

import argparse

import pytest

from paramcad.benchmarks.generate import _box_arg, _variant_suffix, _variants


def test_plain_variant_has_no_suffix_and_each_change_its_own():
    assert _variant_suffix(0.0, "default") == ""
    assert _variant_suffix(0.0, "default", 1.0) == ""
    assert _variant_suffix(1.0, "default") == "_eta1"
    assert _variant_suffix(0.0, None) == "_tmaxall"
    assert _variant_suffix(0.0, 400, 2.0) == "_tmax400_w2"
    assert _variant_suffix(0.5, None, 1.5) == "_eta0.5_tmaxall_w1.5"
    assert _variant_suffix(0.0, "default", 1.0, None) == "_nobox"
    assert _variant_suffix(0.0, 600, 2.0, 1.0) == "_tmax600_w2_box1"


def test_variants_put_w_1_first_for_each_sampler_so_the_null_rows_can_copy_it():
    v = _variants((0.0, 1.0), ("default", None), (3.0, 1.0, 2.0), ("default", None))
    assert len(v) == 24
    for i in range(0, 24, 6):  # each (eta, interval) block: w = 1 with the first box first, then the others
        assert [(w, b) for _, _, w, b in v[i:i + 6]] == [(1.0, "default"), (1.0, None), (3.0, "default"),
                                                         (3.0, None), (2.0, "default"), (2.0, None)]
        assert len({(e, m) for e, m, _, _ in v[i:i + 6]}) == 1
    suffixes = [_variant_suffix(*x) for x in v]
    assert len(set(suffixes)) == len(suffixes)


def test_variants_without_w_1_run_only_the_given_scales():
    assert [w for _, _, w, _ in _variants((0.0,), ("default",), (2.0,))] == [2.0]


def test_length_box_argument_values():
    assert _box_arg("default") == "default" and _box_arg("off") is None and _box_arg("1.05") == 1.05
    for bad in ("-1", "0", "nan", "wide"):
        with pytest.raises(argparse.ArgumentTypeError, match="positive margin"):
            _box_arg(bad)


def test_speed_table_has_a_row_for_the_tracked_mirror_plane():
    """Session 22's record (no tracked rows yet) with one tracked-plane row added: the table shows it
    beside the full-search row, and the old rows are read as full-search ones."""
    import copy
    import json
    from pathlib import Path

    from paramcad.benchmarks.generate import TRACKED_REFRESH, tables_markdown

    rec = Path(__file__).resolve().parents[1] / "docs/records/generate/2026-12-24-s22-benchmark/results.json"
    res = copy.deepcopy(json.loads(rec.read_text()))
    res["speed"]["rows"].append({"steps": 200, "points": 2048, "correction": True, "threads": 1,
                                 "plane_refresh": TRACKED_REFRESH, "seconds": 12.345})
    text = tables_markdown(res)
    full = next(r for r in res["speed"]["rows"] if r["steps"] == 200 and r["correction"] and r["threads"] == 1
                and "plane_refresh" not in r)
    assert f"| 1 | 200 | every step | – | {full['seconds']:.2f} | – | – | – |" in text
    assert f"| 1 | 200 | every step, plane tracked ({TRACKED_REFRESH}) | – | 12.35 | – | – | – |" in text
    assert "| 1 | 50 | every step, plane tracked" in text  # not measured there: dashes


def test_speed_benchmark_times_the_shipped_model_and_writes_its_table(tmp_path):
    """``paramcad benchmark generate-speed`` on one small cell: every timed row is a positive
    duration, the corrected rows (length with the plane searched and tracked, all six) are there,
    and the table, JSON (with where it ran) and plot are written."""
    import json

    from paramcad.benchmarks.generate_speed import TRACKED_REFRESH, run_speed_benchmark

    res = run_speed_benchmark(tmp_path, threads=(1,), repeats=2, steps=(20,), points=(1000,))
    rows = res["rows"]
    off = [r for r in rows if not r["correction"]]
    assert [(r["steps"], r["points"], len(r["all"])) for r in off] == [(20, 1000, 2)]
    corr = {(r["request"], r["plane_refresh"]) for r in rows if r["correction"]}
    assert corr == {("length", None), ("length", TRACKED_REFRESH), ("six", TRACKED_REFRESH)}
    assert all(r["seconds"] > 0 for r in rows)
    md = (tmp_path / "speed.md").read_text()
    assert f"| 1 | 20 | off | {off[0]['seconds']:.2f} | – | – | – | – |" in md
    assert f"| 1 | 20 | every step, all six given, plane tracked ({TRACKED_REFRESH}) | – |" in md
    assert "| 1 | 200 | off | – | – | – | – | – |" in md  # not measured: dashes
    saved = json.loads((tmp_path / "speed.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(rows)) and saved["run"]["code"]["version"]
    assert (tmp_path / "speed.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_speed_benchmark_command_rejects_a_thread_count_below_one(capsys):
    from paramcad.cli import main

    with pytest.raises(SystemExit):
        main(["benchmark", "generate-speed", "--threads", "0"])
    assert "positive integer" in capsys.readouterr().err
