"""The six parameters of a B-Rep solid (build123d Solid/Part or OCP TopoDS_Shape).

Definitions: docs/parameters.md. Exact quantities come from the kernel:
area, centroid and second moment (``BRepGProp.SurfaceProperties_s``), volume
(``BRepGProp.VolumeProperties_s``), extents (``BRepBndLib.AddOptimal_s`` on the
shape placed in its principal frame, no triangulation). Curvature, the
wall-thickness field and the mirror scores are evaluated on dense samples that
lie on the exact surface with exact normals (``paramcad.sampling.sample_solid_exact``);
mirror distances are measured to the fine tessellation (deflection
``config.tessellation_deflection``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from paramcad.errors import GeometryError
from paramcad.measure.definitions import DEFAULT_MEASURE_CONFIG, MeasureConfig, Measurement
from paramcad.measure.mesh import (
    _dense_fields,
    _finish,
    mirror_plane_normals,
    principal_frame,
    resolve_degenerate_axes,
)
from paramcad.sampling import _stack, as_topods, sample_solid_exact, tessellate_faces, weld

__all__ = ["measure_solid", "check_solid", "principal_extents"]


def check_solid(shape: Any) -> Any:
    """The TopoDS_Shape of ``shape`` if it is a valid closed solid, else GeometryError.

    Accepted: a TopoDS_Solid, or a compound / compsolid whose content is solids
    (build123d ``Part``). Checked: at least one solid, ``BRepCheck_Analyzer``
    valid, every edge bounded by two faces (no free edges), positive volume.
    """
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID
    from OCP.TopExp import TopExp, TopExp_Explorer
    from OCP.collections import (
        IndexedDataMap_TopoDS_Shape_List_TopoDS_Shape_TopTools_ShapeMapHasher as EdgeFaceMap,
    )

    s = as_topods(shape)
    exp = TopExp_Explorer(s, TopAbs_SOLID)
    if not exp.More():
        raise GeometryError(f"shape: expected a solid, got a {s.ShapeType().name} without solids")
    if not BRepCheck_Analyzer(s).IsValid():
        raise GeometryError("shape: BRepCheck_Analyzer reports an invalid solid")
    emap = EdgeFaceMap()
    TopExp.MapShapesAndAncestors_s(s, TopAbs_EDGE, TopAbs_FACE, emap)
    from OCP.BRep import BRep_Tool
    from OCP.TopoDS import TopoDS

    free = 0
    for i in range(1, emap.Extent() + 1):
        edge = TopoDS.Edge(emap.FindKey(i))
        if BRep_Tool.Degenerated_s(edge):
            continue
        if emap.FindFromIndex(i).Size() < 2:
            free += 1
    if free:
        raise GeometryError(f"shape: the solid is open ({free} free edges)")
    exp = TopExp_Explorer(s, TopAbs_SHELL)
    if not exp.More():
        raise GeometryError("shape: the solid has no shell")
    return s


def _gprops(s: Any) -> tuple[float, np.ndarray, np.ndarray, float]:
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    g = GProp_GProps()
    BRepGProp.SurfaceProperties_s(s, g)
    area = g.Mass()
    c = g.CentreOfMass()
    centroid = np.array([c.X(), c.Y(), c.Z()])
    mi = g.MatrixOfInertia()  # about the centre of mass: integral (|r|^2 I - r r^T) dA
    inertia = np.array([[mi.Value(i, j) for j in (1, 2, 3)] for i in (1, 2, 3)])
    second = 0.5 * np.trace(inertia) * np.eye(3) - inertia  # integral r r^T dA
    gv = GProp_GProps()
    BRepGProp.VolumeProperties_s(s, gv)
    return float(area), centroid, 0.5 * (second + second.T), float(gv.Mass())


def principal_extents(shape: Any, centroid: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact extents (3,) mm of ``shape`` along ``axes`` (rows) and the bounding
    box (2, 3) in the principal frame (origin at ``centroid``).

    The shape is placed in the frame (a location, no copy) and bounded with
    ``BRepBndLib.AddOptimal_s(useTriangulation=False, useShapeTolerance=False)``.
    """
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib
    from OCP.gp import gp_Trsf
    from OCP.TopLoc import TopLoc_Location

    s = as_topods(shape)
    t = -axes @ centroid
    trsf = gp_Trsf()
    trsf.SetValues(
        *axes[0].tolist(), float(t[0]), *axes[1].tolist(), float(t[1]), *axes[2].tolist(), float(t[2])
    )
    moved = s.Moved(TopLoc_Location(trsf))
    box = Bnd_Box()
    BRepBndLib.AddOptimal_s(moved, box, False, False)
    lo, hi = box.CornerMin(), box.CornerMax()
    bb = np.array([[lo.X(), lo.Y(), lo.Z()], [hi.X(), hi.Y(), hi.Z()]])
    return bb[1] - bb[0], bb


def measure_solid(shape: Any, config: MeasureConfig = DEFAULT_MEASURE_CONFIG) -> Measurement:
    """The six parameters of a closed B-Rep solid.

    shape : build123d Solid / Part, or OCP TopoDS_Shape (a solid or a compound of
        solids). The fine triangulation is stored on the shape (OCCT side effect).
    Returns a :class:`Measurement` (length mm, curvature mm^-1, thickness mm,
    symmetry 0..1, volume cm^3, local_thickness mm, and the frame).
    Raises GeometryError for non-solids, invalid or open solids, non-positive
    volume.
    Cost: ~0.5-1.5 s for a thin-walled part on one core at the default config.
    """
    s = check_solid(shape)
    area, centroid, second, volume = _gprops(s)
    if not volume > 0:
        raise GeometryError(f"shape: volume is {volume:g} mm^3; a solid with positive volume is needed")
    if not area > 0:
        raise GeometryError("shape: surface area is zero")
    evals, axes = principal_frame(second)
    fms = tessellate_faces(s, config.tessellation_deflection, config.tessellation_angular)
    rng = np.random.default_rng(config.seed)
    pts, nrm, kap, tri_index = sample_solid_exact(fms, config.dense_samples, rng)
    v, f, _ = _stack(fms)
    vw, fw, kept = weld(v, f)
    # (widths of the tessellation vertices, which lie on the surface, pick the axes)
    axes = resolve_degenerate_axes(evals, axes, vw, config.degenerate_axis_tol)
    extents, _ = principal_extents(s, centroid, axes)
    # curvature: samples are uniform by area, so the mean is the area-weighted mean
    kap = np.where(np.isfinite(kap), kap, config.curvature_clip)  # undefined (singular) points: clipped
    curvature = float(np.mean(np.minimum(kap, config.curvature_clip)))
    # samples' triangle ids in the welded mesh (a dropped degenerate triangle has no samples)
    remap = np.full(len(f), -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    sample_face = remap[tri_index]
    if (sample_face < 0).any():
        sample_face = np.where(sample_face < 0, 0, sample_face)
    # Cross-check (BRepCheck "valid" does not mean the geometry is right): the
    # tessellation lies within `deflection` of the surface, so its volume can
    # differ from the kernel's by at most ~ area x deflection.
    t = vw[fw]
    v_mesh = float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)
    slack = area * config.tessellation_deflection + 1e-3 * abs(volume)
    if abs(v_mesh - volume) > slack:
        raise GeometryError(
            f"shape: kernel volume {volume:.6g} mm^3 and tessellation volume {v_mesh:.6g} mm^3 differ by "
            f"more than area x deflection ({slack:.3g} mm^3); the solid's faces are inconsistent "
            "(e.g. a failed offset/shell operation)"
        )
    normals = mirror_plane_normals(evals, axes, vw, config.symmetry_axis_tol)
    tau, scores, planes = _dense_fields(
        pts, nrm, sample_face, vw, fw, centroid, axes, extents, area, config, normals
    )
    return _finish(
        curvature=curvature,
        tau=tau,
        scores=scores,
        plane_normals=planes,
        volume_mm3=volume,
        area=area,
        extents=extents,
        centroid=centroid,
        axes=axes,
        config=config,
    )
