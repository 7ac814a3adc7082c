"""Property tests of the parametric part families (generators/).

Invariants: a sampled parameter set lies in its ranges and is a pure function
of the seed; the built part is exactly one valid, closed solid of positive
volume, and its tessellation encloses the same volume; declared interfaces
are unit-direction and sit on the part (faces with the solid behind them,
hole axes inside an empty bore of the declared radius); the declared through
holes are the round holes found in the B-rep; and across samples every
PartFeatures field takes more than one value.
The ``slow`` test builds 500 seeds per family (hypothesis runs ~15 per family).
"""

from __future__ import annotations

import math
import time
from dataclasses import fields, is_dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from generators import FAMILIES, UnknownFamilyError, families_for, get_family
from generators.base import Family, Interface, PartFeatures, check_ranges, ranges_of
from paramcad.errors import SpecError

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)
SAMPLE_SETTINGS = settings(max_examples=40, deadline=None)
BUILD_SETTINGS = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FAMILY_LIST = list(FAMILIES.values())
FAMILY_IDS = list(FAMILIES)
UNITS = {"mm", "deg", "count", "flag", "choice", "ratio"}


# -- OCP probes --------------------------------------------------------------
def _solids_and_shells(shape) -> tuple[int, list[bool]]:
    """Number of solids in ``shape`` and whether each of its shells is closed."""
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_SHELL, TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    n_solids, closed = 0, []
    explorer = TopExp_Explorer(shape.wrapped, TopAbs_SOLID)
    while explorer.More():
        n_solids += 1
        explorer.Next()
    explorer = TopExp_Explorer(shape.wrapped, TopAbs_SHELL)
    while explorer.More():
        closed.append(BRep_Tool.IsClosed_s(TopoDS.Shell(explorer.Current())))
        explorer.Next()
    return n_solids, closed


class _Probe:
    """Point queries against a solid that do not trust BRepClass3d_SolidClassifier
    (it calls some points inside open bores): inside = odd ray crossings in most
    of five skew directions; distance = to the nearest boundary face."""

    DIRECTIONS = (
        (0.267, 0.534, 0.802),
        (-0.577, 0.408, 0.707),
        (0.802, -0.267, 0.534),
        (-0.371, -0.743, 0.557),
        (0.625, 0.625, -0.468),
    )

    def __init__(self, solid) -> None:
        from OCP.IntCurvesFace import IntCurvesFace_ShapeIntersector

        self.solid = solid
        self.rays = IntCurvesFace_ShapeIntersector()
        self.rays.Load(solid.wrapped, 1e-7)

    def inside(self, point) -> bool:
        from OCP.gp import gp_Dir, gp_Lin, gp_Pnt

        odd = 0
        for d in self.DIRECTIONS:
            self.rays.Perform(gp_Lin(gp_Pnt(*map(float, point)), gp_Dir(*d)), 0.0, 1e6)
            odd += self.rays.NbPnt() % 2
        return odd >= 3

    def distance(self, point) -> float:
        from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
        from OCP.BRepExtrema import BRepExtrema_DistShapeShape
        from OCP.gp import gp_Pnt

        vertex = BRepBuilderAPI_MakeVertex(gp_Pnt(*map(float, point))).Vertex()
        return min(BRepExtrema_DistShapeShape(vertex, shell.wrapped).Value() for shell in self.solid.shells())


def _mesh_volume(solid, deflection: float) -> float:
    """Volume (mm^3) enclosed by an OCC triangulation of the solid's faces."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.TopAbs import TopAbs_FACE, TopAbs_REVERSED
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopLoc import TopLoc_Location
    from OCP.TopoDS import TopoDS

    BRepMesh_IncrementalMesh(solid.wrapped, deflection, False, 0.2, False)
    total = 0.0
    explorer = TopExp_Explorer(solid.wrapped, TopAbs_FACE)
    while explorer.More():
        face = TopoDS.Face(explorer.Current())
        explorer.Next()
        location = TopLoc_Location()
        mesh = BRep_Tool.Triangulation_s(face, location)
        trsf = location.Transformation()
        nodes = np.array([mesh.Node(i).Transformed(trsf).Coord() for i in range(1, mesh.NbNodes() + 1)])
        tris = np.array([mesh.Triangle(i).Get() for i in range(1, mesh.NbTriangles() + 1)]) - 1
        if face.Orientation() == TopAbs_REVERSED:
            tris = tris[:, ::-1]
        t = nodes[tris]
        total += float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum()) / 6.0
    return total


def _round_hole_axes(solid, radii: tuple[float, ...]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(point, unit direction, radius) of every concave cylindrical face whose radius is in ``radii``."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepGProp import BRepGProp_Face
    from OCP.BRepTools import BRepTools
    from OCP.GeomAbs import GeomAbs_Cylinder
    from OCP.gp import gp_Pnt, gp_Vec
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    axes = []
    explorer = TopExp_Explorer(solid.wrapped, TopAbs_FACE)
    while explorer.More():
        face = TopoDS.Face(explorer.Current())
        explorer.Next()
        surface = BRepAdaptor_Surface(face)
        if surface.GetType() != GeomAbs_Cylinder:
            continue
        cyl = surface.Cylinder()
        if not any(abs(cyl.Radius() - r) < 1e-6 for r in radii):
            continue
        u0, u1, v0, v1 = BRepTools.UVBounds_s(face)
        point, normal = gp_Pnt(), gp_Vec()
        BRepGProp_Face(face).Normal(0.5 * (u0 + u1), 0.5 * (v0 + v1), point, normal)
        o, u = np.array(cyl.Axis().Location().Coord()), np.array(cyl.Axis().Direction().Coord())
        p = np.array(point.Coord())
        radial = (p - o) - np.dot(p - o, u) * u
        if np.dot(radial, np.array(normal.Coord())) < 0:  # normal towards the axis: a hole
            axes.append((o, u, cyl.Radius()))
    return axes


def _same_axis(a: tuple[np.ndarray, np.ndarray, float], b: tuple[np.ndarray, np.ndarray, float]) -> bool:
    (pa, ua, ra), (pb, ub, rb) = a, b
    parallel = np.linalg.norm(np.cross(ua, ub)) < 1e-6
    return parallel and np.linalg.norm(np.cross(pb - pa, ua)) < 1e-4 and abs(ra - rb) < 1e-6


# -- registry ------------------------------------------------------------------
def test_registry_names_categories_and_lookup():
    assert FAMILY_IDS == [
        "device_shell", "motor_can", "radome", "control_knob", "mounting_bracket", "flanged_bracket", "hub_cap"
    ]
    assert all(isinstance(f, Family) and f.name == name for name, f in FAMILIES.items())
    by_category = {c: [f.name for f in families_for(c)] for c in ("electronics", "appliance", "vehicle")}
    assert by_category == {
        "electronics": ["device_shell", "motor_can", "radome"],
        "appliance": ["control_knob", "mounting_bracket"],
        "vehicle": ["flanged_bracket", "hub_cap"],
    }
    assert get_family("hub_cap") is FAMILIES["hub_cap"]
    with pytest.raises(UnknownFamilyError) as err:
        get_family("toaster")
    assert isinstance(err.value, KeyError) and "toaster" in str(err.value) and "device_shell" in str(err.value)
    with pytest.raises(SpecError):
        families_for("aerospace")


@pytest.mark.parametrize("family", FAMILY_LIST, ids=FAMILY_IDS)
def test_parameter_types_are_frozen_and_fully_ranged(family: Family):
    assert is_dataclass(family.params_type) and family.params_type.__dataclass_params__.frozen
    ranges = ranges_of(family.params_type)
    assert set(ranges) == {f.name for f in fields(family.params_type)}
    for name, r in ranges.items():
        assert r.lower < r.upper and r.unit in UNITS and r.doc, name
        if r.integer:
            assert float(r.lower).is_integer() and float(r.upper).is_integer(), name


# -- sampling --------------------------------------------------------------------
@pytest.mark.parametrize("family", FAMILY_LIST, ids=FAMILY_IDS)
@SAMPLE_SETTINGS
@given(seed=SEEDS)
def test_sample_is_in_range_and_a_function_of_the_seed(family: Family, seed: int):
    params = family.sample_seeded(seed)
    check_ranges(params)
    assert params == family.sample_seeded(seed)
    for name, r in ranges_of(family.params_type).items():
        value = getattr(params, name)
        assert isinstance(value, (bool, int)) if r.integer else isinstance(value, float), name
    assert family.features(params) == family.features(family.sample_seeded(seed))


@pytest.mark.parametrize("family", FAMILY_LIST, ids=FAMILY_IDS)
def test_sampling_never_fails_on_a_thousand_seeds(family: Family):
    for seed in range(1000):
        check_ranges(family.sample_seeded(seed))


def test_features_take_every_value_across_the_families():
    seen: dict[str, set] = {f.name: set() for f in fields(PartFeatures)}
    for family in FAMILY_LIST:
        for seed in range(60):
            for name, value in family.features(family.sample_seeded(seed)).as_dict().items():
                seen[name].add(bool(value) if not isinstance(value, str) else value)
    for name, values in seen.items():
        if name == "bolt_pattern":
            assert values == {"none", "circular", "rectangular", "linear"}
        elif name == "continuity":
            assert values == {"G0", "G1", "G2"}
        elif name == "wall":
            assert values == {True}
        else:
            assert values == {False, True}, f"{name} never varies: {values}"


# -- building --------------------------------------------------------------------
def _check_interface(probe: _Probe, item: Interface) -> None:
    origin, direction = np.array(item.origin), np.array(item.direction)
    assert math.isclose(float(np.linalg.norm(direction)), 1.0, abs_tol=1e-9), item
    if item.kind in ("hole_axis", "shaft_axis"):
        assert item.radius is not None and item.radius > 0, item
        bore = origin + 1.0 * direction
        assert not probe.inside(bore), f"{item.name}: no bore 1 mm along its axis"
        assert probe.distance(bore) <= item.radius + 0.05, f"{item.name}: bore wider than its radius"
        assert probe.distance(origin) <= item.radius + 0.1, item
    else:
        assert probe.distance(origin) < 0.1, f"{item.name}: {origin} is off the part"
        assert probe.inside(origin - 0.5 * direction), f"{item.name}: no material behind the face"
        assert not probe.inside(origin + 0.5 * direction), f"{item.name}: the face normal points into the part"


@pytest.mark.parametrize("family", FAMILY_LIST, ids=FAMILY_IDS)
@BUILD_SETTINGS
@given(seed=SEEDS)
def test_build_is_one_valid_closed_solid_with_true_interfaces_and_holes(family: Family, seed: int):
    from build123d import Solid
    from OCP.BRepCheck import BRepCheck_Analyzer

    params = family.sample_seeded(seed)
    solid = family.build(params)
    assert isinstance(solid, Solid)
    assert solid.is_valid and BRepCheck_Analyzer(solid.wrapped).IsValid()
    n_solids, shells_closed = _solids_and_shells(solid)
    assert n_solids == 1 and shells_closed and all(shells_closed)
    assert 5e3 < solid.volume < 4e5  # mm^3
    # BRepCheck "valid" does not mean the geometry is right: the kernel volume must
    # match a 0.05 mm tessellation within area x deflection (as paramcad.measure checks)
    assert abs(_mesh_volume(solid, 0.05) - solid.volume) <= 0.05 * solid.area + 1e-3 * solid.volume
    size = solid.bounding_box().size
    assert 40.0 < max(size.X, size.Y, size.Z) < 420.0

    interfaces = family.interfaces(params)
    assert interfaces and len({i.name for i in interfaces}) == len(interfaces)
    probe = _Probe(solid)
    for item in interfaces:
        _check_interface(probe, item)

    feats = family.features(params)
    assert 1.5 <= feats.wall <= 8.0 and feats.fillet_radius >= 0 and feats.chamfer >= 0
    through = [
        (np.array(i.origin), np.array(i.direction), i.radius)
        for i in interfaces
        if i.kind in ("hole_axis", "shaft_axis") and any(abs(i.radius - r) < 1e-9 for r in feats.hole_radii)
    ]
    assert len(through) == feats.n_through_holes, "every through hole is declared as an axis"
    found = _round_hole_axes(solid, feats.hole_radii)
    assert all(any(_same_axis(f, d) for f in found) for d in through), "a declared through hole is missing"
    assert all(any(_same_axis(f, d) for d in through) for f in found), "an undeclared hole of a through-hole radius"


@pytest.mark.parametrize("family", FAMILY_LIST, ids=FAMILY_IDS)
@settings(max_examples=3, deadline=None)
@given(seed=SEEDS)
def test_build_is_deterministic(family: Family, seed: int):
    a = family.build(family.sample_seeded(seed))
    b = family.build(family.sample_seeded(seed))
    assert a.volume == b.volume and len(a.faces()) == len(b.faces())


@pytest.mark.slow
@pytest.mark.parametrize("family", FAMILY_LIST, ids=FAMILY_IDS)
def test_many_seeds_build_valid_solids(family: Family):
    from OCP.BRepCheck import BRepCheck_Analyzer

    seconds = []
    for seed in range(500):
        params = family.sample_seeded(seed)
        check_ranges(params)
        start = time.perf_counter()
        solid = family.build(params)
        seconds.append(time.perf_counter() - start)
        n_solids, shells_closed = _solids_and_shells(solid)
        assert BRepCheck_Analyzer(solid.wrapped).IsValid(), seed
        assert n_solids == 1 and all(shells_closed) and solid.volume > 0, seed
        if seed % 5 == 0:  # the tessellation cross-check on every 5th seed (radomes: ~0.5 s each)
            slack = 0.05 * solid.area + 1e-3 * solid.volume
            assert abs(_mesh_volume(solid, 0.05) - solid.volume) <= slack, seed
    print(f"\n{family.name}: 500 seeds valid, build mean {np.mean(seconds):.3f} s, max {np.max(seconds):.3f} s")
