"""Appliance part families: control knob, L / U mounting bracket.

Part frames (mm): the knob is a solid of revolution about +z with its skirt
rim at z = 0, pointer mark towards +x and set screw from -x; the bracket's
base plate lies on z = 0, bent up into one leg at x = 0 (L) or two legs at
x = +-base_length / 2 (U), and is centred on y = 0. Hole and shaft axes point
into the hole, face directions point out of the part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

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

__all__ = ["ControlKnobParams", "MountingBracketParams", "CONTROL_KNOB", "MOUNTING_BRACKET"]


# --------------------------------------------------------------------------
# control_knob
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class ControlKnobParams:
    """Hollow control knob with a D- or round shaft bore in a central boss (mm)."""

    radius: float = param_range(20, 45, doc="outer body radius at the rim")
    height: float = param_range(18, 45, doc="height of the top edge")
    wall: float = param_range(1.8, 3.5, doc="side wall thickness")
    top_thickness: float = param_range(2.5, 5, doc="top thickness")
    draft_deg: float = param_range(0, 8, "deg", doc="side wall draft (inward towards the top), 0 = none")
    blend_kind: int = param_range(0, 2, "choice", True, doc="blends: 0 sharp, 1 arcs (G1), 2 G2")
    top_blend: float = param_range(1, 8, doc="top edge blend radius")
    dome: bool = param_range(0, 1, "flag", True, doc="spherical-cap top (not with G2 blends)")
    dome_height: float = param_range(1.5, 6, doc="dome rise above the top edge")
    boss_radius: float = param_range(5, 9, doc="shaft boss radius")
    boss_inset: float = param_range(0, 3, doc="boss end height above the rim")
    boss_blend: float = param_range(0.5, 2.5, doc="boss-to-top blend radius")
    shaft_radius: float = param_range(2.5, 4, doc="shaft bore radius")
    d_flat: bool = param_range(0, 1, "flag", True, doc="D-shaped bore, else round bore and set screw")
    flat_depth: float = param_range(0.5, 1.5, doc="depth of the D flat")
    bore_depth: float = param_range(8, 25, doc="bore depth")
    set_screw_radius: float = param_range(1.25, 2, doc="radial set screw hole radius")
    grip_style: int = param_range(0, 2, "choice", True, doc="grip: 0 smooth, 1 ribs, 2 V grooves")
    n_grip: int = param_range(12, 40, "count", True, doc="number of ribs or grooves")
    grip_width: float = param_range(1.2, 3, doc="rib or groove width")
    grip_depth: float = param_range(0.6, 2.0, doc="rib height or groove depth")
    collar: bool = param_range(0, 1, "flag", True, doc="skirt collar at the rim")
    collar_width: float = param_range(2, 6, doc="collar extent beyond the body")
    collar_height: float = param_range(2, 6, doc="collar height")
    pointer: bool = param_range(0, 1, "flag", True, doc="radial pointer groove on the top towards +x")
    pointer_width: float = param_range(1.2, 2.5, doc="pointer groove width")
    pointer_depth: float = param_range(0.6, 1.5, doc="pointer groove depth")


def _knob_k(p: ControlKnobParams) -> float:
    return G2_SETBACK if p.blend_kind == 2 else 1.0


def _r_out(p: ControlKnobParams, z: float) -> float:
    return p.radius - z * math.tan(math.radians(p.draft_deg))


def _r_in(p: ControlKnobParams, z: float) -> float:
    return _r_out(p, z) - p.wall / math.cos(math.radians(p.draft_deg))


def _knob_blends(p: ControlKnobParams) -> tuple[float, float, float]:
    """Top edge, inner top corner and boss blend radii (0 = sharp), mm."""
    if p.blend_kind == 0:
        return 0.0, 0.0, 0.0
    inner = p.top_blend - p.wall
    return p.top_blend, inner if inner >= 0.5 else 0.0, p.boss_blend


def _grip_span(p: ControlKnobParams) -> tuple[float, float]:
    """z range of the grip ribs / grooves, mm."""
    low = (p.collar_height if p.collar else 0.0) + 1.0
    return low, p.height - 1.5 * _knob_k(p) * _knob_blends(p)[0] - 1.0


def _pointer_span(p: ControlKnobParams) -> tuple[float, float]:
    """Radial range of the pointer groove, mm."""
    r_top = _r_out(p, p.height)
    return 0.35 * r_top, r_top - _knob_k(p) * _knob_blends(p)[0] - 1.0


def _boss_length(p: ControlKnobParams) -> float:
    return p.height - p.top_thickness - p.boss_inset


def _set_screw_z(p: ControlKnobParams) -> float:
    return p.boss_inset + p.bore_depth / 2


def _repair_knob(v: dict[str, Any]) -> dict[str, Any] | None:
    for k in ("dome", "d_flat", "collar", "pointer"):
        v[k] = bool(v[k])
    v["draft_deg"] = v["draft_deg"] if v["draft_deg"] >= 1.0 else 0.0
    v["dome"] = v["dome"] and v["blend_kind"] != 2
    p = ControlKnobParams(**v)
    r_top = _r_out(p, p.height)
    side = p.height - (p.collar_height if p.collar else 0.0)
    v["top_blend"] = min(v["top_blend"], side / 3, r_top / 3)
    v["shaft_radius"] = min(v["shaft_radius"], v["boss_radius"] - 2.0)
    v["flat_depth"] = min(v["flat_depth"], 0.4 * v["shaft_radius"])
    v["bore_depth"] = min(v["bore_depth"], _boss_length(p) - 2.0)
    v["set_screw_radius"] = min(v["set_screw_radius"], v["bore_depth"] / 2 - 1.0)
    v["pointer_depth"] = min(v["pointer_depth"], v["top_thickness"] - 1.5)
    v["grip_depth"] = min(v["grip_depth"], v["wall"] - 1.0) if v["grip_style"] == 2 else v["grip_depth"]
    # booleans on the drafted (conical) side cost ~25 ms a rib, on a cylinder ~3 ms
    most = 20 if v["draft_deg"] > 0 else 40
    v["n_grip"] = min(v["n_grip"], most, int(2 * math.pi * r_top // (v["grip_width"] + 2.0)))
    p = ControlKnobParams(**v)
    top, inner, boss = _knob_blends(p)
    k = _knob_k(p)
    cavity_gap = _r_in(p, p.height - p.top_thickness) - p.boss_radius
    if cavity_gap < 4.0 + k * (inner + boss) or _boss_length(p) < 10.0:
        return None
    low, high = _grip_span(p)
    if high - low < 6.0:
        v["grip_style"] = 0
    r1, r2 = _pointer_span(p)
    v["pointer"] = v["pointer"] and r2 - r1 >= 5.0
    if max(2 * (p.radius + (p.collar_width if p.collar else 0.0)), p.height) < 50.0:
        return None
    volume = 2 * math.pi * p.radius * p.height * p.wall + math.pi * r_top**2 * p.top_thickness
    volume += math.pi * p.boss_radius**2 * _boss_length(p)
    if p.collar:
        volume += math.pi * ((p.radius + p.collar_width) ** 2 - p.radius**2) * p.collar_height
    return v if 10.0 <= volume / 1000.0 <= 300.0 else None


def _sample_knob(rng: np.random.Generator) -> ControlKnobParams:
    return sample_constrained(ControlKnobParams, rng, _repair_knob)


def _build_knob(p: ControlKnobParams) -> Solid:
    from build123d import Vector

    from generators import _cad as cad

    H, tt, zb = p.height, p.top_thickness, p.boss_inset
    top, inner, boss = _knob_blends(p)
    r_top = _r_out(p, H)
    rb, ceiling = p.boss_radius, H - tt
    points = [(0.0, zb), (rb, zb), (rb, ceiling), (_r_in(p, ceiling), ceiling), (_r_in(p, 0.0), 0.0)]
    radii = [0.0, 0.0, boss, inner, 0.0]
    if p.collar:
        rc, hc = p.radius + p.collar_width, p.collar_height
        points += [(rc, 0.0), (rc, hc), (_r_out(p, hc), hc)]
        radii += [0.0, 0.0, 0.0]
    else:
        points.append((p.radius, 0.0))
        radii.append(0.0)
    points.append((r_top, H))
    g2 = p.blend_kind == 2
    if p.dome:
        hd = p.dome_height
        sphere = (r_top**2 + hd**2) / (2 * hd)
        centre = H + hd - sphere
        half = 0.5 * math.atan2(r_top, H - centre)
        mid = (sphere * math.sin(half), centre + sphere * math.cos(half))
        edges = cad.polyline_edges(points, radii + [0.0], g2=g2, closed=False)
        edges += [cad.arc_edge((r_top, H), mid, (0.0, H + hd)), cad.line_edge((0.0, H + hd), (0.0, zb))]
        face = cad.face_from_edges(edges)
        if top > 0:
            corner = [v for v in face.vertices() if (Vector(v) - Vector(r_top, 0.0, H)).length < 1e-6]
            face = face.fillet_2d(top, corner)
    else:
        face = cad.profile_face(points + [(0.0, H)], radii + [top, 0.0], g2=g2)
    body = cad.revolve_z(face)

    # ribs and grooves are thin sectors of revolution: every intersection with
    # the drafted side is then a line or a circle (planar cuts of the cone are slow)
    low, high = _grip_span(p)
    d_in, d_out = (-0.5 * p.wall, p.grip_depth) if p.grip_style == 1 else (-p.grip_depth, 1.0)
    r_low, r_high = _r_out(p, low), _r_out(p, high)
    sector = cad.profile_face(
        [(r_low + d_in, low), (r_low + d_out, low), (r_high + d_out, high), (r_high + d_in, high)]
    )
    angle = math.degrees(p.grip_width / r_high)
    grip = cad.polar_copies(cad.revolve_z(sector, angle), p.n_grip) if p.grip_style else []
    if p.grip_style == 1:
        body = cad.fuse(body, grip)
    cuts = grip if p.grip_style == 2 else []
    bore = cad.cylinder(p.shaft_radius, (0.0, 0.0, zb - 1.0), (0.0, 0.0, zb + p.bore_depth))
    if p.d_flat:
        rs = p.shaft_radius
        flat = cad.box(rs - p.flat_depth, rs + 1.0, -rs - 1.0, rs + 1.0, zb - 2.0, zb + p.bore_depth + 1.0)
        bore = cad.cut(bore, [flat])
    else:
        z = _set_screw_z(p)
        outside = -(p.radius + p.collar_width + 2.0)
        cuts.append(cad.cylinder(p.set_screw_radius, (outside, 0.0, z), (0.0, 0.0, z)))
    cuts.append(bore)
    if p.pointer:
        r1, r2 = _pointer_span(p)
        w = p.pointer_width / 2
        cuts.append(cad.box(r1, r2, -w, w, H - p.pointer_depth, H + p.dome_height + 1.0))
    return cad.finish(cad.cut(body, cuts), "control_knob")


def _interfaces_knob(p: ControlKnobParams) -> tuple[Interface, ...]:
    rim_r = _r_in(p, 0.0) + 0.5 * p.wall
    out = [
        Interface("shaft_axis", "shaft_bore", (0.0, 0.0, p.boss_inset), (0.0, 0.0, 1.0), p.shaft_radius),
        Interface("mounting_face", "rim", (0.0, rim_r, 0.0), (0.0, 0.0, -1.0)),
    ]
    if not p.d_flat:
        z = _set_screw_z(p)
        r = p.radius + p.collar_width if p.collar and z < p.collar_height else _r_out(p, z)
        low, high = _grip_span(p)
        if p.grip_style == 2 and p.n_grip % 2 == 0 and low <= z <= high:
            r -= p.grip_depth  # a groove is centred on -x (copies at 360 k / n): the screw enters its floor
        out.append(Interface("hole_axis", "set_screw", (-r, 0.0, z), (1.0, 0.0, 0.0), p.set_screw_radius))
    return tuple(out)


def _features_knob(p: ControlKnobParams) -> PartFeatures:
    top = _knob_blends(p)[0]
    return PartFeatures(
        n_through_holes=0 if p.d_flat else 1,
        hole_radii=() if p.d_flat else (p.set_screw_radius,),
        n_bosses=1,
        n_ribs=p.n_grip if p.grip_style == 1 else 0,
        fillet_radius=top,
        wall=p.wall,
        is_axisymmetric_base=True,
        is_hollow=True,
        has_d_flat=p.d_flat,
        has_grip_texture=p.grip_style > 0,
        has_pointer_mark=p.pointer,
        has_dome=p.dome,
        has_collar=p.collar,
        has_draft=p.draft_deg > 0,
        continuity=blend_continuity(has_g1=p.blend_kind == 1, has_g2=p.blend_kind == 2),
    )


CONTROL_KNOB = Family(
    name="control_knob",
    category="appliance",
    params_type=ControlKnobParams,
    sample=_sample_knob,
    build=_build_knob,
    interfaces=_interfaces_knob,
    features=_features_knob,
    description="hollow control knob: drafted skirt, grip ribs or grooves, D or round bore, pointer, dome",
)


# --------------------------------------------------------------------------
# mounting_bracket
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class MountingBracketParams:
    """Bent sheet bracket, L (one leg) or U (two legs), extruded along y (mm)."""

    u_shape: bool = param_range(0, 1, "flag", True, doc="two legs (U), else one (L)")
    base_length: float = param_range(60, 260, doc="base plate length along x")
    leg_height: float = param_range(30, 160, doc="leg height along z (the +x leg of a U)")
    second_leg_ratio: float = param_range(0.4, 1.0, "ratio", doc="U: -x leg height / leg height (above 0.9: equal)")
    width: float = param_range(30, 140, doc="bracket width along y")
    leg_width_ratio: float = param_range(0.5, 1.0, "ratio", doc="leg width above the bend / width (above 0.9: 1)")
    leg_offset: float = param_range(-1, 1, "ratio", doc="leg position along y / free travel")
    thickness: float = param_range(2, 8, doc="plate thickness")
    bend_kind: int = param_range(0, 2, "choice", True, doc="bend: 0 sharp, 1 arc (G1), 2 G2")
    bend_radius: float = param_range(1, 12, doc="inner bend radius")
    corner_style: int = param_range(0, 2, "choice", True, doc="free corners: 0 sharp, 1 rounded, 2 chamfered")
    corner_size: float = param_range(2, 15, doc="corner radius or chamfer length")
    n_ribs: int = param_range(0, 3, "count", True, doc="gusset ribs per bend")
    rib_thickness: float = param_range(2, 8, doc="gusset thickness")
    rib_size: float = param_range(15, 60, doc="gusset leg length beyond the bend")
    n_hole_cols: int = param_range(0, 4, "count", True, doc="base hole columns along x")
    n_hole_rows: int = param_range(1, 2, "count", True, doc="base hole rows along y")
    hole_radius: float = param_range(2, 5, doc="mounting hole radius")
    n_leg_holes: int = param_range(0, 3, "count", True, doc="holes in a row across each leg")
    slot: bool = param_range(0, 1, "flag", True, doc="adjustment slot along y in the (+x) leg, not its holes")
    slot_length: float = param_range(10, 50, doc="slot centre-to-centre length")
    slot_width: float = param_range(4, 10, doc="slot width")
    slot_offset: float = param_range(-1, 1, "ratio", doc="slot position along y / free travel")


def _bend(p: MountingBracketParams) -> tuple[float, float]:
    """Inner bend radius (0 = sharp) and blend setback factor."""
    return (0.0, 1.0) if p.bend_kind == 0 else (p.bend_radius, G2_SETBACK if p.bend_kind == 2 else 1.0)


def _edge_margin(p: MountingBracketParams, radius: float) -> float:
    """Distance from a free edge to a hole axis, mm."""
    return max(radius + 3.0, p.corner_size + radius) if p.corner_style else radius + 3.0


def _clear_of_bend(p: MountingBracketParams, radius: float) -> float:
    """Distance from the outer face of a leg to the nearest hole axis, mm."""
    ri, k = _bend(p)
    return p.thickness + k * ri + (p.rib_size if p.n_ribs else 0.0) + radius + 3.0


def _spread(lo: float, hi: float, n: int) -> list[float]:
    return [0.5 * (lo + hi)] if n == 1 else list(np.linspace(lo, hi, n)) if n > 1 else []


def _legs(p: MountingBracketParams) -> list[tuple[float, float, float]]:
    """(outer face x, outward normal x, height) of each leg, mm."""
    if p.u_shape:
        half = p.base_length / 2
        return [(half, 1.0, p.leg_height), (-half, -1.0, p.second_leg_ratio * p.leg_height)]
    return [(0.0, -1.0, p.leg_height)]


def _leg_span(p: MountingBracketParams) -> tuple[float, float]:
    """Centre y and half width of the legs above the bend, mm."""
    half = p.leg_width_ratio * p.width / 2
    return p.leg_offset * (p.width / 2 - half), half


def _base_holes(p: MountingBracketParams) -> list[tuple[float, float]]:
    """Base hole axes (x, y), mm."""
    rh, e = p.hole_radius, _edge_margin(p, p.hole_radius)
    if p.u_shape:
        half = p.base_length / 2 - _clear_of_bend(p, rh)
        xs = _spread(-half, half, p.n_hole_cols)
    else:
        xs = _spread(_clear_of_bend(p, rh), p.base_length - e, p.n_hole_cols)
    ys = [0.0] if p.n_hole_rows == 1 else [-(p.width / 2 - e), p.width / 2 - e]
    return [(x, y) for x in xs for y in ys]


def _leg_z(p: MountingBracketParams, radius: float, height: float) -> float:
    """Height of the leg holes or slot of ``radius`` on a leg of ``height``, mm."""
    return 0.5 * (_clear_of_bend(p, radius) + height - _edge_margin(p, radius))


def _leg_hole_ys(p: MountingBracketParams) -> list[float]:
    yc, half = _leg_span(p)
    e = _edge_margin(p, p.hole_radius)
    return _spread(yc - (half - e), yc + (half - e), p.n_leg_holes)


def _slot_y(p: MountingBracketParams) -> float:
    yc, half = _leg_span(p)
    return yc + p.slot_offset * (half - _edge_margin(p, p.slot_width / 2) - p.slot_length / 2)


def _repair_bracket(v: dict[str, Any]) -> dict[str, Any] | None:
    v["u_shape"], v["slot"] = bool(v["u_shape"]), bool(v["slot"])
    t, a, b, w = v["thickness"], v["base_length"], v["leg_height"], v["width"]
    if max(a, b, w) < 100.0:
        return None
    for key in ("second_leg_ratio", "leg_width_ratio"):
        v[key] = 1.0 if v[key] > 0.9 else v[key]
    if not v["u_shape"]:
        v["second_leg_ratio"] = 1.0
    travel = (1.0 - v["leg_width_ratio"]) * w / 2
    if travel == 0.0:
        v["leg_offset"] = 0.0
    elif travel * (1.0 - abs(v["leg_offset"])) < 2.0:  # flush with a side rather than a sliver
        v["leg_offset"] = math.copysign(1.0, v["leg_offset"])
    b_low, leg_w = b * v["second_leg_ratio"], w * v["leg_width_ratio"]
    k = G2_SETBACK if v["bend_kind"] == 2 else 1.0
    v["bend_radius"] = min(v["bend_radius"], (b_low - 8.0) / (2 * k) - t)
    v["corner_size"] = min(v["corner_size"], leg_w / 4)
    v["rib_thickness"] = min(v["rib_thickness"], leg_w / (v["n_ribs"] + 1) - 2.0)
    v["n_ribs"] = v["n_ribs"] if v["rib_thickness"] >= 2.0 else 0
    v["rib_thickness"] = max(v["rib_thickness"], 2.0)
    v["rib_size"] = min(v["rib_size"], 0.4 * (b_low - t), 0.4 * (a / (2 if v["u_shape"] else 1) - t))
    if v["bend_radius"] < 1.0 or v["rib_size"] < 15.0:
        return None
    p = MountingBracketParams(**v)
    rh = p.hole_radius
    span = (a - 2 * _clear_of_bend(p, rh)) if p.u_shape else (a - _edge_margin(p, rh) - _clear_of_bend(p, rh))
    v["n_hole_cols"] = 0 if span < 0 else min(p.n_hole_cols, 1 + int(span // (2 * rh + 4.0)))
    if w / 2 - _edge_margin(p, rh) < rh + 2.0:
        v["n_hole_rows"] = 1
    leg_free = b_low - _edge_margin(p, rh) - _clear_of_bend(p, rh)
    across = leg_w - 2 * _edge_margin(p, rh)
    fits = 1 + int(across // (2 * rh + 4.0)) if leg_free >= 0 and across >= 0 else 0
    v["n_leg_holes"] = min(p.n_leg_holes, fits)
    if p.slot:
        travel = leg_w / 2 - _edge_margin(p, p.slot_width / 2) - p.slot_width / 2
        slot_free = b - _edge_margin(p, p.slot_width / 2) - _clear_of_bend(p, p.slot_width / 2)
        v["slot"] = 2 * travel >= 10.0 and slot_free >= 0
        v["slot_length"] = float(np.clip(2 * travel, 10.0, p.slot_length))
    legs = _legs(p)
    volume = (a * w + sum(leg_w * h for _, _, h in legs)) * t
    volume += len(legs) * p.n_ribs * 0.5 * (p.rib_size + p.bend_radius) ** 2 * p.rib_thickness
    return v if 55.0 <= volume / 1000.0 <= 290.0 else None


def _sample_bracket(rng: np.random.Generator) -> MountingBracketParams:
    return sample_constrained(MountingBracketParams, rng, _repair_bracket)


def _build_bracket(p: MountingBracketParams) -> Solid:
    from generators import _cad as cad

    t, a, w = p.thickness, p.base_length, p.width
    ri, k = _bend(p)
    legs = _legs(p)
    if p.u_shape:
        h, b1, b2 = a / 2, legs[0][2], legs[1][2]
        points = [(-h, 0.0), (h, 0.0), (h, b1), (h - t, b1), (h - t, t), (-h + t, t), (-h + t, b2), (-h, b2)]
        radii = [ri + t, ri + t, 0.0, 0.0, ri, ri, 0.0, 0.0] if ri else None
    else:
        b1 = legs[0][2]
        points = [(0.0, 0.0), (a, 0.0), (a, t), (t, t), (t, b1), (0.0, b1)]
        radii = [ri + t, 0.0, 0.0, ri, 0.0, 0.0] if ri else None
    profile = cad.profile_face(points, radii, g2=p.bend_kind == 2)
    body = cad.translated(cad.extrude(profile, (0.0, w, 0.0)), (0.0, -w / 2, 0.0))
    yc, half = _leg_span(p)
    if p.leg_width_ratio < 1.0:  # narrow the legs above the bend
        z_cut, trims = t + k * ri, []
        for face_x, normal, height in legs:
            x0, x1 = sorted((face_x + normal, face_x - normal * (t + 1.0)))
            for y0, y1 in ((-w / 2 - 1.0, yc - half), (yc + half, w / 2 + 1.0)):
                if y1 - y0 > 1.0 + 1e-6:
                    trims.append(cad.box(x0, x1, y0, y1, z_cut, height + 1.0))
        body = cad.cut(body, trims)

    tops = [(min(x, x - n * t) - 1e-6, max(x, x - n * t) + 1e-6, height) for x, n, height in legs]

    def free_corner(q0: np.ndarray, q1: np.ndarray) -> bool:
        """Edges across the thickness at the free corners: leg tops and the L's base tip."""
        if abs(q1[1] - q0[1]) > 1e-6:
            return False
        leg_side = abs(abs(q0[1] - yc) - half) < 1e-6 and abs(q1[2] - q0[2]) < 1e-6
        if leg_side and any(lo <= q0[0] <= hi and abs(q0[2] - h) < 1e-6 for lo, hi, h in tops):
            return True
        tip = abs(q0[0] - a) < 1e-6 and abs(q1[0] - a) < 1e-6 and abs(abs(q0[1]) - w / 2) < 1e-6
        return tip and not p.u_shape

    if p.corner_style == 1:
        body = cad.fillet(body, cad.edges_where(body, free_corner), p.corner_size)
    elif p.corner_style == 2:
        body = cad.chamfer(body, cad.edges_where(body, free_corner), p.corner_size)

    if p.n_ribs:
        g, ov, tr = ri + p.rib_size, 0.5, p.rib_thickness
        gusset = cad.profile_face([(-ov, -ov), (g, -ov), (-ov, g)])
        gusset = cad.translated(cad.extrude(gusset, (0.0, tr, 0.0)), (0.0, -tr / 2, 0.0))
        ribs = [
            cad.placed(gusset, (face_x - normal * t, y, t), (-normal, 0, 0), (0, 0, 1))
            for face_x, normal, _ in legs
            for y in _spread(yc - half, yc + half, p.n_ribs + 2)[1:-1]
            for j in range(p.n_ribs)
        ]
        body = cad.fuse(body, ribs)

    cuts = [cad.cylinder(p.hole_radius, (x, y, -1.0), (x, y, t + 1.0)) for x, y in _base_holes(p)]
    for i, (face_x, normal, height) in enumerate(legs):
        x0, x1 = face_x + normal, face_x - normal * (t + 1.0)
        if p.slot and i == 0:
            r, y, half_len = p.slot_width / 2, _slot_y(p), p.slot_length / 2
            z = _leg_z(p, r, height)
            cuts += [
                cad.box(min(x0, x1), max(x0, x1), y - half_len, y + half_len, z - r, z + r),
                cad.cylinder(r, (x0, y - half_len, z), (x1, y - half_len, z)),
                cad.cylinder(r, (x0, y + half_len, z), (x1, y + half_len, z)),
            ]
        else:
            z = _leg_z(p, p.hole_radius, height)
            cuts += [cad.cylinder(p.hole_radius, (x0, y, z), (x1, y, z)) for y in _leg_hole_ys(p)]
    return cad.finish(cad.cut(body, cuts), "mounting_bracket")


def _interfaces_bracket(p: MountingBracketParams) -> tuple[Interface, ...]:
    if p.u_shape:
        out = [Interface("mounting_face", "base", (0.0, p.width / 2 - 1.0, 0.0), (0.0, 0.0, -1.0))]
    else:
        out = [Interface("mounting_face", "base", (p.base_length - 1.0, 0.0, 0.0), (0.0, 0.0, -1.0))]
    face_x, normal, height = _legs(p)[0]
    out.append(Interface("mounting_face", "leg", (face_x, _leg_span(p)[0], height - 1.0), (normal, 0.0, 0.0)))
    out += [
        Interface("hole_axis", f"base_{k}", (x, y, 0.0), (0.0, 0.0, 1.0), p.hole_radius)
        for k, (x, y) in enumerate(_base_holes(p))
    ]
    for i, (face_x, normal, height) in enumerate(_legs(p)):
        if not (p.slot and i == 0):
            z = _leg_z(p, p.hole_radius, height)
            out += [
                Interface("hole_axis", f"leg{i}_{k}", (face_x, y, z), (-normal, 0.0, 0.0), p.hole_radius)
                for k, y in enumerate(_leg_hole_ys(p))
            ]
    return tuple(out)


def _bracket_holes(p: MountingBracketParams) -> int:
    legs_with_holes = len(_legs(p)) - (1 if p.slot else 0)
    return len(_base_holes(p)) + legs_with_holes * len(_leg_hole_ys(p))


def _bracket_pattern(p: MountingBracketParams) -> str:
    cols, rows = p.n_hole_cols, p.n_hole_rows
    if cols >= 2 and rows == 2:
        return "rectangular"
    if (cols >= 2 and rows == 1) or (cols == 1 and rows == 2) or (cols == 0 and p.n_leg_holes >= 2):
        return "linear"
    return "none"


def _features_bracket(p: MountingBracketParams) -> PartFeatures:
    ri, _ = _bend(p)
    n_holes = _bracket_holes(p)
    return PartFeatures(
        n_through_holes=n_holes,
        hole_radii=(p.hole_radius,) if n_holes else (),
        n_ribs=p.n_ribs * len(_legs(p)),
        fillet_radius=ri if ri else (p.corner_size if p.corner_style == 1 else 0.0),
        chamfer=p.corner_size if p.corner_style == 2 else 0.0,
        wall=p.thickness,
        has_slot=p.slot,
        bolt_pattern=_bracket_pattern(p),
        continuity=blend_continuity(has_g1=p.bend_kind == 1 or p.corner_style == 1, has_g2=p.bend_kind == 2),
    )


MOUNTING_BRACKET = Family(
    name="mounting_bracket",
    category="appliance",
    params_type=MountingBracketParams,
    sample=_sample_bracket,
    build=_build_bracket,
    interfaces=_interfaces_bracket,
    features=_features_bracket,
    description="L or U sheet bracket: bend, offset legs, gussets, hole rows, slot, rounded or chamfered corners",
)
