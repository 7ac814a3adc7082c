"""Isotropic surface meshes of CAD solids (inputs for tests and benchmarks of the B-Rep stage).

OCCT's ``BRepMesh`` (``paramcad.sampling.tessellate``) meets a chordal
deflection with as few triangles as possible: faces of a box become a few
long slivers, a fillet a fan of strips the length of the part. A mesh from
reconstruction (screened Poisson) is isotropic instead. Two ways to get one
from a solid:

* :func:`gmsh_mesh` (needs ``gmsh``, a test extra): frontal-Delaunay meshing
  with a maximum edge length and a number of elements per 2 pi of curvature;
  vertices lie on the exact surface.
* ``paramcad.sampling.tessellate`` followed by
  :func:`paramcad.brep.mesh.refine_longest_edges`: no extra dependency; the
  refined mesh is the same point set as BRepMesh's (new vertices lie on its
  triangles), so its chordal error is that of the tessellation.

Depth of a facet: a triangle of circumradius R on a surface of radius r lies
up to about R^2 / (2 r) inside it; a fit within 0.05 mm of the mesh needs
this well below 0.05 mm (edge ~ 1.8 mm on r = 30, ~ 0.8 mm on r = 5).
"""

from __future__ import annotations

import os
import tempfile
from typing import Any

import numpy as np

from paramcad.brep.mesh import check_closed_mesh
from paramcad.errors import GeometryError

__all__ = ["gmsh_mesh", "orient_outward"]


def orient_outward(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Consistent outward winding (trimesh ``fix_winding`` + ``fix_inversion``), unused vertices dropped."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False)
    trimesh.repair.fix_winding(m)
    trimesh.repair.fix_inversion(m)
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def gmsh_mesh(
    shape: Any,
    max_size: float,
    curvature_points: int = 0,
    *,
    extend_from_boundary: bool = True,
    algorithm: int = 6,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed outward triangle mesh of a solid by gmsh.

    shape : build123d Shape or OCP TopoDS_Shape (a solid).
    max_size : largest element size, mm.
    curvature_points : elements per 2 pi of curvature (0: off).
    extend_from_boundary : let the sizes of the boundary curves grow into
        the faces (gmsh ``Mesh.MeshSizeExtendFromBoundary``); off keeps large
        flat faces coarse next to small fillets.
    algorithm : gmsh 2D algorithm (6: frontal-Delaunay).
    Returns vertices (V, 3) float64 mm and faces (F, 3) int64, checked closed,
    manifold and outward.
    """
    try:
        import gmsh
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("gmsh_mesh needs gmsh (pip install gmsh; a test extra of paramcad)") from exc
    from OCP.BRepTools import BRepTools

    s = getattr(shape, "wrapped", shape)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "shape.brep")
        if not BRepTools.Write_s(s, path):
            raise GeometryError("gmsh_mesh: could not write the shape as BREP")
        gmsh.initialize(interruptible=False)
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.model.occ.importShapes(path)
            gmsh.model.occ.synchronize()
            gmsh.option.setNumber("Mesh.MeshSizeMax", float(max_size))
            gmsh.option.setNumber("Mesh.MeshSizeMin", 0.2 * float(max_size))
            gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", int(curvature_points))
            gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1 if extend_from_boundary else 0)
            gmsh.option.setNumber("Mesh.Algorithm", int(algorithm))
            gmsh.model.mesh.generate(2)
            tags, xyz, _ = gmsh.model.mesh.getNodes()
            _, nodes = gmsh.model.mesh.getElementsByType(2)
        finally:
            gmsh.finalize()
    v = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[np.asarray(tags, dtype=np.int64)] = np.arange(len(tags))
    f = index[np.asarray(nodes, dtype=np.int64).reshape(-1, 3)]
    v, f = orient_outward(v, f)
    return check_closed_mesh(v, f)
