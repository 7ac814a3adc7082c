"""``benchmark reconstruct-combine``: the latest record of each case wins, misses are listed."""

import json

import pytest

from paramcad.benchmarks.reconstruct_combine import combine_records, combine_report, misses
from paramcad.errors import FileFormatError

OK = dict(watertight=True, valid_solid=True, hausdorff_ok=True, gmsh_ok=True, step_valid=True, n_patches=100,
          hausdorff=0.049, seconds={"mesh": 1.0, "brep": 9.0})


def _write(folder, name, **rec):
    (folder / "cases").mkdir(parents=True, exist_ok=True)
    (folder / "cases" / name).write_text(json.dumps(rec))


def test_the_later_folder_wins_a_case_and_variants_are_left_out(tmp_path):
    old, new = tmp_path / "s1", tmp_path / "s2"
    _write(old, "knob-4000-2048.json", family="knob", points=2048, seed=4000, **{**OK, "hausdorff": 0.07,
                                                                                 "hausdorff_ok": False})
    _write(old, "knob-4001-2048.json", family="knob", points=2048, seed=4001, **OK)
    _write(old, "knob-4001-2048-mesh.json", family="knob", points=2048, seed=4001, watertight=False)  # a variant
    _write(old, "knob-4001-2048.log", family="knob")  # not a record
    _write(new, "knob-4000-2048.json", family="knob", points=2048, seed=4000, **OK)
    _write(new, "shell-4000-25000.json", family="shell", points=25000, seed=4000, watertight=False,
           stage_failed="mesh", seconds={"mesh": 3.0})
    recs = combine_records([old, new])
    assert [(r["family"], r["seed"], r["points"], r["source"]) for r in recs] == [
        ("knob", 4000, 2048, str(new)), ("knob", 4001, 2048, str(old)), ("shell", 4000, 25000, str(new))]
    assert combine_records([new, old])[0]["hausdorff"] == 0.07  # the order decides
    assert [(m["family"], m["missed"]) for m in misses(recs)] == [
        ("shell", ["watertight", "valid_solid", "hausdorff_ok"])]

    (tmp_path / "notes").mkdir()  # a folder of notes in the glob: skipped, and said so
    out = combine_report(tmp_path / "out", [old, tmp_path / "notes", new])
    all_2048 = next(r for r in out["summary"] if r["family"] == "all" and r["points"] == 2048)
    assert all_2048["parts"] == 2 and all_2048["hausdorff_ok"] == 1.0
    text = (tmp_path / "out" / "combined.md").read_text()
    assert "1 of 3 cases miss a target" in text and "| 25000 | shell | 4000 | watertight, valid_solid" in text
    assert "s1 (1), s2 (2)" in text and "Skipped (no cases/): notes" in text
    saved = json.loads((tmp_path / "out" / "combined.json").read_text())
    assert saved["folders"] == [str(old), str(new)] and len(saved["cases"]) == 3
    assert (tmp_path / "out" / "combined.png").stat().st_size > 0


def test_bad_folders_and_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no cases/"):
        combine_records([tmp_path / "nowhere"])
    bad = tmp_path / "bad"
    (bad / "cases").mkdir(parents=True)
    (bad / "cases" / "knob-4000-2048.json").write_text("{not json")
    with pytest.raises(FileFormatError, match="knob-4000-2048.json"):
        combine_records([bad])
    (bad / "cases" / "knob-4000-2048.json").write_text("[1, 2]")
    with pytest.raises(FileFormatError, match="needs 'family'"):
        combine_records([bad])
    (bad / "cases" / "knob-4000-2048.json").unlink()
    with pytest.raises(FileNotFoundError, match="no case records"):
        combine_report(tmp_path / "out", [bad])


def test_the_cli_prints_the_combined_table(tmp_path, capsys):
    from paramcad.cli import main

    _write(tmp_path / "run", "knob-4000-2048.json", family="knob", points=2048, seed=4000, **OK)
    assert main(["benchmark", "reconstruct-combine", str(tmp_path / "run"), "--out", str(tmp_path / "out")]) == 0
    assert "| knob | 2048 | 1 | 100% |" in capsys.readouterr().out
    assert (tmp_path / "out" / "combined.md").is_file()


def test_a_mesh_stage_case_that_rejects_the_mesh_wins_and_one_that_passes_does_not(tmp_path):
    """A later ``--mesh-only`` run whose mesh stage rejects a part's mesh (a check added since)
    stands for the part; one whose mesh passes has no B-Rep and leaves the full record; in one
    folder the full record wins."""
    old, new = tmp_path / "s1", tmp_path / "s2"
    for seed in (4000, 4001, 4002):
        _write(old, f"dome-{seed}-2048.json", family="dome", points=2048, seed=seed, **OK)
    _write(new, "dome-4000-2048-mesh.json", family="dome", points=2048, seed=4000, watertight=False,
           stage_failed="mesh", mesh_failed_checks=["support"], seconds={"mesh": 20.0})
    _write(new, "dome-4001-2048-mesh.json", family="dome", points=2048, seed=4001, watertight=True,
           mesh_only=True, seconds={"mesh": 20.0})
    _write(old, "dome-4002-2048-mesh.json", family="dome", points=2048, seed=4002, watertight=False,
           stage_failed="mesh", seconds={"mesh": 20.0})
    recs = {r["seed"]: r for r in combine_records([old, new])}
    assert recs[4000]["source"] == str(new) and recs[4000]["stage_failed"] == "mesh"
    assert recs[4001]["source"] == str(old) and recs[4001]["hausdorff_ok"]
    assert recs[4002]["source"] == str(old) and recs[4002]["hausdorff_ok"]
    out = combine_report(tmp_path / "out", [old, new])
    assert "mesh (support) 1" in out["markdown"] and [m["seed"] for m in out["misses"]] == [4000]
