"""Electronics part families: device housing shell, micro-motor can, radome.

Part frames (mm): the shell is centred on the z axis with its rim or base at
z = 0 and its top at z = height; the motor can and the radome are solids of
revolution about +z with their mounting face at z = 0. Hole and shaft axes
point into the hole, face directions point out of the part.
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

__all__ = [
    "DeviceShellParams",
    "MotorCanParams",
    "RadomeParams",
    "DEVICE_SHELL",
    "MOTOR_CAN",
    "RADOME",
]

BOSS_GAP = 1.5  # mm, clearance between a screw boss and the side walls


# --------------------------------------------------------------------------
# device_shell
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class DeviceShellParams:
    """Rounded-rectangle housing shell (mm)."""

    length: float = param_range(100, 300, doc="outer size along x")
    width: float = param_range(50, 180, doc="outer size along y")
    height: float = param_range(15, 60, doc="outer size along z")
    wall: float = param_range(1.5, 4.0, doc="wall thickness")
    corner_radius: float = param_range(3, 25, doc="plan radius of the vertical outer corners")
    top_fillet: float = param_range(0, 10, doc="radius of the top outer edges, 0 = sharp")
    open_bottom: bool = param_range(0, 1, "flag", True, doc="cavity open at z = 0, else a closed box")
    boss_layout: int = param_range(0, 2, "choice", True, doc="bosses: 0 none, 1 two on a diagonal, 2 four")
    boss_radius: float = param_range(3, 5.5, doc="screw boss radius")
    boss_hole_radius: float = param_range(1.0, 2.0, doc="blind screw hole radius")
    n_ports: int = param_range(0, 4, "count", True, doc="port cut-outs in the +x end wall")
    port_width: float = param_range(6, 20, doc="port size along y")
    port_height: float = param_range(3, 10, doc="port size along z")
    ports_both_ends: bool = param_range(0, 1, "flag", True, doc="mirror the ports into the -x end wall")
    n_vents: int = param_range(0, 12, "count", True, doc="vent slots in each long wall")
    vent_width: float = param_range(1.5, 3, doc="vent slot width")
    vent_height: float = param_range(5, 25, doc="vent slot height")
    recess: int = param_range(0, 2, "choice", True, doc="top recess: 0 none, 1 centred, 2 offset to -x")
    recess_depth: float = param_range(0.5, 2, doc="top recess depth")
    recess_size: float = param_range(0.3, 0.8, "ratio", doc="recess size / flat top size")
    lip: bool = param_range(0, 1, "flag", True, doc="mating lip below the open rim")
    lip_height: float = param_range(1.5, 4, doc="lip height below z = 0")


def _shell_band(p: DeviceShellParams) -> tuple[float, float]:
    """z range of the straight side walls available to ports and vents (mm)."""
    low = 2.0 if p.open_bottom else p.wall + 1.0
    return low, p.height - max(p.wall, p.top_fillet) - 1.0


def _repair_shell(v: dict[str, Any]) -> dict[str, Any] | None:
    L, W, H, w = v["length"], v["width"], v["height"], v["wall"]
    if W > 0.9 * L:
        return None
    for key in ("open_bottom", "ports_both_ends", "lip"):
        v[key] = bool(v[key])
    rc = v["corner_radius"] = float(np.clip(v["corner_radius"], w + 1.0, 0.5 * min(L, W) - 5.0))
    rf = v["top_fillet"]
    v["top_fillet"] = 0.0 if rf < 1.5 else min(rf, rc - 1.0, H / 3.0)
    v["boss_hole_radius"] = min(v["boss_hole_radius"], v["boss_radius"] - 1.5)
    low, high = _shell_band(DeviceShellParams(**v))
    band = high - low
    if band < 3.0:
        v["n_ports"] = v["n_vents"] = 0
    v["port_height"] = min(v["port_height"], band) if band >= 3.0 else 3.0
    v["vent_height"] = min(v["vent_height"], band) if band >= 5.0 else 5.0
    if band < 5.0:
        v["n_vents"] = 0
    flat_end = W - 2.0 * rc - 2.0
    v["n_ports"] = max(0, min(v["n_ports"], int((flat_end - 3.0) // (v["port_width"] + 3.0))))
    v["ports_both_ends"] = v["ports_both_ends"] and v["n_ports"] > 0
    v["n_vents"] = max(0, min(v["n_vents"], int((L - 2.0 * rc - 4.0) // (v["vent_width"] + 3.0))))
    v["recess_depth"] = min(v["recess_depth"], w - 1.0)
    v["lip"] = v["lip"] and v["open_bottom"]
    area = 2.0 * (L * W + L * H + W * H) - (L * W if v["open_bottom"] else 0.0)
    return v if 55.0 <= area * w / 1000.0 <= 290.0 else None


def _sample_shell(rng: np.random.Generator) -> DeviceShellParams:
    return sample_constrained(DeviceShellParams, rng, _repair_shell)


def _boss_centres(p: DeviceShellParams) -> list[tuple[float, float]]:
    """Screw boss axes (x, y), mm, clear of the walls by BOSS_GAP."""
    if p.boss_layout == 0:
        return []
    xi, yi, rci = p.length / 2 - p.wall, p.width / 2 - p.wall, p.corner_radius - p.wall
    d = rci - p.boss_radius - BOSS_GAP
    if d > 0:  # on the diagonal of the corner arc
        x, y = xi - rci + d / math.sqrt(2.0), yi - rci + d / math.sqrt(2.0)
    else:
        x, y = xi - p.boss_radius - BOSS_GAP, yi - p.boss_radius - BOSS_GAP
    corners = [(1, 1), (-1, -1)] if p.boss_layout == 1 else [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    return [(sx * x, sy * y) for sx, sy in corners]


def _boss_span(p: DeviceShellParams) -> tuple[float, float, float]:
    """Boss bottom z, boss top z and blind-hole mouth z, mm."""
    top = p.height - p.wall + 0.5
    if p.open_bottom:
        return 2.0, top, 2.0
    return p.wall - 0.5, top, 0.0


def _recess_box(p: DeviceShellParams) -> tuple[float, float, float, float]:
    """Recess centre x, half sizes (x, y) and corner radius, mm."""
    margin = max(p.corner_radius, p.top_fillet) + 2.0
    ax, ay = p.length / 2 - margin, p.width / 2 - margin
    hx, hy = p.recess_size * ax, p.recess_size * ay
    cx = -(ax - hx) if p.recess == 2 else 0.0
    return cx, hx, hy, 0.3 * min(hx, hy)


def _build_shell(p: DeviceShellParams) -> Solid:
    from generators import _cad as cad

    L, W, H, w, rc, rf = p.length, p.width, p.height, p.wall, p.corner_radius, p.top_fillet

    def top_edges(z: float):
        return lambda a, b: a[2] > z - 1e-6 and b[2] > z - 1e-6

    outer = cad.prism_xy(cad.rounded_rect_face(L / 2, W / 2, rc), 0.0, H)
    if rf > 0:
        outer = cad.fillet(outer, cad.edges_where(outer, top_edges(H)), rf)
    inner_outline = cad.rounded_rect_face(L / 2 - w, W / 2 - w, rc - w)
    cavity = cad.prism_xy(inner_outline, -1.0 if p.open_bottom else w, H - w)
    inner_fillet = rf - w if rf - w >= 1.0 else 0.0
    if inner_fillet > 0:
        cavity = cad.fillet(cavity, cad.edges_where(cavity, top_edges(H - w)), inner_fillet)
    body = cad.cut(outer, [cavity])

    z_boss0, z_boss1, z_mouth = _boss_span(p)
    adds = [cad.cylinder(p.boss_radius, (x, y, z_boss0), (x, y, z_boss1)) for x, y in _boss_centres(p)]
    if p.lip:
        ring = cad.prism_xy(cad.rounded_rect_face(L / 2 - w / 2, W / 2 - w / 2, rc - w / 2), -p.lip_height, 0.5)
        adds.append(cad.cut(ring, [cad.prism_xy(inner_outline, -p.lip_height - 1, 1.0)]))
    body = cad.fuse(body, adds)

    hole_depth = 0.6 * (z_boss1 - z_boss0) + (z_boss0 - z_mouth)
    cuts = [
        cad.cylinder(p.boss_hole_radius, (x, y, z_mouth - 1.0), (x, y, z_mouth + hole_depth))
        for x, y in _boss_centres(p)
    ]
    low, high = _shell_band(p)
    zc = 0.5 * (low + high)
    pitch = p.port_width + 3.0
    port_corner = 0.25 * min(p.port_width, p.port_height)
    port = cad.extrude(cad.rounded_rect_face(p.port_width / 2, p.port_height / 2, port_corner), (0, 0, w + 1.5))
    for k in range(p.n_ports):
        y = (k - (p.n_ports - 1) / 2) * pitch
        cuts.append(cad.placed(port, (L / 2 - w - 0.5, y, zc), (0, 1, 0), (1, 0, 0)))
        if p.ports_both_ends:
            cuts.append(cad.placed(port, (-L / 2 + w + 0.5, y, zc), (0, 1, 0), (-1, 0, 0)))
    vent_outline = cad.rounded_rect_face(p.vent_width / 2, p.vent_height / 2, p.vent_width / 2)
    vent = cad.extrude(vent_outline, (0, 0, w + 1.5))
    for k in range(p.n_vents):
        x = (k - (p.n_vents - 1) / 2) * (p.vent_width + 3.0)
        cuts.append(cad.placed(vent, (x, W / 2 - w - 0.5, zc), (1, 0, 0), (0, 1, 0)))
        cuts.append(cad.placed(vent, (x, -W / 2 + w + 0.5, zc), (1, 0, 0), (0, -1, 0)))
    if p.recess:
        cx, hx, hy, rr = _recess_box(p)
        cuts.append(cad.prism_xy(cad.rounded_rect_face(hx, hy, rr, (cx, 0.0)), H - p.recess_depth, H + 1.0))
    return cad.finish(cad.cut(body, cuts), "device_shell")


def _interfaces_shell(p: DeviceShellParams) -> tuple[Interface, ...]:
    H, W, w = p.height, p.width, p.wall
    if p.open_bottom:
        base = Interface("mating_plane", "rim", (0.0, W / 2 - w / 4, 0.0), (0.0, 0.0, -1.0))
    else:
        base = Interface("mounting_face", "base", (0.0, 0.0, 0.0), (0.0, 0.0, -1.0))
    top = Interface("mounting_face", "top", (0.0, W / 2 - p.top_fillet - 1.0, H), (0.0, 0.0, 1.0))
    z_mouth = _boss_span(p)[2]
    holes = tuple(
        Interface("hole_axis", f"screw_{k}", (x, y, z_mouth), (0.0, 0.0, 1.0), p.boss_hole_radius)
        for k, (x, y) in enumerate(_boss_centres(p))
    )
    return (base, top) + holes


def _features_shell(p: DeviceShellParams) -> PartFeatures:
    n_bosses = len(_boss_centres(p))
    return PartFeatures(
        n_bosses=n_bosses,
        n_cutouts=p.n_ports * (2 if p.ports_both_ends else 1),
        n_vent_slots=2 * p.n_vents,
        fillet_radius=p.top_fillet if p.top_fillet > 0 else p.corner_radius,
        wall=p.wall,
        is_hollow=True,
        has_recess=p.recess > 0,
        has_lip=p.lip,
        bolt_pattern={0: "none", 2: "linear", 4: "rectangular"}[n_bosses],
        continuity="G1",
    )


DEVICE_SHELL = Family(
    name="device_shell",
    category="electronics",
    params_type=DeviceShellParams,
    sample=_sample_shell,
    build=_build_shell,
    interfaces=_interfaces_shell,
    features=_features_shell,
    description="rounded-rectangle housing shell with bosses, ports, vents, recess and lip",
)


# --------------------------------------------------------------------------
# motor_can
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class MotorCanParams:
    """Micro-motor can on a mounting flange, axis +z, front face at z = 0 (mm)."""

    can_radius: float = param_range(20, 50, doc="outer can radius")
    can_length: float = param_range(80, 220, doc="can length from the front face")
    wall: float = param_range(1.5, 3, doc="can wall thickness")
    front_thickness: float = param_range(2, 5, doc="front end cap thickness")
    rear_closed: bool = param_range(0, 1, "flag", True, doc="rear end cap present")
    rear_thickness: float = param_range(1.5, 4, doc="rear end cap thickness")
    rear_edge_radius: float = param_range(0, 8, doc="rear outer edge blend (closed rear), 0 = sharp")
    square_flange: bool = param_range(0, 1, "flag", True, doc="square flange plate, else round")
    flange_overhang: float = param_range(10, 25, doc="flange extent beyond the can")
    flange_thickness: float = param_range(3, 8, doc="flange thickness")
    flange_fillet: float = param_range(0, 5, doc="flange-to-can blend, 0 = sharp")
    n_flange_holes: int = param_range(0, 6, "count", True, doc="flange holes (square flange: 0 or 4)")
    flange_hole_radius: float = param_range(1.5, 3.5, doc="flange hole radius")
    boss_radius: float = param_range(5, 12, doc="front shaft boss radius")
    boss_height: float = param_range(3, 10, doc="shaft boss height in front of the flange")
    shaft_radius: float = param_range(1.5, 4, doc="shaft bore radius")
    n_vents: int = param_range(0, 8, "count", True, doc="axial vent slots in the can wall")
    vent_width: float = param_range(2, 5, doc="vent slot width")
    vent_length: float = param_range(10, 40, doc="vent slot length")
    terminal_notch: bool = param_range(0, 1, "flag", True, doc="terminal notch in the rear rim at +x")
    notch_width: float = param_range(4, 12, doc="notch width")
    notch_depth: float = param_range(3, 8, doc="notch depth along the axis")
    g2_blends: bool = param_range(0, 1, "flag", True, doc="curvature-continuous profile blends, else arcs")


def _can_vent_span(p: MotorCanParams) -> tuple[float, float]:
    """z range of the vent slots, mm."""
    front = max(p.flange_thickness + G2_SETBACK * p.flange_fillet, p.front_thickness) + 3.0
    rear = max(
        p.rear_thickness if p.rear_closed else 0.0,
        p.notch_depth if p.terminal_notch else 0.0,
        G2_SETBACK * p.rear_edge_radius,
    )
    return front, p.can_length - rear - 4.0


def _repair_can(v: dict[str, Any]) -> dict[str, Any] | None:
    for k in ("rear_closed", "square_flange", "terminal_notch", "g2_blends"):
        v[k] = bool(v[k])
    R, Lc, t, fo = v["can_radius"], v["can_length"], v["wall"], v["flange_overhang"]
    v["flange_hole_radius"] = min(v["flange_hole_radius"], fo / 2 - 2.0)
    rj = min(v["flange_fillet"], (fo - 2 * v["flange_hole_radius"] - 2.5) / G2_SETBACK)
    v["flange_fillet"] = rj if rj >= 1.0 else 0.0
    re = v["rear_edge_radius"]
    v["rear_edge_radius"] = min(re, R / 3) if v["rear_closed"] and re >= 1.0 else 0.0
    v["shaft_radius"] = min(v["shaft_radius"], v["boss_radius"] - 2.5)
    n = v["n_flange_holes"]
    v["n_flange_holes"] = (4 if n >= 2 else 0) if v["square_flange"] else (0 if n == 1 else n)
    v["notch_width"] = min(v["notch_width"], R)
    lo, hi = _can_vent_span(MotorCanParams(**v))
    if hi - lo < 10.0:
        v["n_vents"] = 0
    else:
        v["vent_length"] = min(v["vent_length"], hi - lo)
    if max(Lc + v["boss_height"], 2 * (R + fo)) < 100.0:
        return None
    flange = (2 * (R + fo)) ** 2 - math.pi * R**2 if v["square_flange"] else math.pi * ((R + fo) ** 2 - R**2)
    caps = v["front_thickness"] + (v["rear_thickness"] if v["rear_closed"] else 0.0)
    volume = 2 * math.pi * R * Lc * t + math.pi * R**2 * caps
    volume += flange * v["flange_thickness"] + math.pi * v["boss_radius"] ** 2 * v["boss_height"]
    return v if 55.0 <= volume / 1000.0 <= 290.0 else None


def _sample_can(rng: np.random.Generator) -> MotorCanParams:
    return sample_constrained(MotorCanParams, rng, _repair_can)


def _can_holes(p: MotorCanParams) -> list[tuple[float, float]]:
    """Flange hole axes (x, y), mm."""
    R, fo = p.can_radius, p.flange_overhang
    if p.square_flange:
        a = R + fo / 2
        return [(a, a), (-a, a), (-a, -a), (a, -a)][: p.n_flange_holes]
    rbc = R + 0.5 * (G2_SETBACK * p.flange_fillet + fo)
    angles = [2 * math.pi * k / p.n_flange_holes for k in range(p.n_flange_holes)]
    return [(rbc * math.cos(a), rbc * math.sin(a)) for a in angles]


def _build_can(p: MotorCanParams) -> Solid:
    from generators import _cad as cad

    R, Lc, t, ft, rf = p.can_radius, p.can_length, p.wall, p.flange_thickness, p.can_radius + p.flange_overhang
    front = [(p.shaft_radius, -p.boss_height), (p.boss_radius, -p.boss_height), (p.boss_radius, 0.0)]
    if p.square_flange:
        front += [(R, 0.0)]
        radii = [0.0, 0.0, 0.0, 0.0]
    else:
        front += [(rf, 0.0), (rf, ft), (R, ft)]
        radii = [0.0, 0.0, 0.0, 0.0, 0.0, p.flange_fillet]
    re = p.rear_edge_radius
    if p.rear_closed:
        rear = [(R, Lc), (0.0, Lc), (0.0, Lc - p.rear_thickness), (R - t, Lc - p.rear_thickness)]
        radii += [re, 0.0, 0.0, re - t if re - t >= 0.5 else 0.0]
    else:
        rear = [(R, Lc), (R - t, Lc)]
        radii += [0.0, 0.0]
    points = front + rear + [(R - t, p.front_thickness), (p.shaft_radius, p.front_thickness)]
    body = cad.revolve_z(cad.profile_face(points, radii + [0.0, 0.0], g2=p.g2_blends))
    if p.square_flange:
        a = R + p.flange_overhang
        body = cad.fuse(body, [cad.prism_xy(cad.rounded_rect_face(a, a, 0.4 * p.flange_overhang), 0.0, ft)])
        on_circle = lambda q: abs(q[2] - ft) < 1e-6 and abs(math.hypot(q[0], q[1]) - R) < 1e-6
        junction = cad.edges_where(body, lambda q0, q1: on_circle(q0) and on_circle(q1))
        body = cad.fillet(body, junction, p.flange_fillet)
    cuts = [cad.cylinder(p.flange_hole_radius, (x, y, -1.0), (x, y, ft + 1.0)) for x, y in _can_holes(p)]
    if p.n_vents:
        lo = _can_vent_span(p)[0]
        slot = cad.box(R - t - 1.0, R + 1.0, -p.vent_width / 2, p.vent_width / 2, lo, lo + p.vent_length)
        cuts += cad.polar_copies(slot, p.n_vents, 180.0 / p.n_vents)
    if p.terminal_notch:
        half = p.notch_width / 2
        cuts.append(cad.box(R - t - 1.0, R + 1.0, -half, half, Lc - p.notch_depth, Lc + 1.0))
    return cad.finish(cad.cut(body, cuts), "motor_can")


def _interfaces_can(p: MotorCanParams) -> tuple[Interface, ...]:
    out = [
        Interface("mounting_face", "flange_front", (p.can_radius, 0.0, 0.0), (0.0, 0.0, -1.0)),
        Interface("shaft_axis", "shaft", (0.0, 0.0, -p.boss_height), (0.0, 0.0, 1.0), p.shaft_radius),
    ]
    if p.rear_closed:
        out.append(Interface("mating_plane", "rear_cap", (0.0, 0.0, p.can_length), (0.0, 0.0, 1.0)))
    else:
        rim = (-(p.can_radius - p.wall / 2), 0.0, p.can_length)
        out.append(Interface("mating_plane", "rear_rim", rim, (0.0, 0.0, 1.0)))
    out += [
        Interface("hole_axis", f"flange_{k}", (x, y, 0.0), (0.0, 0.0, 1.0), p.flange_hole_radius)
        for k, (x, y) in enumerate(_can_holes(p))
    ]
    return tuple(out)


def _features_can(p: MotorCanParams) -> PartFeatures:
    blends = [r for r in (p.flange_fillet, p.rear_edge_radius) if r > 0]
    profile_blend = p.rear_edge_radius > 0 or (p.flange_fillet > 0 and not p.square_flange)
    n_holes = p.n_flange_holes
    return PartFeatures(
        n_through_holes=n_holes + 1,
        hole_radii=tuple(sorted({p.shaft_radius} | ({p.flange_hole_radius} if n_holes else set()))),
        n_bosses=1,
        n_cutouts=int(p.terminal_notch),
        n_vent_slots=p.n_vents,
        fillet_radius=min(blends) if blends else 0.0,
        wall=p.wall,
        is_axisymmetric_base=True,
        is_hollow=True,
        has_flange=True,
        bolt_pattern=("rectangular" if p.square_flange else "circular") if n_holes else "none",
        continuity=blend_continuity(
            has_g1=(p.square_flange and p.flange_fillet > 0) or (profile_blend and not p.g2_blends),
            has_g2=profile_blend and p.g2_blends,
        ),
    )


MOTOR_CAN = Family(
    name="motor_can",
    category="electronics",
    params_type=MotorCanParams,
    sample=_sample_can,
    build=_build_can,
    interfaces=_interfaces_can,
    features=_features_can,
    description="thin motor can with end caps, flange and bolt holes, shaft boss, vents, terminal notch",
)


# --------------------------------------------------------------------------
# radome
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class RadomeParams:
    """Antenna radome: thin nose shell of revolution on a collar and flange (mm)."""

    base_radius: float = param_range(45, 120, doc="outer radius of the collar")
    nose_length: float = param_range(60, 280, doc="nose height above the collar (0.9 to 3 x base radius)")
    g2_nose: bool = param_range(0, 1, "flag", True, doc="quartic Bezier ogive (G2 to the collar), else ellipse")
    nose_shoulder: float = param_range(0.12, 0.3, "ratio", doc="Bezier: rise of the vertical controls / nose length")
    nose_fullness: float = param_range(0.2, 0.8, "ratio", doc="Bezier: radius of the tip control / base radius")
    collar_height: float = param_range(10, 40, doc="height of the cylindrical collar")
    wall: float = param_range(1.5, 4, doc="shell thickness")
    flange_width: float = param_range(10, 30, doc="flange extent beyond the collar")
    flange_thickness: float = param_range(3, 8, doc="flange thickness")
    flange_fillet: float = param_range(0, 6, doc="flange-to-collar blend, 0 = sharp")
    n_bolts: int = param_range(0, 12, "count", True, doc="flange bolt holes (fewer than 3: none)")
    bolt_radius: float = param_range(2, 4, doc="bolt hole radius")
    connector: bool = param_range(0, 1, "flag", True, doc="radial connector boss on the collar at +x")
    connector_radius: float = param_range(4, 9, doc="connector boss radius")
    connector_length: float = param_range(6, 15, doc="connector boss length beyond the collar")


def _nose_control(p: RadomeParams) -> np.ndarray:
    """(5, 2) control points (r, z) of the Bezier nose, base to tip, mm."""
    R, hc, hn, a = p.base_radius, p.collar_height, p.nose_length, p.nose_shoulder
    top = hc + hn
    return np.array([(R, hc), (R, hc + a * hn), (R, hc + 2 * a * hn), (p.nose_fullness * R, top), (0.0, top)])


def _bezier(ctrl: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points of the Bezier curve with control points ``ctrl`` at parameters ``s``."""
    n = len(ctrl) - 1
    basis = np.array([math.comb(n, i) * s**i * (1 - s) ** (n - i) for i in range(n + 1)])
    return basis.T @ ctrl


def _nose_points(p: RadomeParams, s: np.ndarray) -> np.ndarray:
    """(len(s), 2) points (r, z) of the outer nose profile, base (s = 0) to tip (s = 1), mm."""
    if p.g2_nose:
        return _bezier(_nose_control(p), s)
    theta = 0.5 * math.pi * s
    return np.c_[p.base_radius * np.cos(theta), p.collar_height + p.nose_length * np.sin(theta)]


def _min_curvature_radius(points: np.ndarray) -> float:
    """Smallest radius of curvature (mm) of a densely sampled plane curve."""
    d1 = np.gradient(points, axis=0)
    d2 = np.gradient(d1, axis=0)
    cross = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    return float(np.min(np.linalg.norm(d1, axis=1) ** 3 / np.maximum(cross, 1e-15)))


def _radome_fillet_setback(p: RadomeParams) -> float:
    return p.flange_fillet * (G2_SETBACK if p.g2_nose else 1.0)


def _repair_radome(v: dict[str, Any]) -> dict[str, Any] | None:
    v["g2_nose"], v["connector"] = bool(v["g2_nose"]), bool(v["connector"])
    R, t, hc, ft, fw = v["base_radius"], v["wall"], v["collar_height"], v["flange_thickness"], v["flange_width"]
    v["nose_length"] = float(np.clip(v["nose_length"], 0.9 * R, min(3.0 * R, 280.0)))
    k = G2_SETBACK if v["g2_nose"] else 1.0
    rfl = min(v["flange_fillet"], (hc - ft - 1.0) / k, (fw - 2 * v["bolt_radius"] - 3.0) / k)
    v["flange_fillet"] = rfl if rfl >= 1.0 else 0.0
    if v["n_bolts"] < 3:
        v["n_bolts"] = 0
    # the boss end must lie inside the collar wall: rcb^2 < 2 R t - t^2
    wall_fit = math.sqrt(max(2 * R * t - t * t - 1.0, 0.0))
    rcb = min(v["connector_radius"], (hc - ft - k * v["flange_fillet"] - 2.5) / 2, wall_fit)
    v["connector"] = v["connector"] and rcb >= 4.0
    v["connector_radius"] = max(rcb, 4.0)
    p = RadomeParams(**v)
    nose = _nose_points(p, np.linspace(0.0, 1.0, 200))
    if _min_curvature_radius(nose) < 2.5 * t:
        return None
    seg = np.linalg.norm(np.diff(nose, axis=0), axis=1)
    area = float(np.sum(2 * math.pi * 0.5 * (nose[1:, 0] + nose[:-1, 0]) * seg))
    volume = area * t + 2 * math.pi * R * hc * t + math.pi * ((R + fw) ** 2 - R**2) * ft
    return v if 55.0 <= volume / 1000.0 <= 290.0 else None


def _sample_radome(rng: np.random.Generator) -> RadomeParams:
    return sample_constrained(RadomeParams, rng, _repair_radome)


def _radome_bolts(p: RadomeParams) -> list[tuple[float, float]]:
    """Bolt hole axes (x, y), mm, between the +x connector and its neighbours."""
    rbc = p.base_radius + 0.5 * (_radome_fillet_setback(p) + p.flange_width)
    angles = [2 * math.pi * (k + 0.5) / p.n_bolts for k in range(p.n_bolts)]
    return [(rbc * math.cos(a), rbc * math.sin(a)) for a in angles]


def _connector_z(p: RadomeParams) -> float:
    return p.flange_thickness + _radome_fillet_setback(p) + p.connector_radius + 1.5


def _build_radome(p: RadomeParams) -> Solid:
    from generators import _cad as cad

    R, t, hc, hn, ft = p.base_radius, p.wall, p.collar_height, p.nose_length, p.flange_thickness
    rf = R + p.flange_width
    collar = cad.polyline_edges(
        [(R, hc), (R, ft), (rf, ft), (rf, 0.0), (R - t, 0.0), (R - t, hc)],
        [0.0, p.flange_fillet, 0.0, 0.0, 0.0, 0.0],
        g2=p.g2_nose,
        closed=False,
    )
    inner_pts = cad.offset_curve(lambda s: tuple(_nose_points(p, np.array([s]))[0]), -t, 25)
    inner_pts[0], inner_pts[-1] = (R - t, hc), (0.0, hc + hn - t)
    inner = cad.spline_edge(inner_pts, (0.0, 1.0), (-1.0, 0.0))
    tip = cad.line_edge((0.0, hc + hn - t), (0.0, hc + hn))
    # exact curves for the outer skin: OCC integrates the volume of a revolved
    # interpolating spline of an elongated ellipse up to 7 % wrong
    if p.g2_nose:
        outer = cad.bezier_edge(_nose_control(p)[::-1])
    else:
        outer = cad.quarter_ellipse_edge((0.0, hc), R, hn)
    body = cad.revolve_z(cad.face_from_edges(collar + [inner, tip, outer]))
    cuts = [cad.cylinder(p.bolt_radius, (x, y, -1.0), (x, y, ft + 1.0)) for x, y in _radome_bolts(p)]
    if p.connector:
        zc, rc = _connector_z(p), p.connector_radius
        x0 = 0.5 * (R - t + math.sqrt(R * R - rc * rc))
        body = cad.fuse(body, [cad.cylinder(rc, (x0, 0.0, zc), (R + p.connector_length, 0.0, zc))])
        cuts.append(cad.cylinder(rc - 2.0, (R - t - 1.0, 0.0, zc), (R + p.connector_length + 1.0, 0.0, zc)))
    return cad.finish(cad.cut(body, cuts), "radome")


def _interfaces_radome(p: RadomeParams) -> tuple[Interface, ...]:
    out = [Interface("mounting_face", "flange_base", (p.base_radius - p.wall / 2, 0.0, 0.0), (0.0, 0.0, -1.0))]
    out += [
        Interface("hole_axis", f"bolt_{k}", (x, y, 0.0), (0.0, 0.0, 1.0), p.bolt_radius)
        for k, (x, y) in enumerate(_radome_bolts(p))
    ]
    if p.connector:
        origin = (p.base_radius + p.connector_length, 0.0, _connector_z(p))
        out.append(Interface("hole_axis", "connector", origin, (-1.0, 0.0, 0.0), p.connector_radius - 2.0))
    return tuple(out)


def _features_radome(p: RadomeParams) -> PartFeatures:
    radii = ({p.bolt_radius} if p.n_bolts else set()) | ({p.connector_radius - 2.0} if p.connector else set())
    return PartFeatures(
        n_through_holes=p.n_bolts + int(p.connector),
        hole_radii=tuple(sorted(radii)),
        n_bosses=int(p.connector),
        fillet_radius=p.flange_fillet,
        wall=p.wall,
        is_axisymmetric_base=True,
        is_hollow=True,
        has_flange=True,
        has_dome=True,
        has_collar=True,
        bolt_pattern="circular" if p.n_bolts else "none",
        continuity=blend_continuity(has_g1=not p.g2_nose, has_g2=p.g2_nose),
    )


RADOME = Family(
    name="radome",
    category="electronics",
    params_type=RadomeParams,
    sample=_sample_radome,
    build=_build_radome,
    interfaces=_interfaces_radome,
    features=_features_radome,
    description="antenna radome: elliptical or G2 ogive shell of revolution on a bolted collar flange",
)
