"""Does the solid survive a STEP file? Write it, read it back, find the faces that break.

A tolerant solid (edge tolerances up to ~1 mm where a patch misses its border
curve) can be BRepCheck-valid in memory and invalid once OCCT's STEP reader has
healed it at the file's length uncertainty: the reader makes edges shorter than
the uncertainty degenerate and projects again the pcurves that lie further than
it from their 3D curve (a 2,048-point radome: two 0.02 mm edges of one face; a
motor can: a sliver face whose new pcurves cross, at every uncertainty from
1e-4 to 1.5 mm). :func:`step_round_trip` tries the uncertainties that
:func:`paramcad.io.step.write_step` tries, and where none reads back valid
returns the broken faces' centroids, which :func:`patches_at` maps back to
patches for a repair round. Where the solid is invalid in memory but reads
back valid (the reader's healing mends it: a 2,048-point device shell and
bracket, session 13), :func:`healed_solid` makes the read-back solid the
result, its faces matched to the patches by order and surface.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from paramcad.brep.assemble import BuiltSolid
from paramcad.brep.mesh import MeshTopology

__all__ = ["RoundTrip", "step_round_trip", "patches_at", "healed_solid", "misoriented_faces"]


@dataclass(frozen=True)
class RoundTrip:
    """valid : the first file that reads back BRepCheck-valid was found.
    uncertainty : its length uncertainty, mm (None: OCCT's own choice, or none valid).
    broken_centroids : (k, 3) float, mm: centroids of the read-back faces BRepCheck
    rejects at the first uncertainty, or where none is, of the faces whose shell
    orientation is broken (:func:`misoriented_faces`); empty when ``valid``.
    solid : the ``TopoDS_Solid`` read back valid (None when not ``valid``, or when the
    file held more than one solid)."""

    valid: bool
    uncertainty: float | None
    broken_centroids: np.ndarray
    solid: Any = None


def _centroid(face: Any) -> tuple[float, float, float]:
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    g = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, g)
    c = g.CentreOfMass()
    return c.X(), c.Y(), c.Z()


def misoriented_faces(shape: Any) -> list[int]:
    """Indices (exploration order) of the faces of ``shape`` that meet a neighbour along an
    edge both use in the same direction, or that own an edge no other face uses: the
    shell's orientation is broken there (``BRepCheck_Shell``: BadOrientationOfSubshape).

    A 2,048-point radome read back (session 14) with every face valid and the solid
    invalid: the reader had cut one face's wire into 3 loops, 2 of whose edges then ran
    the same way as in their neighbours."""
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp, TopExp_Explorer
    from OCP.TopoDS import TopoDS
    from OCP.collections import IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher as ShapeMap

    emap = ShapeMap()
    TopExp.MapShapes_s(shape, TopAbs_EDGE, emap)
    uses: dict[int, list[tuple[int, int]]] = {}
    for i, face in enumerate(_subshapes(shape)):
        exp = TopExp_Explorer(face, TopAbs_EDGE)  # edge orientations composed with the face's
        while exp.More():
            edge = TopoDS.Edge(exp.Current())
            if not BRep_Tool.Degenerated_s(edge):
                uses.setdefault(emap.FindIndex(edge), []).append((i, int(edge.Orientation())))
            exp.Next()
    bad: set[int] = set()
    for u in uses.values():
        if len(u) == 1 or (len(u) == 2 and u[0][0] != u[1][0] and u[0][1] == u[1][1]):
            bad.update(i for i, _ in u)
    return sorted(bad)


def _broken_centroids(shape: Any) -> np.ndarray:
    """(k, 3) centroids of the faces BRepCheck rejects, else of the :func:`misoriented_faces`."""
    from OCP.BRepCheck import BRepCheck_Analyzer

    faces = _subshapes(shape)
    out = [_centroid(f) for f in faces if not BRepCheck_Analyzer(f).IsValid()]
    if not out:
        out = [_centroid(faces[i]) for i in misoriented_faces(shape)]
    return np.asarray(out, dtype=np.float64).reshape(-1, 3)


def _subshapes(shape: Any, solids: bool = False) -> list[Any]:
    """The faces (or solids) of ``shape`` in exploration order, cast to their TopoDS type."""
    from OCP.TopAbs import TopAbs_FACE, TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    cast = TopoDS.Solid if solids else TopoDS.Face
    out = []
    exp = TopExp_Explorer(shape, TopAbs_SOLID if solids else TopAbs_FACE)
    while exp.More():
        out.append(cast(exp.Current()))
        exp.Next()
    return out


def step_round_trip(solid: Any) -> RoundTrip:
    """Write ``solid`` to a temporary STEP file at each of ``STEP_UNCERTAINTIES``
    and read it back with OCCT's reader, until one reads back BRepCheck-valid."""
    from paramcad.io.step import STEP_UNCERTAINTIES, write_step, write_until_valid

    with tempfile.TemporaryDirectory(prefix="paramcad-roundtrip-") as tmp:
        path = Path(tmp) / "solid.step"
        tries = write_until_valid(lambda u: write_step(solid, path, uncertainty=u, verify=False), path,
                                  STEP_UNCERTAINTIES)
    last = tries[-1]
    if last.valid:
        solids = _subshapes(last.shape, solids=True)
        return RoundTrip(True, last.uncertainty, np.zeros((0, 3)), solids[0] if len(solids) == 1 else None)
    first = next((t.shape for t in tries if t.shape is not None), None)  # no solid came back: nothing to point at
    return RoundTrip(False, None, np.zeros((0, 3)) if first is None else _broken_centroids(first))


def healed_solid(built: BuiltSolid, solid: Any, atol: float = 1e-6) -> BuiltSolid | None:
    """``built`` with the solid read back from STEP (``solid``) in its place: its faces
    in patch order, their surfaces, and all its edges (the reader may merge or drop
    edges, so they are no longer one per border).

    The reader keeps the faces in the order written and their surfaces (poles, knots,
    placements): face i is patch i when its surface point at the middle of its parameter
    range lies within ``atol`` mm of patch i's surface (at the same parameters, else by
    projection: a plane or cylinder read back may be parametrised another way). None
    when the face counts differ or a face does not match (nothing is guessed)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepTools import BRepTools
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp
    from OCP.TopoDS import TopoDS
    from OCP.collections import IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher as ShapeMap

    faces = _subshapes(solid)
    if len(faces) != len(built.faces):
        return None
    surfaces = []
    for new, old in zip(faces, built.faces):
        s_new, s_old = BRep_Tool.Surface_s(new), BRep_Tool.Surface_s(old)
        u0, u1, v0, v1 = BRepTools.UVBounds_s(new)
        u, v = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        p = s_new.Value(u, v)
        if p.Distance(s_old.Value(u, v)) > atol:
            proj = GeomAPI_ProjectPointOnSurf(p, s_old)
            if proj.NbPoints() == 0 or proj.LowerDistance() > atol:
                return None
        surfaces.append(s_new)
    emap = ShapeMap()
    TopExp.MapShapes_s(solid, TopAbs_EDGE, emap)
    edges = tuple(TopoDS.Edge(emap.FindKey(i)) for i in range(1, emap.Extent() + 1))
    tols = np.array([BRep_Tool.Tolerance_s(e) for e in edges])
    return BuiltSolid(solid, tuple(faces), tuple(surfaces), edges, float(tols.max(initial=0.0)), tols)


def patches_at(points: np.ndarray, topo: MeshTopology, labels: np.ndarray) -> np.ndarray:
    """The patches of the mesh triangles nearest to ``points`` ((k, 3), mm), sorted, unique."""
    from scipy.spatial import cKDTree

    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    centroids = topo.vertices[topo.faces].mean(axis=1)
    _, nearest = cKDTree(centroids).query(np.asarray(points, dtype=np.float64))
    return np.unique(np.asarray(labels)[nearest]).astype(np.int64)
