"""STEP AP242 with metadata, atomic writes, and bad files."""

import os
from pathlib import Path

import pytest

from paramcad.errors import FileFormatError
from paramcad.io import atomic_path, read_step, step_schema, step_uncertainty, write_json_atomic, write_step

build123d = pytest.importorskip("build123d")


def _volume(shape) -> float:
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape, props)
    return props.Mass()


def _area(shape) -> float:
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(shape, props)
    return props.Mass()


@pytest.fixture(scope="module")
def solid():
    from build123d import Box, Cylinder, fillet, Axis

    body = Box(120, 60, 8) - Cylinder(5, 8)
    return fillet(body.edges().filter_by(Axis.Z), 3)


META = {"category": "electronics", "length": 120.0, "thickness": 2.5, "symmetry": 0.91, "n_holes": 1,
        "flag": True, "labels": ["symmetrical structure", "rounded corners"], "features": {"fillet": 3.0}}


def test_step_is_ap242_and_round_trips(tmp_path, solid):
    path = write_step(solid, tmp_path / "part.step", name="shell-0001", metadata=META)
    assert step_schema(path) == "AP242_MANAGED_MODEL_BASED_3D_ENGINEERING_MIM_LF"
    back = read_step(path)
    assert back.name == "shell-0001"
    assert back.metadata == META
    v0, a0 = _volume(solid.wrapped), _area(solid.wrapped)
    assert abs(_volume(back.shape) - v0) / v0 < 1e-6
    assert abs(_area(back.shape) - a0) / a0 < 1e-6
    assert [p.name for p in tmp_path.iterdir()] == ["part.step"]  # no temp file left


@pytest.mark.parametrize("uncertainty", [0.01, 1e-4])
def test_the_file_states_the_uncertainty_it_was_written_at(tmp_path, solid, uncertainty):
    path = write_step(solid, tmp_path / "part.step", uncertainty=uncertainty)
    assert step_uncertainty(path) == pytest.approx(uncertainty, rel=1e-9)
    v0 = _volume(solid.wrapped)
    assert abs(_volume(read_step(path).shape) - v0) / v0 < 1e-6


@pytest.mark.parametrize("bad", [0.0, -1e-3, float("nan"), float("inf"), True, "0.01"])
def test_a_bad_uncertainty_is_refused_before_anything_is_written(tmp_path, solid, bad):
    with pytest.raises(ValueError, match="uncertainty"):
        write_step(solid, tmp_path / "part.step", uncertainty=bad)
    assert not any(tmp_path.iterdir())


def test_the_next_uncertainty_is_tried_when_the_file_reads_back_invalid(tmp_path, solid, monkeypatch, caplog):
    """A file that reads back invalid is written again at the next of STEP_UNCERTAINTIES."""
    import paramcad.io.step as step

    real = step._read_back
    shape, ok = real(write_step(solid, tmp_path / "real.step", verify=False))
    assert ok and shape is not None  # the real check passes a valid file
    seen: list[float] = []

    def first_fails(path):
        seen.append(step_uncertainty(path))
        return real(path) if len(seen) > 1 else (None, False)

    monkeypatch.setattr(step, "_read_back", first_fails)
    path = write_step(solid, tmp_path / "part.step", name="p", metadata=META)
    assert len(seen) == 2 and step_uncertainty(path) == pytest.approx(step.STEP_UNCERTAINTIES[1])
    assert seen[0] != pytest.approx(seen[1])
    assert read_step(path).metadata == META
    # none reads back valid: the file is written at OCCT's own choice, and a warning says so
    monkeypatch.setattr(step, "_read_back", lambda path: (None, False))
    with caplog.at_level("WARNING", logger="paramcad.io"):
        path = write_step(solid, tmp_path / "none.step")
    assert step_uncertainty(path) == pytest.approx(seen[0]) and "every uncertainty" in caplog.text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["none.step", "part.step", "real.step"]


def test_write_until_valid_returns_every_read_back_and_stops_at_the_valid_one(tmp_path, solid, monkeypatch):
    import paramcad.io.step as step
    from paramcad.io.step import write_until_valid

    path = tmp_path / "s.step"
    written: list[float | None] = []

    def write(u):
        written.append(u)
        write_step(solid, path, uncertainty=u, verify=False)

    tries = write_until_valid(write, path, (None, 0.02, 0.005))
    assert written == [None] and len(tries) == 1 and tries[0].valid and tries[0].uncertainty is None
    assert _volume(tries[0].shape) == pytest.approx(_volume(solid.wrapped), rel=1e-6)
    real = step._read_back
    monkeypatch.setattr(step, "_read_back", lambda p: real(p) if step_uncertainty(p) == pytest.approx(0.005) else (None, False))
    written.clear()
    tries = write_until_valid(write, path, (None, 0.02, 0.005))
    assert written == [None, 0.02, 0.005] and [t.valid for t in tries] == [False, False, True]
    assert step_uncertainty(path) == pytest.approx(0.005)  # the file is the last one written
    monkeypatch.setattr(step, "_read_back", lambda p: (None, False))
    assert not any(t.valid for t in write_until_valid(write, path, (0.02, 0.005)))


def test_no_read_back_without_verify_or_with_a_given_uncertainty(tmp_path, solid, monkeypatch):
    import paramcad.io.step as step

    def never(path):
        raise AssertionError("read back")

    monkeypatch.setattr(step, "_read_back", never)
    write_step(solid, tmp_path / "a.step", verify=False)
    write_step(solid, tmp_path / "b.step", uncertainty=0.02)
    assert step_uncertainty(tmp_path / "b.step") == pytest.approx(0.02)


def test_second_reader_gmsh_opens_the_file(tmp_path, solid):
    gmsh = pytest.importorskip("gmsh")
    path = write_step(solid, tmp_path / "part.step", name="p", metadata=META)
    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.importShapes(str(path))
        gmsh.model.occ.synchronize()
        vols = gmsh.model.getEntities(3)
        assert len(vols) == 1
        mass = gmsh.model.occ.getMass(3, vols[0][1])
        assert mass == pytest.approx(_volume(solid.wrapped), rel=1e-6)
    finally:
        gmsh.finalize()


@pytest.mark.parametrize("content", [b"", b"not a step file at all", b"ISO-10303-21;\nHEADER;\nFILE_DESC"])
def test_malformed_step_raises(tmp_path, content):
    p = tmp_path / "bad.step"
    p.write_bytes(content)
    with pytest.raises(FileFormatError):
        read_step(p)


def test_step_without_solid_raises(tmp_path):
    from build123d import Box

    face = Box(10, 10, 10).faces()[0]
    p = write_step(face, tmp_path / "face.step", name="face")
    with pytest.raises(FileFormatError, match="no solid"):
        read_step(p)


def test_truncated_step_raises(tmp_path, solid):
    p = write_step(solid, tmp_path / "part.step", name="p")
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 3])
    with pytest.raises(FileFormatError):
        read_step(p)


def test_atomic_write_keeps_old_content_on_failure(tmp_path):
    target = tmp_path / "data.json"
    write_json_atomic(target, {"a": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text('{"a": 2, "trunc')
            raise RuntimeError("killed mid-write")
    assert target.read_text().strip().replace(" ", "").replace("\n", "") == '{"a":1}'
    assert sorted(os.listdir(tmp_path)) == ["data.json"]
