"""Mesh files: STL/PLY/3MF export, STL/PLY import, bad files, closedness, atomic writes."""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paramcad.errors import FileFormatError, GeometryError, PointCloudError
from paramcad.io.meshes import read_mesh, write_mesh


def _volume(v: np.ndarray, f: np.ndarray) -> float:
    """Slow, obvious reference: the divergence theorem, one tetrahedron per face."""
    return float(sum(np.dot(v[a], np.cross(v[b], v[c])) for a, b, c in f) / 6.0)


def _closed_mesh(subdivisions: int = 2, radius: float = 10.0, scale=(1.0, 1.0, 1.0)):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices) * np.asarray(scale), np.asarray(m.faces, dtype=np.int64)


@settings(max_examples=10, deadline=None)
@given(sub=st.integers(0, 2), radius=st.floats(0.5, 200.0),
       scale=st.tuples(*[st.floats(0.3, 3.0)] * 3), suffix=st.sampled_from([".stl", ".ply"]))
def test_export_import_round_trip_keeps_volume_and_closedness(tmp_path_factory, sub, radius, scale, suffix):
    v, f = _closed_mesh(sub, radius, scale)
    path = tmp_path_factory.mktemp("m") / f"mesh{suffix}"
    write_mesh(path, v, f, require_closed=True)
    v2, f2 = read_mesh(path, require_closed=True)
    assert len(f2) == len(f) and len(v2) == len(v)
    # STL stores float32: relative volume error of a few float32 roundings
    assert _volume(v2, f2) == pytest.approx(_volume(v, f), rel=1e-5)
    assert np.abs(np.sort(v2, axis=0) - np.sort(v, axis=0)).max() <= 1e-6 * np.abs(v).max()


def test_3mf_is_a_valid_package_with_the_same_mesh(tmp_path):
    v, f = _closed_mesh(1, 12.5)
    write_mesh(tmp_path / "m.3mf", v, f)
    with zipfile.ZipFile(tmp_path / "m.3mf") as z:
        assert {"[Content_Types].xml", "_rels/.rels", "3D/3dmodel.model"} <= set(z.namelist())
        root = ET.fromstring(z.read("3D/3dmodel.model"))
    ns = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}
    assert root.get("unit") == "millimeter"
    verts = np.array([[float(e.get(k)) for k in "xyz"] for e in root.iterfind(".//m:vertex", ns)])
    tris = np.array([[int(e.get(k)) for k in ("v1", "v2", "v3")] for e in root.iterfind(".//m:triangle", ns)])
    assert np.allclose(verts, v, rtol=1e-8, atol=1e-8) and np.array_equal(tris, f)
    assert _volume(verts, tris) > 0  # counter-clockwise seen from outside, as 3MF requires


def test_open_or_bad_meshes_are_rejected(tmp_path):
    v, f = _closed_mesh(1)
    with pytest.raises(GeometryError, match="not closed"):
        write_mesh(tmp_path / "open.stl", v, f[:-1], require_closed=True)
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(GeometryError, match="not closed"):
        write_mesh(tmp_path / "flip.ply", v, flipped, require_closed=True)
    with pytest.raises(PointCloudError, match="outside"):
        write_mesh(tmp_path / "idx.stl", v, f + len(v))
    with pytest.raises(PointCloudError, match="non-empty"):
        write_mesh(tmp_path / "none.stl", v, np.zeros((0, 3), dtype=np.int64))
    bad = v.copy()
    bad[0, 0] = np.nan
    with pytest.raises(PointCloudError, match="NaN"):
        write_mesh(tmp_path / "nan.stl", bad, f)
    with pytest.raises(FileFormatError, match="extension"):
        write_mesh(tmp_path / "m.obj", v, f)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    write_mesh(tmp_path / "open_ok.stl", v, f[:-1])  # allowed without require_closed
    read_mesh(tmp_path / "open_ok.stl")
    with pytest.raises(GeometryError, match="not closed"):
        read_mesh(tmp_path / "open_ok.stl", require_closed=True)


def test_truncated_empty_and_foreign_files(tmp_path):
    v, f = _closed_mesh(1)
    write_mesh(tmp_path / "m.stl", v, f)
    data = (tmp_path / "m.stl").read_bytes()
    (tmp_path / "t.stl").write_bytes(data[:-25])
    with pytest.raises(FileFormatError, match="truncated"):
        read_mesh(tmp_path / "t.stl")
    (tmp_path / "h.stl").write_bytes(data[:40])
    with pytest.raises(FileFormatError, match="truncated"):
        read_mesh(tmp_path / "h.stl")
    (tmp_path / "e.ply").write_bytes(b"")
    with pytest.raises(FileFormatError, match="empty"):
        read_mesh(tmp_path / "e.ply")
    write_mesh(tmp_path / "m.ply", v, f)
    ply = (tmp_path / "m.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(ply[: len(ply) - 100])
    with pytest.raises(FileFormatError):
        read_mesh(tmp_path / "t.ply")
    (tmp_path / "text.stl").write_text("solid nothing\nendsolid nothing\n")
    with pytest.raises(FileFormatError):
        read_mesh(tmp_path / "text.stl")
    with pytest.raises(FileFormatError, match="no such file"):
        read_mesh(tmp_path / "missing.stl")
    with pytest.raises(FileFormatError, match="cannot import"):
        read_mesh(tmp_path / "m.3mf")


def test_ascii_stl_reads_and_welds(tmp_path):
    import trimesh

    v, f = _closed_mesh(1)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "a.stl", file_type="stl_ascii")
    v2, f2 = read_mesh(tmp_path / "a.stl", require_closed=True)
    assert len(v2) == len(v) and len(f2) == len(f)


def test_failed_export_leaves_the_old_file(tmp_path, monkeypatch):
    import trimesh

    v, f = _closed_mesh(1)
    target = tmp_path / "m.stl"
    write_mesh(target, v, f)
    before = target.read_bytes()

    def half_then_fail(self, file_obj=None, file_type=None, **kw):
        with open(file_obj, "wb") as fh:
            fh.write(before[:100])
        raise OSError("disk full")

    monkeypatch.setattr(trimesh.Trimesh, "export", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        write_mesh(target, v * 2, f)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.stl"]
