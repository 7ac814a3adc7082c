"""STEP AP242 with metadata, atomic writes, and bad files."""

import os
from pathlib import Path

import pytest

from paramcad.errors import FileFormatError
from paramcad.io import atomic_path, read_step, step_schema, write_json_atomic, write_step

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
