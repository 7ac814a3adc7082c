"""Small build123d / OCP helpers shared by the part families (mm, degrees).

Profiles are closed polygons in a plane whose corners may be blended with a
tangent arc (G1) or a quintic Bezier whose end curvature is zero (G2 with the
adjoining straight edges); solids come from extruding or revolving them.
Booleans take every tool in one call, run single-threaded (the results are
then reproducible bit for bit) and ``finish`` returns exactly one valid solid
or raises :class:`paramcad.errors.GeometryError`.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable, Literal, Sequence

import numpy as np
from build123d import Axis, Edge, Face, Plane, Solid, Wire
from OCP.BRepAlgoAPI import BRepAlgoAPI_BooleanOperation, BRepAlgoAPI_Cut, BRepAlgoAPI_Fuse
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.collections import List_TopoDS_Shape
from OCP.gp import gp_Ax1, gp_Dir, gp_Pnt, gp_Trsf, gp_Vec
from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain
from OCP.TopAbs import TopAbs_SOLID
from OCP.TopExp import TopExp_Explorer
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import TopoDS, TopoDS_Shape

from generators.base import G2_SETBACK
from paramcad.errors import GeometryError

__all__ = [
    "Point2",
    "box",
    "cylinder",
    "translated",
    "rotated_z",
    "polar_copies",
    "placed",
    "polyline_edges",
    "profile_face",
    "rounded_rect_face",
    "offset_curve",
    "spline_edge",
    "bezier_edge",
    "arc_edge",
    "quarter_ellipse_edge",
    "line_edge",
    "face_from_edges",
    "revolve_z",
    "extrude",
    "prism_xy",
    "fuse",
    "cut",
    "edges_where",
    "fillet",
    "chamfer",
    "finish",
]

Point2 = tuple[float, float]
PlaneName = Literal["XY", "XZ"]


def _to3(p: Point2, plane: PlaneName) -> tuple[float, float, float]:
    u, v = float(p[0]), float(p[1])
    return (u, v, 0.0) if plane == "XY" else (u, 0.0, v)


def box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> Solid:
    """Axis-aligned box spanning [x0, x1] x [y0, y1] x [z0, z1], mm."""
    if not (x1 > x0 and y1 > y0 and z1 > z0):
        raise GeometryError(f"empty box [{x0}, {x1}] x [{y0}, {y1}] x [{z0}, {z1}]")
    return Solid.make_box(x1 - x0, y1 - y0, z1 - z0, Plane(origin=(x0, y0, z0)))


def cylinder(radius: float, start: Sequence[float], end: Sequence[float]) -> Solid:
    """Solid cylinder of ``radius`` (mm) whose axis runs from ``start`` to ``end`` (mm)."""
    a, b = np.asarray(start, float), np.asarray(end, float)
    axis = b - a
    height = float(np.linalg.norm(axis))
    if radius <= 0 or height <= 0:
        raise GeometryError(f"degenerate cylinder r={radius}, h={height}")
    plane = Plane(origin=tuple(a), z_dir=tuple(axis / height))
    return Solid.make_cylinder(radius, height, plane)


def _moved(shape: Solid, trsf: gp_Trsf) -> Solid:
    return Solid(TopoDS.Solid(shape.wrapped.Moved(TopLoc_Location(trsf))))


def translated(shape: Solid, offset: Sequence[float]) -> Solid:
    """``shape`` moved by ``offset`` (mm; shares its geometry)."""
    trsf = gp_Trsf()
    trsf.SetTranslation(gp_Vec(*(float(c) for c in offset)))
    return _moved(shape, trsf)


def rotated_z(shape: Solid, degrees: float) -> Solid:
    """``shape`` turned by ``degrees`` about the z axis (shares its geometry)."""
    trsf = gp_Trsf()
    trsf.SetRotation(gp_Ax1(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1)), math.radians(degrees))
    return _moved(shape, trsf)


def polar_copies(shape: Solid, count: int, start_deg: float = 0.0) -> list[Solid]:
    """``count`` copies of ``shape`` evenly spaced about z, the first at ``start_deg``."""
    return [rotated_z(shape, start_deg + 360.0 * k / count) for k in range(count)]


def _corner_edges(
    prev: np.ndarray, vertex: np.ndarray, nxt: np.ndarray, radius: float, g2: bool
) -> tuple[float, list[np.ndarray]]:
    """Setback (mm) of one blended corner and its 2D points: the six Bezier
    control points (G2) or start, mid and end of the arc (G1)."""
    u_in = (vertex - prev) / np.linalg.norm(vertex - prev)
    u_out = (nxt - vertex) / np.linalg.norm(nxt - vertex)
    turn = math.acos(float(np.clip(np.dot(u_in, u_out), -1.0, 1.0)))
    if turn < 1e-9 or turn > math.pi - 1e-6:
        raise GeometryError(f"corner at {tuple(vertex)} cannot be blended (turn {math.degrees(turn):.3g} deg)")
    setback = radius * math.tan(turn / 2.0) * (G2_SETBACK if g2 else 1.0)
    if g2:
        pts = [vertex - u_in * setback * f for f in (1.0, 2 / 3, 1 / 3)]
        pts += [vertex + u_out * setback * f for f in (1 / 3, 2 / 3, 1.0)]
        return setback, pts
    bisector = (u_out - u_in) / np.linalg.norm(u_out - u_in)
    centre = vertex + bisector * radius / math.cos(turn / 2.0)
    return setback, [vertex - u_in * setback, centre - bisector * radius, vertex + u_out * setback]


def polyline_edges(
    points: Sequence[Point2],
    radii: Sequence[float] | None = None,
    g2: bool | Sequence[bool] = False,
    plane: PlaneName = "XZ",
    closed: bool = True,
) -> list[Edge]:
    """Edges of a polyline whose corners are blended, in order.

    points : (n, 2) float, mm, vertices in order (a closed polygon is not
        repeated at the end); in plane "XZ" (u, v) -> (u, 0, v), in "XY" -> (u, v, 0).
    radii : (n,) float, mm, blend radius per vertex (0 = sharp corner); the end
        vertices of an open polyline are never blended.
    g2 : per vertex (or for all): quintic curvature-continuous blend instead of an arc.
    Raises GeometryError when two blends on one edge overlap.
    """
    pts = [np.asarray(p, float) for p in points]
    n = len(pts)
    radii = [0.0] * n if radii is None else list(radii)
    kinds = [bool(g2)] * n if isinstance(g2, bool) else list(g2)
    starts, ends, setbacks = list(pts), list(pts), [0.0] * n
    blends: list[Edge | None] = [None] * n
    for i in range(n) if closed else range(1, n - 1):
        if radii[i] <= 0:
            continue
        setbacks[i], ctrl = _corner_edges(pts[i - 1], pts[i], pts[(i + 1) % n], radii[i], kinds[i])
        c3 = [_to3(c, plane) for c in ctrl]
        blends[i] = Edge.make_bezier(*c3) if kinds[i] else Edge.make_three_point_arc(*c3)
        starts[i], ends[i] = ctrl[0], ctrl[-1]
    edges: list[Edge] = []
    for i in range(n if closed else n - 1):
        j = (i + 1) % n
        length = float(np.linalg.norm(pts[j] - pts[i]))
        if setbacks[i] + setbacks[j] > length - 1e-3:
            raise GeometryError(
                f"blends at {tuple(pts[i])} and {tuple(pts[j])} overlap "
                f"({setbacks[i]:.3g} + {setbacks[j]:.3g} mm on a {length:.3g} mm edge)"
            )
        if blends[i] is not None:
            edges.append(blends[i])
        edges.append(Edge.make_line(_to3(ends[i], plane), _to3(starts[j], plane)))
    return edges


def profile_face(
    points: Sequence[Point2],
    radii: Sequence[float] | None = None,
    g2: bool | Sequence[bool] = False,
    plane: PlaneName = "XZ",
) -> Face:
    """Planar face of a closed polygon with blended corners (see ``polyline_edges``)."""
    return Face(Wire(polyline_edges(points, radii, g2, plane, closed=True)))


def rounded_rect_face(
    half_x: float, half_y: float, radius: float, centre: Point2 = (0.0, 0.0)
) -> Face:
    """XY face of a rectangle (half sizes, mm) with corner arcs of ``radius`` (mm).

    ``radius`` equal to the smaller half size gives an obround (stadium).
    """
    cx, cy = centre
    x0, x1, y0, y1 = cx - half_x, cx + half_x, cy - half_y, cy + half_y
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    if radius < min(half_x, half_y) - 1e-3:
        return profile_face(corners, [radius] * 4, plane="XY")
    if abs(radius - min(half_x, half_y)) > 1e-3:
        raise GeometryError(f"corner radius {radius:g} exceeds the half size {min(half_x, half_y):g}")
    r, long_x = min(half_x, half_y), half_x >= half_y
    d = (half_x if long_x else half_y) - r
    ax = np.array([1.0, 0.0]) if long_x else np.array([0.0, 1.0])
    side = np.array([-ax[1], ax[0]])
    c = np.array([cx, cy])
    a0, a1 = c - ax * d, c + ax * d
    pts = [a0 - side * r, a1 - side * r, a1 + side * r, a0 + side * r]
    tip1, tip0 = a1 + ax * r, a0 - ax * r
    return face_from_edges(
        [
            line_edge(pts[0], pts[1], "XY"),
            arc_edge(pts[1], tip1, pts[2], "XY"),
            line_edge(pts[2], pts[3], "XY"),
            arc_edge(pts[3], tip0, pts[0], "XY"),
        ]
    )


def placed(solid: Solid, origin: Sequence[float], x_dir: Sequence[float], z_dir: Sequence[float]) -> Solid:
    """``solid`` moved so that the global origin, x and z axes land on
    ``origin`` (mm), ``x_dir`` and ``z_dir`` (shares its geometry)."""
    plane = Plane(origin=tuple(origin), x_dir=tuple(x_dir), z_dir=tuple(z_dir))
    return Solid(TopoDS.Solid(solid.wrapped.Moved(plane.location.wrapped)))


def offset_curve(curve: Callable[[float], Point2], distance: float, count: int) -> list[Point2]:
    """Offset of a plane curve, sampled at ``count`` even parameter steps.

    curve : s in [0, 1] -> (u, v), mm.
    distance : mm, along the normal obtained by turning the tangent by -90
        degrees (the right-hand side when walking along the curve); tangents
        are central differences of ``curve``.
    """
    h = 1e-6
    out = []
    for s in np.linspace(0.0, 1.0, count):
        p = np.asarray(curve(s), float)
        d = np.asarray(curve(min(s + h, 1.0)), float) - np.asarray(curve(max(s - h, 0.0)), float)
        t = d / np.linalg.norm(d)
        out.append((float(p[0] + distance * t[1]), float(p[1] - distance * t[0])))
    return out


def spline_edge(
    points: Sequence[Point2], start_tangent: Point2, end_tangent: Point2, plane: PlaneName = "XZ"
) -> Edge:
    """Interpolating B-spline through ``points`` (mm) with the given end directions."""
    return Edge.make_spline(
        [_to3(p, plane) for p in points],
        tangents=[_to3(start_tangent, plane), _to3(end_tangent, plane)],
    )


def bezier_edge(control: Sequence[Point2], plane: PlaneName = "XZ") -> Edge:
    """Bezier curve with the given control points (mm)."""
    return Edge.make_bezier(*[_to3(c, plane) for c in control])


def quarter_ellipse_edge(centre: Point2, semi_u: float, semi_v: float) -> Edge:
    """Exact XZ-plane elliptical arc from (u0 + semi_u, v0) to (u0, v0 + semi_v), mm."""
    plane = Plane(origin=_to3(centre, "XZ"), x_dir=(1.0, 0.0, 0.0), z_dir=(0.0, -1.0, 0.0))
    return Edge.make_ellipse(semi_u, semi_v, plane, 0.0, 90.0)


def arc_edge(a: Point2, mid: Point2, b: Point2, plane: PlaneName = "XZ") -> Edge:
    """Circular arc from ``a`` through ``mid`` to ``b`` (mm)."""
    return Edge.make_three_point_arc(_to3(a, plane), _to3(mid, plane), _to3(b, plane))


def line_edge(a: Point2, b: Point2, plane: PlaneName = "XZ") -> Edge:
    """Straight edge from ``a`` to ``b`` (mm)."""
    return Edge.make_line(_to3(a, plane), _to3(b, plane))


def face_from_edges(edges: Iterable[Edge]) -> Face:
    """Planar face bounded by edges given in order, end to end."""
    return Face(Wire(list(edges)))


def revolve_z(face: Face, degrees: float = 360.0) -> Solid:
    """Revolution of an XZ-plane face (x >= 0) about the z axis; a partial
    revolution is centred on the XZ plane."""
    if degrees >= 360.0:
        return Solid.revolve(face, 360.0, Axis.Z)
    return rotated_z(Solid.revolve(face, degrees, Axis.Z), -0.5 * degrees)


def extrude(face: Face, vector: Sequence[float]) -> Solid:
    """Prism swept by ``face`` along ``vector`` (mm)."""
    return Solid.extrude(face, tuple(float(c) for c in vector))


def prism_xy(face: Face, z0: float, z1: float) -> Solid:
    """Prism of an XY-plane ``face`` spanning z0 <= z <= z1 (mm)."""
    return translated(extrude(face, (0.0, 0.0, z1 - z0)), (0.0, 0.0, z0))


def _boolean(op: BRepAlgoAPI_BooleanOperation, base: Solid, tools: Sequence[Solid]) -> TopoDS_Shape:
    if not tools:
        return base.wrapped
    args, tool_list = List_TopoDS_Shape(), List_TopoDS_Shape()
    args.Append(base.wrapped)
    for t in tools:
        tool_list.Append(t.wrapped)
    op.SetArguments(args)
    op.SetTools(tool_list)
    op.SetRunParallel(False)
    op.Build()
    if not op.IsDone():
        raise GeometryError(f"{type(op).__name__} failed on {len(tools)} tools")
    return op.Shape()


def _one_solid(shape: TopoDS_Shape, what: str) -> Solid:
    solids = []
    explorer = TopExp_Explorer(shape, TopAbs_SOLID)
    while explorer.More():
        solids.append(TopoDS.Solid(explorer.Current()))
        explorer.Next()
    if len(solids) != 1:
        raise GeometryError(f"{what} gave {len(solids)} solids, expected exactly one")
    return Solid(solids[0])


def fuse(base: Solid, tools: Sequence[Solid]) -> Solid:
    """Union of ``base`` and every tool in one boolean; must stay one solid."""
    return _one_solid(_boolean(BRepAlgoAPI_Fuse(), base, tools), "fuse")


def cut(base: Solid, tools: Sequence[Solid]) -> Solid:
    """``base`` minus every tool in one boolean; must stay one solid."""
    return _one_solid(_boolean(BRepAlgoAPI_Cut(), base, tools), "cut")


def edges_where(solid: Solid, keep: Callable[[np.ndarray, np.ndarray], bool]) -> list[Edge]:
    """Edges of ``solid`` for which ``keep(start, end)`` (vertex points, mm) is true."""
    out = []
    for edge in solid.edges():
        a = np.array(tuple(edge.position_at(0.0)))
        b = np.array(tuple(edge.position_at(1.0)))
        if keep(a, b):
            out.append(edge)
    return out


def fillet(solid: Solid, edges: Sequence[Edge], radius: float) -> Solid:
    """Constant-radius fillet (mm) of ``edges`` of ``solid``; raises if OCC cannot."""
    if radius <= 0:
        return solid
    if not edges:
        raise GeometryError("no edges to fillet")
    return _one_solid(solid.fillet(radius, list(edges)).wrapped, "fillet")


def chamfer(solid: Solid, edges: Sequence[Edge], length: float) -> Solid:
    """Equal-distance chamfer (mm) of ``edges`` of ``solid``; raises if OCC cannot."""
    if length <= 0:
        return solid
    if not edges:
        raise GeometryError("no edges to chamfer")
    return _one_solid(solid.chamfer(length, None, list(edges)).wrapped, "chamfer")


def finish(solid: Solid, what: str) -> Solid:
    """Merge coplanar / co-cylindrical faces and check the result.

    Returns the single solid; raises GeometryError naming ``what`` when the
    shape is not exactly one valid solid of positive volume.
    """
    unify = ShapeUpgrade_UnifySameDomain(solid.wrapped, True, True, True)
    unify.AllowInternalEdges(False)
    unify.Build()
    out = _one_solid(unify.Shape(), what)
    if not BRepCheck_Analyzer(out.wrapped).IsValid():
        raise GeometryError(f"{what}: the solid is not valid (BRepCheck_Analyzer)")
    if not out.volume > 0:
        raise GeometryError(f"{what}: the solid has volume {out.volume:g} mm^3")
    return out
