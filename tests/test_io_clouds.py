"""Point-cloud files: round trips, bad files, atomic writes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from paramcad.errors import FileFormatError, PointCloudError
from paramcad.io.clouds import read_point_cloud, read_point_cloud_normals, write_point_cloud


def _cloud(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=30.0, size=(n, 3))
    return p, p / np.linalg.norm(p, axis=1, keepdims=True)


finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


@settings(max_examples=15, deadline=None)
@given(pts=arrays(np.float64, st.tuples(st.integers(1, 40), st.just(3)), elements=finite),
       suffix=st.sampled_from([".ply", ".npz"]))
def test_round_trip_keeps_the_points(tmp_path_factory, pts, suffix):
    path = tmp_path_factory.mktemp("c") / f"cloud{suffix}"
    write_point_cloud(path, pts)
    back = read_point_cloud(path)
    assert back.shape == pts.shape and back.dtype == np.float64
    # PLY stores float32: relative error of one float32 rounding
    tol = 0.0 if suffix == ".npz" else 1e-6 * (np.abs(pts).max() + 1e-30)
    assert np.abs(back - pts).max() <= tol


@pytest.mark.parametrize("suffix", [".ply", ".npz"])
def test_normals_round_trip(tmp_path, suffix):
    p, n = _cloud()
    write_point_cloud(tmp_path / f"c{suffix}", p, n)
    q, m = read_point_cloud_normals(tmp_path / f"c{suffix}")
    assert m is not None and np.abs(m - n).max() < 1e-6 and np.abs(q - p).max() < 1e-4
    write_point_cloud(tmp_path / f"d{suffix}", p)
    assert read_point_cloud_normals(tmp_path / f"d{suffix}")[1] is None


def test_xyz_and_txt(tmp_path):
    p, _ = _cloud(50)
    (tmp_path / "c.xyz").write_text("# x y z\n" + "\n".join(" ".join(f"{x:.17g}" for x in r) for r in p) + "\n")
    assert np.array_equal(read_point_cloud(tmp_path / "c.xyz"), p)
    (tmp_path / "c.txt").write_text("\n".join(",".join(f"{x:.17g}" for x in r) + ",0.5" for r in p))
    assert np.array_equal(read_point_cloud(tmp_path / "c.txt"), p)


def test_mesh_ply_reads_as_its_vertices(tmp_path):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    mesh.export(tmp_path / "m.ply")
    got = read_point_cloud(tmp_path / "m.ply")
    assert np.allclose(got, mesh.vertices, atol=1e-5)


def test_bad_files_raise_typed_errors(tmp_path):
    p, n = _cloud()
    with pytest.raises(FileFormatError, match="no such file"):
        read_point_cloud(tmp_path / "missing.ply")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(FileFormatError, match="empty"):
        read_point_cloud(tmp_path / "empty.ply")
    with pytest.raises(FileFormatError, match="extension"):
        read_point_cloud(tmp_path / "cloud.obj2")
    write_point_cloud(tmp_path / "full.ply", p, n)
    data = (tmp_path / "full.ply").read_bytes()
    (tmp_path / "trunc.ply").write_bytes(data[: len(data) - 37])
    with pytest.raises(FileFormatError, match="truncated"):
        read_point_cloud(tmp_path / "trunc.ply")
    (tmp_path / "notply.ply").write_bytes(b"solid x\nendsolid\n")
    with pytest.raises(FileFormatError, match="not a PLY"):
        read_point_cloud(tmp_path / "notply.ply")
    write_point_cloud(tmp_path / "full.npz", p)
    raw = (tmp_path / "full.npz").read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(FileFormatError):
        read_point_cloud(tmp_path / "trunc.npz")
    np.savez(tmp_path / "other.npz", xyz=p)
    with pytest.raises(FileFormatError, match="'points'"):
        read_point_cloud(tmp_path / "other.npz")
    (tmp_path / "short.xyz").write_text("1 2 3\n4 5\n")
    with pytest.raises(FileFormatError, match="truncated"):
        read_point_cloud(tmp_path / "short.xyz")
    (tmp_path / "comments.xyz").write_text("# nothing\n\n")
    with pytest.raises(PointCloudError, match="no points"):
        read_point_cloud(tmp_path / "comments.xyz")


def test_nan_coordinates_are_rejected_on_read_and_write(tmp_path):
    p, _ = _cloud(20)
    (tmp_path / "nan.xyz").write_text("1 2 3\nnan 0 0\n")
    with pytest.raises(PointCloudError, match="not finite"):
        read_point_cloud(tmp_path / "nan.xyz")
    bad = p.copy()
    bad[3, 1] = np.nan
    np.savez(tmp_path / "nan.npz", points=bad)
    with pytest.raises(PointCloudError, match="not finite"):
        read_point_cloud(tmp_path / "nan.npz")
    for suffix in (".ply", ".npz"):
        with pytest.raises(PointCloudError):
            write_point_cloud(tmp_path / f"w{suffix}", bad)
        with pytest.raises(PointCloudError):
            write_point_cloud(tmp_path / f"w{suffix}", np.zeros((0, 3)))
        with pytest.raises(PointCloudError):
            write_point_cloud(tmp_path / f"w{suffix}", p, p[:5])
        assert not (tmp_path / f"w{suffix}").exists()
    with pytest.raises(FileFormatError):
        write_point_cloud(tmp_path / "w.xyz", p)


def test_failed_write_leaves_old_file_and_no_temp(tmp_path, monkeypatch):
    import builtins

    import paramcad.io.clouds as clouds

    p, _ = _cloud(30)
    for target in (tmp_path / "c.ply", tmp_path / "c.npz"):
        write_point_cloud(target, p)
        before = target.read_bytes()

        class HalfWriter:
            def __init__(self, path, mode):
                self.fh = builtins.open(path, mode)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self.fh.close()

            def write(self, data):
                self.fh.write(data[: len(data) // 2])
                self.fh.flush()
                raise OSError("disk full")

        monkeypatch.setattr(clouds, "open", HalfWriter, raising=False)
        with pytest.raises(OSError, match="disk full"):
            write_point_cloud(target, p * 2)
        monkeypatch.undo()
        assert target.read_bytes() == before
        assert np.array_equal(read_point_cloud(target), p) or target.suffix == ".ply"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.npz", "c.ply"]
