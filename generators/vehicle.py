"""Vehicle part families: flanged bracket, hub cap (wheel cover).

Part frames (mm): the flanged bracket's plate lies on z = 0 centred on the z
axis, its boss rising along +z (off the axis when asymmetric); the hub
cap is a shell of revolution about +z with its rim at z = 0, its clip ring
below it and the valve notch at +x. Hole and shaft axes point into the hole,
face directions point out of the part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from generators.base import (
    G2_SETBACK,
    Family,
    Interface,
    PartFeatures,
    blend_continuity,
    param_range,
    sample_constrained,
)

if TYPE_CHECKING:
    from build123d import Solid

__all__ = ["FlangedBracketParams", "HubCapParams", "FLANGED_BRACKET", "HUB_CAP"]

Point2 = tuple[float, float]


# --------------------------------------------------------------------------
# flanged_bracket
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class FlangedBracketParams:
    """Bolted flange plate with a bored boss and gussets (mm)."""

    plate_shape: int = param_range(0, 2, "choice", True, doc="0 round, 1 rectangle, 2 strap (bolt pattern to match)")
    plate_length: float = param_range(100, 300, doc="plate size along x (diameter if round)")
    plate_width: float = param_range(60, 200, doc="plate size along y (rectangle, strap)")
    plate_thickness: float = param_range(4, 8, doc="plate thickness")
    plate_corner_radius: float = param_range(0, 30, doc="rectangle corner radius, 0 = sharp")
    n_bolts: int = param_range(2, 8, "count", True, doc="bolt holes (round >= 3, rectangle 4 or 6, strap 2 or 4)")
    bolt_radius: float = param_range(3, 7, doc="bolt hole radius")
    boss_style: int = param_range(0, 2, "choice", True, doc="0 plain bore, 1 bored boss, 2 bored boss with gussets")
    boss_radius: float = param_range(12, 34, doc="boss outer radius")
    boss_height: float = param_range(15, 80, doc="boss height above the plate")
    bore_radius: float = param_range(5, 25, doc="central bore radius (boss wall 3 to 9)")
    boss_fillet: float = param_range(0, 8, doc="boss-to-plate fillet, 0 = sharp")
    offset_boss: bool = param_range(0, 1, "flag", True, doc="boss off the plate centre")
    boss_offset: float = param_range(0.05, 0.3, "ratio", doc="boss offset / plate length")
    offset_angle_deg: float = param_range(0, 90, "deg", doc="boss offset direction from +x (below 20: along +x)")
    n_gussets: int = param_range(2, 6, "count", True, doc="radial gussets around the boss (boss style 2)")
    gusset_thickness: float = param_range(3, 8, doc="gusset thickness")
    gusset_length: float = param_range(10, 60, doc="gusset extent beyond the boss")
    gusset_height: float = param_range(10, 60, doc="gusset height on the boss")


def _boss_xy(p: FlangedBracketParams) -> tuple[float, float]:
    """Boss axis (x, y), mm."""
    if not p.offset_boss:
        return 0.0, 0.0
    d, a = p.boss_offset * p.plate_length, math.radians(p.offset_angle_deg)
    return d * math.cos(a), d * math.sin(a)


def _inside_plate(p: FlangedBracketParams, x: float, y: float, margin: float) -> bool:
    """Whether (x, y) lies inside the plate outline by at least ``margin`` (mm)."""
    hx, hy = p.plate_length / 2, p.plate_width / 2
    if p.plate_shape == 0:
        return math.hypot(x, y) <= hx - margin
    if p.plate_shape == 2:
        return math.hypot(max(abs(x) - (hx - hy), 0.0), y) <= hy - margin
    r = p.plate_corner_radius
    if abs(x) > hx - margin or abs(y) > hy - margin:
        return False
    dx, dy = abs(x) - (hx - r), abs(y) - (hy - r)
    return not (dx > 0 and dy > 0 and math.hypot(dx, dy) > r - margin)


def _bolts(p: FlangedBracketParams) -> list[tuple[float, float]]:
    """Bolt hole axes (x, y), mm."""
    hx, hy, n = p.plate_length / 2, p.plate_width / 2, p.n_bolts
    e = max(p.bolt_radius + 5.0, p.plate_corner_radius)
    if p.plate_shape == 0:
        rbc = hx - p.bolt_radius - 5.0
        angles = [2 * math.pi * (k + 0.5) / n for k in range(n)]
        return [(rbc * math.cos(a), rbc * math.sin(a)) for a in angles]
    if p.plate_shape == 2:
        return [(float(x), 0.0) for x in np.linspace(-(hx - hy), hx - hy, n)]
    xs = [-(hx - e), hx - e] if n == 4 else [-(hx - e), 0.0, hx - e]
    return [(x, y) for x in xs for y in (-(hy - e), hy - e)]


def _n_gussets(p: FlangedBracketParams) -> int:
    return p.n_gussets if p.boss_style == 2 else 0


def _gusset_angles(p: FlangedBracketParams) -> list[float]:
    return [2 * math.pi * k / p.n_gussets for k in range(_n_gussets(p))]


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    s = float(np.clip(np.dot(q - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0))
    return float(np.linalg.norm(q - (a + s * (b - a))))


def _gusset_fits(p: FlangedBracketParams, angle: float, length: float) -> bool:
    """Whether a gusset of ``length`` (mm) at ``angle`` stays on the plate and clear of the bolts."""
    centre, u = np.array(_boss_xy(p)), np.array([math.cos(angle), math.sin(angle)])
    start, end = centre + u * p.boss_radius, centre + u * (p.boss_radius + length)
    clear = p.bolt_radius + p.gusset_thickness / 2 + 2.0
    inside = _inside_plate(p, end[0], end[1], 2.0 + p.gusset_thickness / 2)
    return inside and all(_segment_distance(np.array(q), start, end) >= clear for q in _bolts(p))


def _repair_flanged(v: dict[str, Any]) -> dict[str, Any] | None:
    v["offset_boss"] = bool(v["offset_boss"])
    v["offset_angle_deg"] = v["offset_angle_deg"] if v["offset_angle_deg"] >= 20.0 else 0.0
    shape, L = v["plate_shape"], v["plate_length"]
    if shape == 0:
        v["plate_width"], v["plate_corner_radius"] = min(L, 200.0), 0.0
        v["n_bolts"] = max(v["n_bolts"], 3)
    elif shape == 1:
        v["plate_width"] = min(v["plate_width"], 0.9 * L)
        rc = min(v["plate_corner_radius"], 0.5 * v["plate_width"] - 5.0)
        v["plate_corner_radius"] = rc if rc >= 3.0 else 0.0
        v["n_bolts"] = 4 if v["n_bolts"] < 6 else 6
    else:
        if 0.5 * L < 60.0:
            return None
        v["plate_width"] = min(v["plate_width"], 0.5 * L)
        v["plate_corner_radius"] = 0.0
        v["n_bolts"] = 2 if v["n_bolts"] < 4 else 4
    boss = v["boss_style"] > 0
    rb = v["boss_radius"]
    if boss:
        v["bore_radius"] = float(np.clip(v["bore_radius"], rb - 9.0, rb - 3.0))
    v["boss_fillet"] = v["boss_fillet"] if boss and v["boss_fillet"] >= 1.0 else 0.0
    v["gusset_height"] = min(v["gusset_height"], v["boss_height"] - 2.0)
    p = FlangedBracketParams(**v)
    centre = np.array(_boss_xy(p))
    outer = (p.boss_radius + p.boss_fillet) if boss else p.bore_radius + 1.0
    angles = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
    rim = [centre + outer * np.array([math.cos(a), math.sin(a)]) for a in angles]
    if not all(_inside_plate(p, x, y, 2.0) for x, y in rim):
        return None
    for q in map(np.array, _bolts(p)):
        too_close = np.linalg.norm(q - centre) < outer + p.bolt_radius + 2.0
        if too_close or not _inside_plate(p, q[0], q[1], p.bolt_radius + 3.0):
            return None
    if p.boss_style == 2:
        shortest = max(p.boss_fillet + 3.0, 10.0)
        length = p.gusset_length
        while length >= shortest and not all(_gusset_fits(p, a, length) for a in _gusset_angles(p)):
            length -= 1.0
        if length < shortest or p.gusset_height < shortest:
            v["boss_style"] = 1
        else:
            v["gusset_length"] = length
    p = FlangedBracketParams(**v)
    hx, hy = p.plate_length / 2, p.plate_width / 2
    area = {
        0: math.pi * hx**2,
        1: 4 * hx * hy - (4 - math.pi) * p.plate_corner_radius**2,
        2: 4 * (hx - hy) * hy + math.pi * hy**2,
    }[shape]
    volume = (area - math.pi * (p.bore_radius**2 + p.n_bolts * p.bolt_radius**2)) * p.plate_thickness
    if boss:
        volume += math.pi * (p.boss_radius**2 - p.bore_radius**2) * p.boss_height
        volume += _n_gussets(p) * 0.5 * p.gusset_length * p.gusset_height * p.gusset_thickness
    return v if 55.0 <= volume / 1000.0 <= 290.0 else None


def _sample_flanged(rng: np.random.Generator) -> FlangedBracketParams:
    return sample_constrained(FlangedBracketParams, rng, _repair_flanged)


def _top_z(p: FlangedBracketParams) -> float:
    return p.plate_thickness + (p.boss_height if p.boss_style else 0.0)


def _build_flanged(p: FlangedBracketParams) -> Solid:
    from generators import _cad as cad

    tp, (bx, by) = p.plate_thickness, _boss_xy(p)
    if p.plate_shape == 0:
        plate = cad.cylinder(p.plate_length / 2, (0.0, 0.0, 0.0), (0.0, 0.0, tp))
    else:
        radius = p.plate_width / 2 if p.plate_shape == 2 else p.plate_corner_radius
        plate = cad.prism_xy(cad.rounded_rect_face(p.plate_length / 2, p.plate_width / 2, radius), 0.0, tp)
    body = plate
    if p.boss_style:
        rb = p.boss_radius
        body = cad.fuse(plate, [cad.cylinder(rb, (bx, by, tp / 2), (bx, by, tp + p.boss_height))])
        on_foot = lambda q: abs(q[2] - tp) < 1e-6 and abs(math.hypot(q[0] - bx, q[1] - by) - rb) < 1e-6
        if p.boss_fillet > 0:
            foot = cad.edges_where(body, lambda q0, q1: on_foot(q0) and on_foot(q1))
            body = cad.fillet(body, foot, p.boss_fillet)
        if p.boss_style == 2:
            ov, half = 1.0, p.gusset_thickness / 2
            tri = cad.profile_face(
                [(rb - ov, tp - 0.5), (rb + p.gusset_length, tp - 0.5), (rb - ov, tp + p.gusset_height)]
            )
            gusset = cad.translated(cad.extrude(tri, (0.0, 2 * half, 0.0)), (0.0, -half, 0.0))
            gussets = [
                cad.translated(cad.rotated_z(gusset, math.degrees(a)), (bx, by, 0.0)) for a in _gusset_angles(p)
            ]
            body = cad.fuse(body, gussets)
    cuts = [cad.cylinder(p.bore_radius, (bx, by, -1.0), (bx, by, _top_z(p) + 1.0))]
    cuts += [cad.cylinder(p.bolt_radius, (x, y, -1.0), (x, y, tp + 1.0)) for x, y in _bolts(p)]
    return cad.finish(cad.cut(body, cuts), "flanged_bracket")


def _interfaces_flanged(p: FlangedBracketParams) -> tuple[Interface, ...]:
    (bx, by), top = _boss_xy(p), _top_z(p)
    out = [
        Interface("mounting_face", "base", (bx + p.bore_radius + 1.0, by, 0.0), (0.0, 0.0, -1.0)),
        Interface("shaft_axis", "bore", (bx, by, top), (0.0, 0.0, -1.0), p.bore_radius),
    ]
    if p.boss_style:
        ring = (bx + 0.5 * (p.bore_radius + p.boss_radius), by, top)
        out.append(Interface("mating_plane", "boss_top", ring, (0.0, 0.0, 1.0)))
    out += [
        Interface("hole_axis", f"bolt_{k}", (x, y, 0.0), (0.0, 0.0, 1.0), p.bolt_radius)
        for k, (x, y) in enumerate(_bolts(p))
    ]
    return tuple(out)


def _features_flanged(p: FlangedBracketParams) -> PartFeatures:
    strap_ends = p.plate_width / 2 if p.plate_shape == 2 else 0.0
    blends = [r for r in (p.boss_fillet, p.plate_corner_radius, strap_ends) if r > 0]
    return PartFeatures(
        n_through_holes=p.n_bolts + 1,
        hole_radii=tuple(sorted({p.bolt_radius, p.bore_radius})),
        n_bosses=int(p.boss_style > 0),
        n_ribs=_n_gussets(p),
        fillet_radius=min(blends) if blends else 0.0,
        wall=p.plate_thickness,
        is_axisymmetric_base=p.plate_shape == 0 and not p.offset_boss,
        has_flange=True,
        bolt_pattern=("circular", "rectangular", "linear")[p.plate_shape],
        continuity=blend_continuity(has_g1=bool(blends), has_g2=False),
    )


FLANGED_BRACKET = Family(
    name="flanged_bracket",
    category="vehicle",
    params_type=FlangedBracketParams,
    sample=_sample_flanged,
    build=_build_flanged,
    interfaces=_interfaces_flanged,
    features=_features_flanged,
    description="round, rectangular or strap flange with a bolt pattern, central or offset bored boss, gussets",
)


# --------------------------------------------------------------------------
# hub_cap
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class HubCapParams:
    """Wheel cover: crowned shell of revolution, windows or vents, clip ring (mm)."""

    radius: float = param_range(90, 180, doc="outer radius of the skirt")
    crown_ratio: float = param_range(0.15, 0.45, "ratio", doc="radius of the crown edge / radius")
    cone_deg: float = param_range(8, 28, "deg", doc="slope of the conical face from the crown to the shoulder")
    skirt_height: float = param_range(8, 25, doc="height of the shoulder corner above the rim")
    wall: float = param_range(1.5, 3.5, doc="shell thickness")
    blend_kind: int = param_range(0, 2, "choice", True, doc="blends: 0 sharp, 1 arcs (G1), 2 G2")
    crown_blend: float = param_range(10, 60, doc="crown edge blend radius")
    shoulder_blend: float = param_range(4, 25, doc="shoulder blend radius")
    recess: bool = param_range(0, 1, "flag", True, doc="centre emblem recess")
    recess_radius: float = param_range(12, 35, doc="emblem recess floor radius")
    recess_depth: float = param_range(1.5, 5, doc="emblem recess depth")
    recess_blend: float = param_range(1, 3, doc="emblem recess edge blend radius")
    window_style: int = param_range(0, 2, "choice", True, doc="0 plain, 1 radial vent slots, 2 spoke windows")
    n_windows: int = param_range(5, 10, "count", True, doc="vent slots or spoke windows")
    spoke_width: float = param_range(8, 25, doc="spoke width")
    spoke_sweep_deg: float = param_range(0, 25, "deg", doc="spoke turn from inner to outer edge (below 4: radial)")
    vent_width: float = param_range(3, 8, doc="vent slot width")
    snap: bool = param_range(0, 1, "flag", True, doc="clip ring with snap hooks under the cone")
    ring_ratio: float = param_range(0.7, 0.92, "ratio", doc="clip ring inner radius / radius")
    ring_thickness: float = param_range(1.5, 3, doc="clip ring thickness")
    ring_depth: float = param_range(6, 14, doc="clip ring depth below the rim")
    n_clips: int = param_range(3, 8, "count", True, doc="snap hooks on the clip ring")
    hook_depth: float = param_range(1, 2.5, doc="hook protrusion beyond the ring")
    hook_height: float = param_range(2, 4, doc="hook height")
    hook_width: float = param_range(6, 14, doc="hook width")
    lip: bool = param_range(0, 1, "flag", True, doc="outward lip at the rim")
    lip_width: float = param_range(2, 6, doc="lip extent beyond the skirt")
    valve_notch: bool = param_range(0, 1, "flag", True, doc="valve notch in the skirt at +x")
    notch_width: float = param_range(6, 12, doc="valve notch width")
    notch_depth: float = param_range(3, 8, doc="valve notch height above the rim")


def _corner_setbacks(points: Sequence[Point2], radii: Sequence[float], k: float) -> list[float]:
    """Setback of each blended corner of a closed polygon (as generators._cad), mm."""
    pts = np.asarray(points, float)
    out = []
    for i, r in enumerate(radii):
        u_in, u_out = pts[i] - pts[i - 1], pts[(i + 1) % len(pts)] - pts[i]
        cos_turn = np.dot(u_in, u_out) / (np.linalg.norm(u_in) * np.linalg.norm(u_out))
        out.append(k * r * math.tan(0.5 * math.acos(float(np.clip(cos_turn, -1.0, 1.0)))) if r > 0 else 0.0)
    return out


def _blends_fit(points: Sequence[Point2], radii: Sequence[float], k: float, margin: float = 0.5) -> bool:
    """Whether every edge of a closed polygon is longer than its two blend setbacks."""
    s, pts, n = _corner_setbacks(points, radii, k), np.asarray(points, float), len(points)
    return all(np.linalg.norm(pts[(i + 1) % n] - pts[i]) >= s[i] + s[(i + 1) % n] + margin for i in range(n))


def _offset_polyline(
    points: Sequence[Point2], distance: float, radii: Sequence[float]
) -> tuple[list[Point2], list[float]]:
    """Open polyline offset by ``distance`` (mm) to its right, with concentric blend radii."""
    pts = np.asarray(points, float)
    dirs = [(b - a) / np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:])]
    normals = [np.array([u[1], -u[0]]) for u in dirs]
    out = [pts[0] + distance * normals[0]]
    new_radii = [0.0]
    for i in range(1, len(pts) - 1):
        a = np.array([normals[i - 1], normals[i]])
        out.append(np.linalg.solve(a, np.array([normals[i - 1] @ pts[i], normals[i] @ pts[i]]) + distance))
        right_turn = dirs[i - 1][0] * dirs[i][1] - dirs[i - 1][1] * dirs[i][0] < 0
        r = radii[i] - distance if right_turn else radii[i] + distance
        new_radii.append(r if radii[i] > 0 and r >= 0.5 else 0.0)
    out.append(pts[-1] + distance * normals[-1])
    return [(float(x), float(y)) for x, y in out], new_radii + [0.0]


def _cap_k(p: HubCapParams) -> float:
    return G2_SETBACK if p.blend_kind == 2 else 1.0


def _cap_paths(p: HubCapParams) -> tuple[list, list, list, list]:
    """Outer path (axis to rim) and its inner offset: points (r, z) and radii, mm."""
    R, rb, hs = p.radius, p.crown_ratio * p.radius, p.skirt_height
    top = hs + (R - rb) * math.tan(math.radians(p.cone_deg))
    on = 1.0 if p.blend_kind else 0.0
    if p.recess:
        re, rd, rr = p.recess_radius, p.recess_depth, p.recess_blend * on
        outer = [(0.0, top - rd), (re, top - rd), (re + rd, top), (rb, top), (R, hs), (R, 0.0)]
        radii = [0.0, rr, rr, p.crown_blend * on, p.shoulder_blend * on, 0.0]
    else:
        outer = [(0.0, top), (rb, top), (R, hs), (R, 0.0)]
        radii = [0.0, p.crown_blend * on, p.shoulder_blend * on, 0.0]
    inner, inner_radii = _offset_polyline(outer, p.wall, radii)
    return outer, radii, inner, inner_radii


def _cap_profile(p: HubCapParams) -> tuple[list, list]:
    """Closed profile polygon of the shell (points, radii), mm."""
    outer, radii, inner, inner_radii = _cap_paths(p)
    R, t = p.radius, p.wall
    if p.lip:
        outer = outer[:-1] + [(R, t), (R + p.lip_width, t), (R + p.lip_width, 0.0)]
        radii = radii[:-1] + [0.0, 0.0, 0.0]
    return outer + inner[::-1], radii + inner_radii[::-1]


def _cone_band(p: HubCapParams) -> tuple[float, float]:
    """Radial range where both faces of the shell are the straight cone, mm."""
    outer, radii, inner, inner_radii = _cap_paths(p)
    lo, hi = -math.inf, math.inf
    for pts, rad in ((outer, radii), (inner, inner_radii)):
        s = _corner_setbacks(pts, rad, _cap_k(p))
        b, c = np.array(pts[-3]), np.array(pts[-2])
        u = (c - b) / np.linalg.norm(c - b)
        lo, hi = max(lo, (b + u * s[-3])[0]), min(hi, (c - u * s[-2])[0])
    return lo, hi


def _cone_z(p: HubCapParams, r: float, outer_face: bool) -> float:
    """Height of the outer or inner cone face at radius r, mm."""
    pts = _cap_paths(p)[0 if outer_face else 2]
    b = pts[-3]
    return b[1] - (r - b[0]) * math.tan(math.radians(p.cone_deg))


def _ring_radius(p: HubCapParams) -> float:
    lo, hi = _cone_band(p)
    return float(np.clip(p.ring_ratio * p.radius, lo + 1.0, hi - 1.0 - p.ring_thickness))


def _window_band(p: HubCapParams) -> tuple[float, float]:
    lo, hi = _cone_band(p)
    return lo + 2.0, min(hi - 2.0, _ring_radius(p) - 3.0) if p.snap else hi - 2.0


def _repair_cap(v: dict[str, Any]) -> dict[str, Any] | None:
    for k in ("recess", "snap", "lip", "valve_notch"):
        v[k] = bool(v[k])
    v["spoke_sweep_deg"] = v["spoke_sweep_deg"] if v["spoke_sweep_deg"] >= 4.0 else 0.0
    R, t = v["radius"], v["wall"]
    v["recess_radius"] = min(v["recess_radius"], 0.6 * v["crown_ratio"] * R - v["recess_depth"])
    if v["recess_radius"] < 12.0:
        v["recess"], v["recess_radius"] = False, 12.0
    p = HubCapParams(**v)
    points, radii = _cap_profile(p)
    if not _blends_fit(points, radii, _cap_k(p)):
        return None
    lo, hi = _cone_band(p)
    if p.snap:
        rc, tc = _ring_radius(p), p.ring_thickness
        roof = _cone_z(p, rc + tc, True) - _cone_z(p, rc, False)
        v["snap"] = hi - lo >= tc + 2.0 and roof >= 0.5 * t and rc + tc + p.hook_depth <= R - t - 1.0
    p = HubCapParams(**v)
    r1, r2 = _window_band(p)
    pitch = 2 * math.pi * r1 / p.n_windows
    if p.window_style == 2:
        v["spoke_width"] = min(p.spoke_width, pitch - 8.0)
        if r2 * math.cos(math.radians(p.spoke_sweep_deg) + 0.1) < r1 + 1.0:  # a swept side would dip inside r1
            v["spoke_sweep_deg"] = 0.0
    crowded = (p.window_style == 2 and v["spoke_width"] < 8.0) or (p.window_style == 1 and pitch < p.vent_width + 4.0)
    if r2 - r1 < 10.0 or crowded:
        v["window_style"] = 0
    v["spoke_width"] = max(v["spoke_width"], 8.0)
    skirt = p.skirt_height - _corner_setbacks(*_cap_paths(p)[:2], _cap_k(p))[-2] - 1.0
    v["notch_depth"] = float(np.clip(skirt, 3.0, p.notch_depth))
    v["valve_notch"] = p.valve_notch and skirt >= 3.0 and (not p.lip or v["notch_depth"] >= t + 1.0)
    outer = np.asarray(_cap_paths(p)[0])
    seg = np.linalg.norm(np.diff(outer, axis=0), axis=1)
    volume = float(np.sum(math.pi * (outer[1:, 0] + outer[:-1, 0]) * seg)) * t
    if p.lip:
        volume += 2 * math.pi * R * p.lip_width * t
    p = HubCapParams(**v)
    if p.snap:
        volume += 2 * math.pi * _ring_radius(p) * (p.ring_depth + p.skirt_height) * p.ring_thickness
    r1, r2 = _window_band(p)
    slant = t / math.cos(math.radians(p.cone_deg))
    if p.window_style == 1:
        volume -= p.n_windows * p.vent_width * (r2 - r1) * slant
    elif p.window_style == 2:
        volume -= (math.pi * (r2**2 - r1**2) - p.n_windows * p.spoke_width * (r2 - r1)) * slant
    return v if 55.0 <= volume / 1000.0 <= 280.0 else None


def _sample_cap(rng: np.random.Generator) -> HubCapParams:
    return sample_constrained(HubCapParams, rng, _repair_cap)


def _build_cap(p: HubCapParams) -> Solid:
    from generators import _cad as cad

    points, radii = _cap_profile(p)
    body = cad.revolve_z(cad.profile_face(points, radii, g2=p.blend_kind == 2))
    cuts = []
    if p.window_style:
        # tools span just the cone band so that their boxes miss the blend faces
        r1, r2 = _window_band(p)
        w = p.vent_width / 2
        r_far = math.hypot(r2, w) if p.window_style == 1 else r2
        z0, z1 = _cone_z(p, r_far, False) - 0.3, _cone_z(p, r1, True) + 0.3
        if p.window_style == 1:
            slot = cad.prism_xy(cad.profile_face([(r1, -w), (r2, -w), (r2, w), (r1, w)], plane="XY"), z0, z1)
            cuts += cad.polar_copies(slot, p.n_windows, 180.0 / p.n_windows)
        else:
            a1, a2 = math.asin(0.5 * p.spoke_width / r1), math.asin(0.5 * p.spoke_width / r2)
            span, sweep = 2 * math.pi / p.n_windows, math.radians(p.spoke_sweep_deg)

            def at(r: float, a: float) -> tuple[float, float]:
                return (r * math.cos(a), r * math.sin(a))

            edges = [
                cad.arc_edge(at(r1, span - a1), at(r1, span / 2), at(r1, a1), "XY"),
                cad.line_edge(at(r1, a1), at(r2, a2 + sweep), "XY"),
                cad.arc_edge(at(r2, a2 + sweep), at(r2, span / 2 + sweep), at(r2, span - a2 + sweep), "XY"),
                cad.line_edge(at(r2, span - a2 + sweep), at(r1, span - a1), "XY"),
            ]
            cuts += cad.polar_copies(cad.prism_xy(cad.face_from_edges(edges), z0, z1), p.n_windows)
    if p.valve_notch:
        R, w = p.radius, p.notch_width / 2
        cuts.append(cad.box(R - p.wall - 1.0, R + p.lip_width + 1.0, -w, w, -1.0, p.notch_depth))
    body = cad.cut(body, cuts)
    if p.snap:
        rc, tc = _ring_radius(p), p.ring_thickness
        roof = 0.5 * (_cone_z(p, rc, False) + _cone_z(p, rc + tc, True))
        bottom, half = -p.ring_depth, p.hook_width / 2
        ring = cad.revolve_z(cad.profile_face([(rc, bottom), (rc + tc, bottom), (rc + tc, roof), (rc, roof)]))
        hook = cad.box(rc + tc - 0.5, rc + tc + p.hook_depth, -half, half, bottom, bottom + p.hook_height)
        body = cad.fuse(body, [ring] + cad.polar_copies(hook, p.n_clips, 180.0 / p.n_clips))
    return cad.finish(body, "hub_cap")


def _interfaces_cap(p: HubCapParams) -> tuple[Interface, ...]:
    top = _cap_paths(p)[0][0][1]
    out = [
        Interface("mating_plane", "rim", (-(p.radius - p.wall / 2), 0.0, 0.0), (0.0, 0.0, -1.0)),
        Interface("mounting_face", "emblem" if p.recess else "crown", (0.0, 0.0, top), (0.0, 0.0, 1.0)),
    ]
    if p.snap:
        rc = _ring_radius(p)
        ring = (-(rc + p.ring_thickness / 2), 0.0, -p.ring_depth)
        out.append(Interface("mating_plane", "clip_ring", ring, (0.0, 0.0, -1.0)))
    return tuple(out)


def _features_cap(p: HubCapParams) -> PartFeatures:
    blends = [r for r in _cap_paths(p)[1] if r > 0]
    spokes = p.n_windows if p.window_style == 2 else 0
    return PartFeatures(
        n_cutouts=spokes + int(p.valve_notch),
        n_vent_slots=p.n_windows if p.window_style == 1 else 0,
        n_spokes=spokes,
        fillet_radius=min(blends) if blends else 0.0,
        wall=p.wall,
        is_axisymmetric_base=True,
        is_hollow=True,
        has_snap_features=p.snap,
        has_dome=True,
        has_recess=p.recess,
        has_lip=p.lip,
        continuity=blend_continuity(has_g1=p.blend_kind == 1, has_g2=p.blend_kind == 2),
    )


HUB_CAP = Family(
    name="hub_cap",
    category="vehicle",
    params_type=HubCapParams,
    sample=_sample_cap,
    build=_build_cap,
    interfaces=_interfaces_cap,
    features=_features_cap,
    description="crowned wheel cover: spoke windows or vents, emblem recess, snap clip ring, lip, valve notch",
)
