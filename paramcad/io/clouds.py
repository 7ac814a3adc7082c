"""Point-cloud files: PLY (vertices), NPZ (``points`` [+ ``normals``]), XYZ/TXT.

Every reader returns an ``(n, 3)`` float64 array in mm and rejects files that
are empty, truncated, non-finite or of an unknown extension with a typed
error naming the file (``FileFormatError`` for the container,
``PointCloudError`` for the coordinates). Every write is atomic.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from paramcad.errors import FileFormatError, PointCloudError
from paramcad.io.atomic import atomic_path
from paramcad.metrics import as_points

__all__ = [
    "CLOUD_SUFFIXES",
    "read_point_cloud",
    "read_point_cloud_normals",
    "validate_cloud",
    "write_point_cloud",
]

CLOUD_SUFFIXES: tuple[str, ...] = (".ply", ".npz", ".xyz", ".txt")


def validate_cloud(points: Any, name: str) -> np.ndarray:
    """``points`` as a finite, non-empty ``(n, 3)`` float64 array (mm); PointCloudError otherwise."""
    return as_points(points, name)


def _suffix(path: Path) -> str:
    s = path.suffix.lower()
    if s not in CLOUD_SUFFIXES:
        raise FileFormatError(f"{path}: unknown point-cloud extension {path.suffix!r}; "
                              f"expected one of {', '.join(CLOUD_SUFFIXES)}")
    return s


def write_point_cloud(path: str | Path, points: Any, normals: Any | None = None) -> Path:
    """Write a point cloud as ``.ply`` (binary, float32 x y z [nx ny nz]) or ``.npz``
    (float64 ``points`` [+ ``normals``]) atomically.

    points : (n, 3) float, mm, finite, n >= 1. normals : (n, 3) float or None.
    Raises PointCloudError for bad arrays, FileFormatError for another extension.
    """
    target = Path(path)
    suffix = _suffix(target)
    if suffix not in (".ply", ".npz"):
        raise FileFormatError(f"{target}: write_point_cloud writes .ply or .npz, not {suffix}")
    pts = validate_cloud(points, "points")
    nrm = None
    if normals is not None:
        nrm = validate_cloud(normals, "normals")
        if nrm.shape != pts.shape:
            raise PointCloudError(f"normals: shape {nrm.shape} does not match points {pts.shape}")
    if suffix == ".npz":
        buf = io.BytesIO()
        arrays = {"points": pts} if nrm is None else {"points": pts, "normals": nrm}
        np.savez_compressed(buf, **arrays)
        data = buf.getvalue()
    else:
        data = _ply_bytes(pts, nrm)
    with atomic_path(target, suffix=suffix) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return target


def _ply_bytes(pts: np.ndarray, nrm: np.ndarray | None) -> bytes:
    props = ["x", "y", "z"] + ([] if nrm is None else ["nx", "ny", "nz"])
    header = ["ply", "format binary_little_endian 1.0", "comment paramcad point cloud, mm",
              f"element vertex {len(pts)}", *[f"property float {p}" for p in props], "end_header"]
    body = pts if nrm is None else np.hstack([pts, nrm])
    return ("\n".join(header) + "\n").encode("ascii") + body.astype("<f4").tobytes()


def read_point_cloud(path: str | Path) -> np.ndarray:
    """Read the points of a ``.ply`` (its vertices; a mesh PLY gives its vertices),
    ``.npz`` (array ``points``) or ``.xyz``/``.txt`` (three leading numeric columns).

    Returns (n, 3) float64, mm. Raises FileFormatError for a missing, empty,
    truncated or unreadable file or an unknown extension; PointCloudError for
    no points or NaN/infinite coordinates.
    """
    return _read(Path(path))[0]


def read_point_cloud_normals(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Like :func:`read_point_cloud`, plus the normals (n, 3) when the file has them, else None."""
    return _read(Path(path))


def _read(p: Path) -> tuple[np.ndarray, np.ndarray | None]:
    suffix = _suffix(p)
    if not p.is_file():
        raise FileFormatError(f"{p}: no such file")
    if p.stat().st_size == 0:
        raise FileFormatError(f"{p}: empty file")
    if suffix == ".npz":
        pts, nrm = _read_npz(p)
    elif suffix == ".ply":
        pts, nrm = _read_ply(p)
    else:
        pts, nrm = _read_xyz(p), None
    pts = validate_cloud(pts, str(p))
    if nrm is not None:
        nrm = np.asarray(nrm, dtype=np.float64)
        if nrm.shape != pts.shape or not np.isfinite(nrm).all():
            nrm = None
    return pts, nrm


def _read_npz(p: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        with np.load(p, allow_pickle=False) as data:
            if "points" not in data.files:
                raise FileFormatError(f"{p}: NPZ has no 'points' array (has {', '.join(data.files) or 'none'})")
            pts = np.array(data["points"])
            nrm = np.array(data["normals"]) if "normals" in data.files else None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise FileFormatError(f"{p}: not a readable NPZ file ({exc})") from None
    return pts, nrm


def _read_ply(p: Path) -> tuple[np.ndarray, np.ndarray | None]:
    import trimesh

    head = p.read_bytes()[:4]
    if head != b"ply\n" and head != b"ply\r":
        raise FileFormatError(f"{p}: not a PLY file (no 'ply' magic line)")
    try:
        obj = trimesh.load(p, file_type="ply", process=False)
    except Exception as exc:  # trimesh raises many types (ValueError, IndexError, struct.error, ...)
        raise FileFormatError(f"{p}: truncated or malformed PLY ({type(exc).__name__}: {exc})") from None
    verts = getattr(obj, "vertices", None)
    if verts is None or len(verts) == 0:
        raise PointCloudError(f"{p}: the PLY holds no vertices")
    nrm = None
    attrs = getattr(obj, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
    names = getattr(getattr(attrs, "dtype", None), "names", None) or (list(attrs) if isinstance(attrs, dict) else [])
    if all(k in names for k in ("nx", "ny", "nz")):
        nrm = np.stack([np.asarray(attrs[k], dtype=np.float64).ravel() for k in ("nx", "ny", "nz")], axis=1)
    return np.asarray(verts, dtype=np.float64), nrm


def _read_xyz(p: Path) -> np.ndarray:
    rows: list[list[float]] = []
    with open(p, "r", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            words = line.replace(",", " ").split()
            if not words or words[0].startswith("#"):
                continue
            if len(words) < 3:
                raise FileFormatError(f"{p}:{lineno}: expected at least 3 numbers, got {len(words)} "
                                      "(truncated line?)")
            try:
                rows.append([float(w) for w in words[:3]])
            except ValueError:
                raise FileFormatError(f"{p}:{lineno}: not numeric: {line.strip()[:60]!r}") from None
    if not rows:
        raise PointCloudError(f"{p}: no points in the file")
    return np.array(rows, dtype=np.float64)
