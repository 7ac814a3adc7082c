"""Triangle-mesh files: STL, PLY and 3MF export; STL and PLY import.

Meshes go through trimesh with ``process=False`` (its default merge turns
Poisson's zero-length edges into non-manifold ones; ../shared/notes). Every
write is atomic (``paramcad.io.atomic``); readers raise ``FileFormatError``
for missing, empty, truncated or malformed files and, with
``require_closed=True``, ``GeometryError`` for an open mesh. Bad arrays
(empty, non-finite, out-of-range indices) raise ``PointCloudError``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from paramcad.errors import FileFormatError, GeometryError
from paramcad.io.atomic import atomic_path
from paramcad.sampling import _check_mesh_arrays

__all__ = ["MESH_EXPORT_SUFFIXES", "MESH_IMPORT_SUFFIXES", "read_mesh", "threemf_bytes", "write_mesh"]

MESH_EXPORT_SUFFIXES: tuple[str, ...] = (".stl", ".ply", ".3mf")
MESH_IMPORT_SUFFIXES: tuple[str, ...] = (".stl", ".ply")


def _mesh_arrays(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 and (F, 3) int64 arrays; PointCloudError for empty, non-finite or bad indices."""
    return _check_mesh_arrays(vertices, faces)


def _is_closed(faces: np.ndarray) -> bool:
    """Every undirected edge in exactly two faces, and every directed edge once (oriented)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed = np.unique(e, axis=0, return_counts=True)[1]
    undirected = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)[1]
    return bool((directed == 1).all() and (undirected == 2).all())


_3MF_TYPES = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">'
    '<Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>'
    '<Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>'
    "</Types>"
)
_3MF_RELS = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">'
    '<Relationship Target="/3D/3dmodel.model" Id="rel0" '
    'Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>'
    "</Relationships>"
)


def threemf_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """A 3MF package (3MF core spec 1.x: OPC zip with one mesh object, unit mm).

    Written here rather than by trimesh, whose 3MF exporter needs lxml.
    vertices : (V, 3) float64, mm. faces : (F, 3) int64, outward (counter-clockwise).
    """
    import io
    import zipfile

    vx = "".join(f'<vertex x="{x:.9g}" y="{y:.9g}" z="{z:.9g}"/>' for x, y, z in vertices.tolist())
    tx = "".join(f'<triangle v1="{a}" v2="{b}" v3="{c}"/>' for a, b, c in faces.tolist())
    model = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<model unit="millimeter" xml:lang="en-US" '
        'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">'
        f'<resources><object id="1" type="model"><mesh><vertices>{vx}</vertices>'
        f'<triangles>{tx}</triangles></mesh></object></resources>'
        '<build><item objectid="1"/></build></model>'
    )
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("[Content_Types].xml", _3MF_TYPES)
        z.writestr("_rels/.rels", _3MF_RELS)
        z.writestr("3D/3dmodel.model", model)
    return buf.getvalue()


def write_mesh(path: str | Path, vertices: Any, faces: Any, require_closed: bool = False) -> Path:
    """Write a triangle mesh as binary STL, binary PLY or 3MF (by extension), atomically.

    vertices : (V, 3) float, mm. faces : (F, 3) int, outward winding.
    require_closed : raise GeometryError unless every edge is shared by exactly
    two consistently oriented faces.
    """
    import trimesh

    target = Path(path)
    suffix = target.suffix.lower()
    if suffix not in MESH_EXPORT_SUFFIXES:
        raise FileFormatError(f"{target}: unknown mesh extension {target.suffix!r}; "
                              f"expected one of {', '.join(MESH_EXPORT_SUFFIXES)}")
    v, f = _mesh_arrays(vertices, faces)
    if require_closed and not _is_closed(f):
        raise GeometryError(f"{target}: the mesh is not closed (some edge is not shared by "
                            "exactly two consistently oriented faces)")
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    with atomic_path(target, suffix=suffix) as tmp:
        if suffix == ".3mf":
            tmp.write_bytes(threemf_bytes(v, f))
        else:
            mesh.export(tmp, file_type=suffix[1:])
    return target


def read_mesh(path: str | Path, require_closed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Read an STL (binary or ASCII) or PLY triangle mesh without any merging.

    Returns vertices (V, 3) float64 mm and faces (F, 3) int64. STL has no shared
    vertices: its corners are welded by exact coordinate equality only, so a
    closed mesh written by :func:`write_mesh` reads back closed.
    Raises FileFormatError for a missing, empty, truncated, malformed or
    face-less file; GeometryError (``require_closed``) for an open mesh.
    """
    import trimesh

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in MESH_IMPORT_SUFFIXES:
        raise FileFormatError(f"{p}: cannot import meshes from {p.suffix!r}; "
                              f"expected one of {', '.join(MESH_IMPORT_SUFFIXES)}")
    if not p.is_file():
        raise FileFormatError(f"{p}: no such file")
    size = p.stat().st_size
    if size == 0:
        raise FileFormatError(f"{p}: empty file")
    if suffix == ".stl":
        _check_stl_size(p, size)
    try:
        mesh = trimesh.load(p, file_type=suffix[1:], process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for bad bytes
        raise FileFormatError(f"{p}: truncated or malformed {suffix[1:].upper()} "
                              f"({type(exc).__name__}: {exc})") from None
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(f) == 0 or len(v) == 0:
        raise FileFormatError(f"{p}: the file holds no triangles")
    if not np.isfinite(v).all():
        raise FileFormatError(f"{p}: vertices with NaN or infinite coordinates")
    if suffix == ".stl":
        v, inverse = np.unique(v, axis=0, return_inverse=True)
        f = inverse.reshape(-1)[f]
    if require_closed and not _is_closed(f):
        raise GeometryError(f"{p}: the mesh is not closed (some edge is not shared by exactly "
                            "two consistently oriented faces)")
    return v, f


def _check_stl_size(p: Path, size: int) -> None:
    """A binary STL must be exactly 84 + 50 n bytes for the n its header announces."""
    with open(p, "rb") as fh:
        head = fh.read(84)
    if head[:5].lower() == b"solid" and b"facet" in p.read_bytes()[:1000]:
        return  # ASCII STL: trimesh's parser reports truncation itself
    if len(head) < 84:
        raise FileFormatError(f"{p}: truncated binary STL ({size} bytes, the header alone needs 84)")
    n = int(np.frombuffer(head[80:84], dtype="<u4")[0])
    if size != 84 + 50 * n:
        raise FileFormatError(f"{p}: truncated or malformed binary STL: header announces {n} triangles "
                              f"({84 + 50 * n} bytes), the file has {size}")
