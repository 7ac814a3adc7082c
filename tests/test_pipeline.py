"""The one-call pipeline and its part object: ``paramcad.reconstruct(points)``.

Default run (cheap): the callable subpackage, the part object on small gmsh
meshes of build123d solids (valid closed solid, Hausdorff <= 0.05 mm, STEP
round trip with metadata, gmsh as a second reader), STEP round trips of
family solids, bad inputs. ``-m slow``: the full chain on point clouds,
family parts through the B-Rep stage.
"""

from __future__ import annotations

import functools
import json
import types

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import paramcad
from paramcad.errors import FileFormatError, GeometryError, PointCloudError
from paramcad.pipeline import PipelineConfig, ReconstructedPart, reconstruct_part

gmsh = pytest.importorskip("gmsh")

PARAMS = {"length": 40.0, "curvature": 0.0, "thickness": 5.0, "symmetry": 1.0, "volume": 20.0, "local_thickness": 6.0}


# ----------------------------------------------------------- the callable module


def test_reconstruct_is_both_the_subpackage_and_the_pipeline(monkeypatch):
    import paramcad.pipeline as pipeline
    import paramcad.reconstruct as sub

    assert sub is paramcad.reconstruct and isinstance(sub, types.ModuleType) and callable(sub)
    assert paramcad.reconstruct.reconstruct_mesh is sub.reconstruct_mesh  # stages still reachable
    assert callable(paramcad.reconstruct.ReconstructConfig)
    seen = {}

    def fake(points, *args, **kwargs):
        seen.update(points=points, args=args, kwargs=kwargs)
        return "part"

    monkeypatch.setattr(pipeline, "reconstruct_part", fake)
    cfg = PipelineConfig(measure_parameters=False)
    assert paramcad.reconstruct("pts", None, cfg, name="x") == "part"
    assert seen == {"points": "pts", "args": (None, cfg), "kwargs": {"name": "x"}}


@pytest.mark.parametrize("bad, match", [
    (np.zeros((0, 3)), "empty"),
    (np.full((500, 3), np.nan), "non-finite"),
    (np.zeros((500, 2)), "shape"),
    (np.random.default_rng(0).normal(size=(50, 3)), "at least"),
])
def test_bad_clouds_raise_through_the_real_pipeline(bad, match):
    with pytest.raises(PointCloudError, match=match):
        paramcad.reconstruct(bad)


def test_bad_normals_raise():
    from paramcad.reconstruct import _analytic as A

    p, n, _ = A.sphere(300)
    with pytest.raises(PointCloudError, match="does not match"):
        reconstruct_part(p, n[:10])
    with pytest.raises(PointCloudError, match="zero-length"):
        reconstruct_part(p, np.zeros_like(p))


def test_pipeline_config_is_frozen_and_holds_paper_defaults():
    import dataclasses

    c = PipelineConfig()
    assert c.reconstruct.poisson.depth == 12 and c.brep.tolerance == 0.05
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.measure_parameters = False  # type: ignore[misc]


# ----------------------------------------------------------- the part object


@functools.lru_cache(maxsize=None)
def _block(dx: float, dy: float, dz: float, hole: float):
    """A block with a rectangular pocket through it (planes only: fast to fit, exact answer)."""
    import build123d as bd

    return bd.Box(dx, dy, dz) - bd.Box(hole * dx, hole * dy, dz)


@functools.lru_cache(maxsize=None)
def _block_part(dx: float, dy: float, dz: float, hole: float) -> ReconstructedPart:
    from paramcad.brep.meshing import gmsh_mesh

    v, f = gmsh_mesh(_block(dx, dy, dz, hole), 4.0)
    return _part_from_mesh(v, f, name=f"block-{dx:g}", category="appliance", labels=("pocket", "flat_base"))


def _part_from_mesh(v: np.ndarray, f: np.ndarray, **meta) -> ReconstructedPart:
    """A part object from the B-Rep stage on a given mesh (the mesh stage skipped)."""
    from paramcad.brep import fit_brep
    from paramcad.reconstruct import MeshResult

    brep = fit_brep(v, f)
    return ReconstructedPart(MeshResult(v, f, {"checks": {"failed": []}}), brep, dict(PARAMS),
                             {"mesh": 0.0, "brep": brep.report.seconds.total, "measure": 0.0,
                              "total": brep.report.seconds.total}, **meta)


def _gmsh_volumes(path) -> int:
    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.importShapes(str(path))
        gmsh.model.occ.synchronize()
        return len(gmsh.model.getEntities(3))
    finally:
        gmsh.finalize()


def _check_step_round_trip(part: ReconstructedPart, path) -> None:
    from paramcad.brep.check import topology_status, volume_area
    from paramcad.io.step import read_step, step_schema

    part.export_step(path, metadata={"note": "test", "count": 3, "flag": True})
    assert step_schema(path).startswith("AP242")
    back = read_step(path)
    assert back.name == part.name
    assert back.metadata == part.metadata({"note": "test", "count": 3, "flag": True})  # exactly
    assert back.metadata["labels"] == list(part.labels) and back.metadata.get("category") == part.category
    for k, v in part.parameters.items():
        assert back.metadata[k] == v
    vol0, area0 = volume_area(part.solid)
    vol1, area1 = volume_area(back.shape)
    assert vol1 == pytest.approx(vol0, rel=1e-6) and area1 == pytest.approx(area0, rel=1e-6)
    valid, n_solids, _, n_free, closed = topology_status(back.shape)
    assert valid and closed and n_solids == 1 and n_free == 0
    assert _gmsh_volumes(path) == 1  # a second, independent reader


def test_export_writes_once_at_the_uncertainty_the_fit_found_valid(tmp_path, monkeypatch):
    """fit_brep already read this solid back valid: export_step writes once, at that uncertainty;
    a healed solid (or one not checked) is verified by write_step as usual."""
    import dataclasses

    import paramcad.io.step as step
    from paramcad.brep.check import topology_status

    part = _block_part(30.0, 20.0, 8.0, 0.3)
    rep = part.fit_report
    assert rep.step_valid is True and not rep.step_healed
    real = step._read_back

    def never(path):
        raise AssertionError("read back")

    monkeypatch.setattr(step, "_read_back", never)
    path = part.export_step(tmp_path / "once.step")
    if rep.step_uncertainty is not None:
        assert step.step_uncertainty(path) == pytest.approx(rep.step_uncertainty)
    seen = []
    monkeypatch.setattr(step, "_read_back", lambda p: seen.append(p) or real(p))
    healed = dataclasses.replace(part, brep=dataclasses.replace(part.brep, report=dataclasses.replace(
        rep, step_healed=True)))
    healed.export_step(tmp_path / "verified.step")
    assert len(seen) == 1
    monkeypatch.setattr(step, "_read_back", real)
    assert topology_status(step.read_step(path).shape)[0]


@settings(max_examples=2, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(dx=st.sampled_from([30.0, 42.0, 55.0]), dy=st.sampled_from([20.0, 27.0]),
       dz=st.sampled_from([8.0, 15.0]), hole=st.sampled_from([0.3, 0.5]))
@example(dx=30.0, dy=20.0, dz=8.0, hole=0.3)
def test_part_object_on_blocks(tmp_path, dx, dy, dz, hole):
    from paramcad.io.meshes import read_mesh

    part = _block_part(dx, dy, dz, hole)
    v, f = part.mesh.vertices, part.mesh.faces
    rep = part.fit_report
    # a valid closed solid within 0.05 mm of the mesh, and of the exact block
    assert rep.valid and rep.closed and rep.n_solids == 1 and rep.n_free_edges == 0, rep.summary()
    assert rep.hausdorff <= 0.05 and rep.met, rep.summary()
    true_volume = dx * dy * dz * (1 - hole * hole)
    assert rep.volume_brep == pytest.approx(true_volume, rel=1e-4)
    # deviation colour map values: one per mesh vertex, consistent with the report
    assert part.deviation.shape == (len(v),)
    assert part.deviation.max() == pytest.approx(rep.mesh_to_brep.max, abs=1e-12) or \
        part.deviation.max() <= rep.mesh_to_brep.max
    sub = tmp_path / f"{dx:g}-{dy:g}-{dz:g}-{hole:g}"
    _check_step_round_trip(part, sub / "p.step")
    # report is JSON and says what was measured
    rep_json = json.loads(json.dumps(part.report()))
    assert rep_json["brep"]["n_patches"] == rep.n_patches and rep_json["brep"]["met"] is True
    assert rep_json["parameters"] == PARAMS and rep_json["labels"] == ["pocket", "flat_base"]
    assert sum(rep_json["brep"]["mesh_to_brep"]["histogram"]) == rep.mesh_to_brep.n_points
    # mesh exports read back as the same closed mesh
    for suffix in (".stl", ".ply"):
        getattr(part, f"export_{suffix[1:]}")(sub / f"m{suffix}")
        v2, f2 = read_mesh(sub / f"m{suffix}", require_closed=True)
        assert len(f2) == len(f)
    part.export_3mf(sub / "m.3mf")
    assert (sub / "m.3mf").stat().st_size > 0


def test_deviation_plot(tmp_path):
    from paramcad.viz import plot_deviation

    part = _block_part(30.0, 20.0, 8.0, 0.3)
    v, f = part.mesh.vertices, part.mesh.faces
    out = plot_deviation(v, f, part.deviation, tmp_path / "dev.png", tolerance=0.05, title="block")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="deviation"):
        plot_deviation(v, f, part.deviation[:-1], tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_step_with_no_solid_and_half_written_files(tmp_path, monkeypatch):
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
    from OCP.gp import gp_Pnt

    from paramcad.io.step import read_step, write_step

    write_step(BRepBuilderAPI_MakeVertex(gp_Pnt(0, 0, 0)).Vertex(), tmp_path / "vertex.step")
    with pytest.raises(FileFormatError, match="no solid"):
        read_step(tmp_path / "vertex.step")
    good = tmp_path / "vertex.step"
    text = good.read_text()
    (tmp_path / "trunc.step").write_text(text[: len(text) // 3])
    with pytest.raises(FileFormatError):
        read_step(tmp_path / "trunc.step")
    from OCP.TopoDS import TopoDS_Shape

    with pytest.raises(GeometryError, match="empty"):
        write_step(TopoDS_Shape(), tmp_path / "null.step")
    assert not (tmp_path / "null.step").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files left


# ----------------------------------------------------------- family solids: STEP round trip


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(values=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=6))
def test_step_metadata_floats_are_exact(tmp_path, values):
    """STEP writes reals with ~12 digits; every float must still come back bit for bit."""
    from paramcad.io.step import read_step, write_step

    meta = {f"x{i}": v for i, v in enumerate(values)}
    path = tmp_path / "floats.step"
    write_step(_block(10.0, 10.0, 10.0, 0.5), path, name="floats", metadata=meta)
    assert read_step(path).metadata == meta



@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(family=st.sampled_from(["device_shell", "motor_can", "radome", "control_knob", "mounting_bracket",
                               "flanged_bracket", "hub_cap"]), seed=st.integers(0, 10_000))
def test_family_solid_step_round_trip(tmp_path, family, seed):
    from generators import get_family

    from paramcad.brep.check import topology_status, volume_area
    from paramcad.io.step import read_step, write_step

    fam = get_family(family)
    params = fam.sample(np.random.default_rng(seed))
    solid = fam.build(params)
    meta = {"category": fam.category, "family": family, "seed": seed, **PARAMS, "labels": ["a", "b"],
            "features": {"holes": [1.5, 2.5], "name": "x"}}
    path = tmp_path / f"{family}-{seed}.step"
    write_step(solid, path, name=f"{family}-{seed}", metadata=meta)
    back = read_step(path)
    assert back.metadata == meta and back.name == f"{family}-{seed}"
    v0, a0 = volume_area(solid.wrapped, eps=1e-9)  # 1e-7 is not enough for 1e-6 on surfaces of revolution
    v1, a1 = volume_area(back.shape, eps=1e-9)
    assert v1 == pytest.approx(v0, rel=1e-6) and a1 == pytest.approx(a0, rel=1e-6)
    assert topology_status(back.shape)[0]
    assert _gmsh_volumes(path) == 1


# ----------------------------------------------------------- slow: the full chain


@pytest.mark.slow
@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(family=st.sampled_from(["device_shell", "motor_can", "radome", "control_knob", "mounting_bracket",
                               "flanged_bracket", "hub_cap"]), seed=st.integers(0, 10_000))
def test_family_part_brep_from_gmsh_mesh(tmp_path, family, seed):
    """The B-Rep stage on a fine mesh of a family part: valid closed solid within 0.05 mm, STEP round trip."""
    from generators import get_family

    from paramcad.brep.meshing import gmsh_mesh

    fam = get_family(family)
    solid = fam.build(fam.sample(np.random.default_rng(seed)))
    v, f = gmsh_mesh(solid, 3.0, 40, extend_from_boundary=False)
    part = _part_from_mesh(v, f, name=f"{family}-{seed}", category=fam.category)
    rep = part.fit_report
    assert rep.valid and rep.closed and rep.n_solids == 1 and rep.n_free_edges == 0, rep.summary()
    assert rep.hausdorff <= 0.05, rep.summary()
    _check_step_round_trip(part, tmp_path / "p.step")


@pytest.mark.slow
def test_full_chain_on_a_sphere_cloud(tmp_path):
    from paramcad.reconstruct import _analytic as A

    p, n, dist = A.sphere(2048)
    # measure_parameters=False: the shrinking-ball thickness of a solid ball (the worst case for it)
    # took over 10 minutes here; family parts measure in ~1.5 s
    part = paramcad.reconstruct(p, n, PipelineConfig(measure_parameters=False), name="sphere",
                                category="electronics", labels=("round",))
    assert isinstance(part, ReconstructedPart) and part.parameters == {}
    rep = part.fit_report
    assert rep.valid and rep.closed and rep.n_solids == 1, rep.summary()
    assert part.mesh.report["normals"]["source"] == "given"
    assert set(part.seconds) == {"mesh", "brep", "measure", "total"}
    assert rep.volume_brep == pytest.approx(4 / 3 * np.pi * 40**3, rel=0.005)
    assert rep.hausdorff <= 0.05, rep.summary()
    _check_step_round_trip(part, tmp_path / "sphere.step")


# ----------------------------------------------------------- the command line


def test_cli_reconstruct_writes_every_file(tmp_path, monkeypatch, capsys):
    """The command's I/O on a cached part (the stages themselves are tested above and in -m slow)."""
    import paramcad.pipeline as pipeline
    from paramcad.cli import main
    from paramcad.io.clouds import write_point_cloud
    from paramcad.io.meshes import read_mesh
    from paramcad.io.step import read_step

    part = _block_part(30.0, 20.0, 8.0, 0.3)
    seen = {}

    def fake(points, normals=None, **kw):
        seen.update(n=len(points), normals=normals, **kw)
        for stage in pipeline.STAGES:
            kw["progress"](stage)
            pipeline.log.info("stage %s ran", stage)
        return part.with_metadata(name=kw["name"], category=kw["category"])

    monkeypatch.setattr(pipeline, "reconstruct_part", fake)
    write_point_cloud(tmp_path / "c.ply", part.mesh.vertices, np.tile([0.0, 0.0, 1.0], (len(part.mesh.vertices), 1)))
    out = tmp_path / "o"
    code = main(["reconstruct", str(tmp_path / "c.ply"), "-o", str(out / "p.step"), "--stl", str(out / "p.stl"),
                 "--report", str(out / "r.json"), "--png", str(out / "d.png"), "--category", "vehicle"])
    assert code == 0
    assert seen["n"] == len(part.mesh.vertices) and seen["normals"] is None and seen["name"] == "p"
    back = read_step(out / "p.step")
    assert back.name == "p" and back.metadata["category"] == "vehicle"
    assert len(read_mesh(out / "p.stl", require_closed=True)[1]) == len(part.mesh.faces)
    assert json.loads((out / "r.json").read_text())["brep"]["n_patches"] == part.fit_report.n_patches
    assert (out / "d.png").read_bytes()[:4] == b"\x89PNG"
    captured = capsys.readouterr()
    assert "Hausdorff" in captured.out
    # progress on stderr: the stage log with its seconds and the bar through all 4 stages
    assert "s] stage B-Rep ran" in captured.err and "4/4" in captured.err
    main(["reconstruct", str(tmp_path / "c.ply"), "-o", str(out / "q.step"), "--normals", "--quiet"])
    assert seen["normals"] is not None and np.allclose(seen["normals"][:, 2], 1.0)
    assert capsys.readouterr().err == ""  # --quiet: neither bar nor log
    assert seen["config"].reconstruct.checks.support_share == 0.04  # the default checks
    main(["reconstruct", str(tmp_path / "c.ply"), "-o", str(out / "s.step"), "--quiet", "--no-support-check"])
    assert seen["config"].reconstruct.checks.support_share is None  # reported, not failed
    import logging

    from paramcad.cli_reconstruct import _BarLog

    assert not any(isinstance(h, _BarLog) for h in logging.getLogger("paramcad").handlers)  # removed afterwards


def test_cli_reconstruct_bad_inputs_are_clean_errors(tmp_path, capsys):
    from paramcad.cli import main

    assert main(["reconstruct", str(tmp_path / "missing.ply"), "-o", str(tmp_path / "p.step")]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "nan.xyz").write_text("1 2 3\nnan 1 1\n")
    assert main(["reconstruct", str(tmp_path / "nan.xyz"), "-o", str(tmp_path / "p.step")]) == 2
    assert "not finite" in capsys.readouterr().err
    (tmp_path / "few.xyz").write_text("".join(f"{i} {i * i % 7} {i % 3}\n" for i in range(20)))
    assert main(["reconstruct", str(tmp_path / "few.xyz"), "-o", str(tmp_path / "p.step")]) == 2
    assert "at least" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.step"))


# ----------------------------------------------------------- the benchmark's bookkeeping


def test_evaluation_set_is_fixed_and_covers_every_family():
    from generators import FAMILIES

    from paramcad.benchmarks.reconstruct import EVAL_SEED, evaluation_set

    ev = evaluation_set(10)
    assert ev == evaluation_set(10) and len(ev) == 10 * len(FAMILIES) == len(set(ev))
    for fam in FAMILIES:
        assert sorted(s for f, s in ev if f == fam) == list(range(EVAL_SEED, EVAL_SEED + 10))


def test_evaluation_set_from_a_later_part_is_the_tail_of_the_full_set():
    import pytest

    from paramcad.benchmarks.reconstruct import EVAL_SEED, evaluation_set

    full = evaluation_set(3, ["radome", "hub_cap"])
    tail = evaluation_set(3, ["radome", "hub_cap"], first_part=1)
    assert tail == [c for c in full if c[1] >= EVAL_SEED + 1] and len(tail) == 4
    for bad in (-1, 3):
        with pytest.raises(ValueError, match="first_part"):
            evaluation_set(3, first_part=bad)


def _rec(fam, n, **kw):
    base = {"family": fam, "seed": 1, "points": n, "watertight": False, "valid_solid": False,
            "hausdorff_ok": False, "gmsh_ok": False, "stage_failed": None, "seconds": {}}
    return {**base, **kw}


def test_summary_shares_and_table():
    from paramcad.benchmarks.reconstruct import markdown, summarise

    ok = dict(watertight=True, valid_solid=True, gmsh_ok=True, step_valid=True, n_patches=120, hausdorff=0.04, hausdorff_ok=True,
              to_truth={"mean": 0.1, "max": 0.5}, floor_chamfer=1.0, seconds={"mesh": 2.0, "brep": 6.0},
              normal_sign_ok=0.9, mesh_genus=0.0, mesh_to_truth={"mean": 0.2, "max": 0.9},
              truth_to_mesh={"mean": 0.3, "max": 1.2}, mesh_faces=5000, mesh_genus_poisson=4.0, true_genus=1)
    recs = [_rec("a", 2048, **ok), _rec("a", 2048, stage_failed="mesh", seconds={"mesh": 1.0}),
            _rec("a", 2048, **{**ok, "hausdorff": 0.2, "hausdorff_ok": False, "n_patches": 300}),
            _rec("b", 2048, stage_failed="timeout"), _rec("a", 25000, **ok, step_healed=True)]
    rows = {(r["family"], r["points"]): r for r in summarise(recs)}
    a = rows[("a", 2048)]
    assert a["parts"] == 3 and a["watertight"] == pytest.approx(2 / 3) and a["hausdorff_ok"] == pytest.approx(1 / 3)
    assert a["patches_median"] == 210 and a["patches_max"] == 300 and a["s_total"] == 8.0
    assert a["failures"] == "mesh 1"
    assert a["normals_ok"] == 0.9 and a["genus_median"] == 0.0 and a["mesh_truth_mean"] == 0.2
    assert a["truth_mesh_mean"] == 0.3 and a["mesh_faces"] == 5000
    every = rows[("all", 2048)]
    assert every["parts"] == 4 and every["valid_solid"] == 0.5 and every["failures"] == "mesh 1, timeout 1"
    assert every["step_valid"] == 0.5 and a["step_valid"] == pytest.approx(2 / 3)
    assert rows[("all", 25000)]["parts"] == 1
    table = markdown(summarise(recs))
    assert table.count("\n") == 2 + len(rows) and "| a | 2048 | 3 | 67% | 67% | 33% | 67% | 67% |" in table
    assert "| 5000 | 0.200 / 0.300 |" in table and "| 4.0 / 0.0 / 1.0 |" in table
    assert rows[("a", 2048)]["step_healed"] == 0 and rows[("all", 25000)]["step_healed"] == 1
    assert "| a | 25000 | 1 | 100% | 100% (1 healed) | 100% |" in table  # a solid OCCT's reader healed
    # a mesh the checks rejected is counted by its first failed check
    rows = summarise([_rec("a", 2048, stage_failed="mesh", mesh_failed_checks=["support", "coverage"]),
                      _rec("a", 2048, stage_failed="mesh")])
    assert rows[0]["failures"] == "mesh 1, mesh (support) 1"


def test_mesh_only_case_measures_both_directions_and_stops(tmp_path):
    from paramcad.benchmarks.reconstruct import run_case

    rec = run_case("mounting_bracket", 4000, 2048, tmp_path, mesh_only=True)
    assert rec["mesh_only"] and rec["watertight"] and rec.get("n_patches") is None
    assert 0 < rec["mesh_to_truth"]["mean"] < 1.0 and 0 < rec["truth_to_mesh"]["mean"] < 1.0
    assert rec["mesh_faces"] > 0 and "brep" not in rec["seconds"] and not (tmp_path / "step").exists()
    assert rec["mesh_failed_checks"] == [] and rec["mesh_support_far_share"] < 0.01  # the area is on the points
    assert rec["true_genus"] == 3 and rec["mesh_genus_poisson"] >= rec["mesh_genus"]  # its three holes
    kept = np.load(tmp_path / "meshes" / "mounting_bracket-4000-2048-mesh.npz")  # the mesh, to rerun the B-Rep
    assert kept["faces"].shape == (rec["mesh_faces"], 3) and kept["vertices"].shape[1] == 3
    code = rec["run"]["code"]  # the record names the code it measured (it outlives the machine)
    assert code["version"] and (code["commit"] is None or len(code["commit"]) == 40)
    assert rec["run"]["started_utc"].endswith("+00:00") and rec["run"]["cpus"] >= 1


def test_a_kept_mesh_replaces_the_mesh_stage_and_is_checked(tmp_path):
    import trimesh

    from paramcad.benchmarks.reconstruct import run_case

    box = trimesh.creation.box(extents=(40.0, 30.0, 10.0))
    kept = tmp_path / "kept"
    kept.mkdir()
    np.savez(kept / "mounting_bracket-4000-2048.npz", vertices=box.vertices, faces=box.faces)
    rec = run_case("mounting_bracket", 4000, 2048, tmp_path / "a", mesh_only=True, meshes=kept)
    assert rec["mesh_from"] == str(kept / "mounting_bracket-4000-2048.npz")
    assert rec["watertight"] and rec["mesh_faces"] == 12 and rec["mesh_genus"] == 0
    assert rec["mesh_to_truth"]["mean"] > 1.0  # a box is not the bracket: measured, not copied
    # an open kept mesh is the mesh stage's failure, named
    np.savez(kept / "mounting_bracket-4000-2048.npz", vertices=box.vertices, faces=box.faces[1:])
    bad = run_case("mounting_bracket", 4000, 2048, tmp_path / "b", mesh_only=True, meshes=kept)
    assert bad["stage_failed"] == "mesh" and bad["error"] and not bad["watertight"]
    # no kept mesh for the case: the mesh stage runs
    other = run_case("mounting_bracket", 4000, 2048, tmp_path / "c", mesh_only=True, meshes=tmp_path / "none")
    assert other["mesh_from"] is None and other["watertight"]


def test_a_rejected_mesh_keeps_its_figures_and_names_the_check(tmp_path, monkeypatch):
    """The mesh stage's checks, made strict (support: at most 1 % of the area beyond half a
    point spacing, which no mesh of random points meets), reject a real reconstruction: the
    case records the failed check, its share and the mesh's distances, and stops before the B-Rep."""
    from dataclasses import replace

    import paramcad.reconstruct as rc
    from paramcad.benchmarks.reconstruct import run_case

    real = rc.reconstruct_mesh

    def strict(points, config, **kw):
        return real(points, replace(config, checks=replace(config.checks, support_ratio=0.5, support_share=0.01)), **kw)

    monkeypatch.setattr(rc, "reconstruct_mesh", strict)
    rec = run_case("mounting_bracket", 4000, 2048, tmp_path)
    assert rec["stage_failed"] == "mesh" and rec["mesh_failed_checks"] == ["support"] and not rec["watertight"]
    assert rec["mesh_support_far_share"] > 0.01 and "check 'support' failed" in rec["error"]
    assert 0 < rec["mesh_to_truth"]["mean"] < 1.0 and rec.get("n_patches") is None and "brep" not in rec["seconds"]
    assert (tmp_path / "meshes" / "mounting_bracket-4000-2048.npz").exists()


def _sleeper(args, path):
    import time

    time.sleep(30)


def _writer(args, path):
    from paramcad.io.atomic import write_json_atomic

    write_json_atomic(path, _rec(args[0], args[2], watertight=True))


def _killed(args, path):
    import os
    import signal

    os.kill(os.getpid(), signal.SIGKILL)  # what the kernel's OOM killer does


def test_a_case_killed_before_the_limit_is_a_crash_not_a_timeout(tmp_path):
    from paramcad.benchmarks.reconstruct import run_with_limit

    rec = run_with_limit(_killed, ("a", 1, 25000), tmp_path / "oom.json", timeout=60.0)
    assert rec["stage_failed"] == "crash" and "out of memory?" in rec["error"]
    slow = run_with_limit(_sleeper, ("a", 1, 2048), tmp_path / "slow.json", timeout=1.0)
    assert slow["stage_failed"] == "timeout" and "killed at the time limit" in slow["error"]


def test_time_limit_and_resume(tmp_path):
    import time

    from paramcad.benchmarks.reconstruct import run_benchmark, run_with_limit

    t = time.perf_counter()
    rec = run_with_limit(_sleeper, ("a", 1, 2048), tmp_path / "slow.json", timeout=1.0)
    assert rec["stage_failed"] == "timeout" and time.perf_counter() - t < 10
    assert run_with_limit(_writer, ("b", 1, 2048), tmp_path / "ok.json", timeout=20.0)["watertight"] is True
    # resume: a case whose JSON exists is read back, never rerun; --report-only runs nothing new
    out = tmp_path / "bench"
    (out / "cases").mkdir(parents=True)
    (out / "cases" / "motor_can-4000-2048.json").write_text(json.dumps(_rec("motor_can", 2048, watertight=True)))
    res = run_benchmark(out, per_family=1, sizes=(2048,), families=["motor_can", "radome"], run_new=False,
                        progress=False)
    assert [r["family"] for r in res["records"]] == ["motor_can"]
    assert (out / "results.md").exists() and (out / "results.png").exists()
    assert json.loads((out / "results.json").read_text())["cases_planned"] == 2


def test_given_normals_are_used_not_replaced():
    from paramcad.reconstruct import _analytic as A
    from paramcad.reconstruct import reconstruct_mesh

    p, n, dist = A.sphere(600)
    res = reconstruct_mesh(p, normals=n * 3.0)  # scaled: normalised on the way in
    assert res.report["normals"] == {"source": "given"} and not res.report["checks"]["failed"]
    assert dist(res.vertices).mean() < 0.3 and res.report["poisson"]["inverted"] is False
    # inward normals give the same surface inside out: it is turned, and the checks pass
    inv = reconstruct_mesh(p, normals=-n)
    assert inv.report["poisson"]["inverted"] is True and not inv.report["checks"]["failed"]
    assert inv.report["checks"]["volume"] == pytest.approx(res.report["checks"]["volume"], rel=0.01)


def test_mesh_export_names_must_match_the_format(tmp_path):
    part = _block_part(30.0, 20.0, 8.0, 0.3)
    with pytest.raises(FileFormatError, match=".stl"):
        part.export_stl(tmp_path / "m.ply")
    assert not list(tmp_path.iterdir())


def test_a_crash_keeps_the_stages_that_finished(tmp_path, monkeypatch):
    import logging

    import paramcad.benchmarks.reconstruct as bench
    from paramcad.io.atomic import write_json_atomic

    def crashing(family, seed, n, out, given, partial=None, mesh_only=False, densify=True):
        write_json_atomic(partial, {**_rec(family, n, watertight=True, mesh_genus=3.0), "running": "brep"})
        logging.getLogger("paramcad.brep").info("round 3: 2 invalid faces")
        raise RuntimeError("tessellation failed")

    monkeypatch.setattr(bench, "run_case", crashing)
    rec = bench.run_with_limit(bench._child, ("a", 1, 2048, str(tmp_path), False), tmp_path / "c.json", 20.0)
    assert rec["stage_failed"] == "crash" and "tessellation failed" in rec["error"]
    assert rec["watertight"] is True and rec["mesh_genus"] == 3.0 and "running" not in rec
    assert "paramcad.brep round 3: 2 invalid faces" in (tmp_path / "c.log").read_text()  # the stages' log
