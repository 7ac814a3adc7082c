"""The fitted geometry of a B-Rep solid (numpy): one surface per patch, one curve per border.

:class:`FaceGeometry` (a plane, a cylinder or a B-spline height field in its
frame), :class:`EdgeGeometry` (a border's 3D curve and its corner ids) and
:class:`Geometry` (everything :func:`paramcad.brep.fit.fit_geometry` returns,
what :mod:`paramcad.brep.assemble` builds the solid from).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from paramcad.brep.bspline import CurveFit, HeightField

__all__ = ["FaceGeometry", "EdgeGeometry", "Geometry", "BARYCENTRIC"]

BARYCENTRIC = np.array(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [1 / 3, 1 / 3, 1 / 3]]
)
"""Barycentric sample points of every triangle used by the two-sided bound."""


@dataclass(frozen=True)
class FaceGeometry:
    """The surface of one patch, in a frame (origin, e1, e2, normal).

    plane : S(u, v) = origin + u e1 + v e2 (normal = e1 x e2, outward).
    bspline : S(u, v) = origin + u e1 + v e2 + h(u, v) normal.
    cylinder : S(u, v) = origin + radius (cos u e1 + sin u e2) + v normal,
        normal = axis; ``direct`` if e1 x e2 = axis (surface normal away from
        the axis), else e2 = -(axis x e1) (surface normal towards the axis).
    The face's outward normal always equals dS/du x dS/dv.
    """

    kind: str
    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    normal: np.ndarray
    primitive: int = -1
    radius: float = 0.0
    direct: bool = True
    field: HeightField | None = field(default=None, repr=False)
    bound: float = 0.0  # two-sided bound over the patch's triangles, mm

    def to_uv(self, x: np.ndarray) -> np.ndarray:
        q = np.asarray(x, dtype=np.float64) - self.origin
        if self.kind == "cylinder":
            ang = np.mod(np.arctan2(q @ self.e2, q @ self.e1), 2 * np.pi)
            return np.column_stack([ang, q @ self.normal])
        return np.column_stack([q @ self.e1, q @ self.e2])

    def evaluate(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64)
        u, v = uv[:, 0], uv[:, 1]
        if self.kind == "cylinder":
            return (
                self.origin
                + self.radius * (np.outer(np.cos(u), self.e1) + np.outer(np.sin(u), self.e2))
                + np.outer(v, self.normal)
            )
        p = self.origin + np.outer(u, self.e1) + np.outer(v, self.e2)
        if self.kind == "bspline":
            assert self.field is not None
            p = p + np.outer(self.field(u, v), self.normal)
        return p

    def deviation(self, x: np.ndarray) -> np.ndarray:
        """(n,) mm: distance from x to the surface along its projection direction (>= true distance)."""
        q = np.asarray(x, dtype=np.float64) - self.origin
        if self.kind == "plane":
            return np.abs(q @ self.normal)
        if self.kind == "cylinder":
            t = q @ self.normal
            return np.abs(np.linalg.norm(q - np.outer(t, self.normal), axis=1) - self.radius)
        assert self.field is not None
        return np.abs(q @ self.normal - self.field(q @ self.e1, q @ self.e2))

    def project(self, x: np.ndarray) -> np.ndarray:
        """(n, 3): x moved onto the surface along its projection direction."""
        q = np.asarray(x, dtype=np.float64) - self.origin
        if self.kind == "plane":
            return x - np.outer(q @ self.normal, self.normal)
        if self.kind == "cylinder":
            t = q @ self.normal
            perp = q - np.outer(t, self.normal)
            rho = np.maximum(np.linalg.norm(perp, axis=1), 1e-300)
            return self.origin + np.outer(t, self.normal) + perp * (self.radius / rho)[:, None]
        assert self.field is not None
        z = self.field(q @ self.e1, q @ self.e2)
        return x + np.outer(z - q @ self.normal, self.normal)

    def poles(self) -> np.ndarray:
        """(nu, nv, 3) poles of the B-spline surface (bspline only)."""
        assert self.field is not None
        gu, gv = self.field.grid_uv()
        return (
            self.origin
            + gu[:, None, None] * self.e1
            + gv[None, :, None] * self.e2
            + self.field.heights[:, :, None] * self.normal
        )


@dataclass(frozen=True)
class EdgeGeometry:
    """A border's 3D curve on [0, 1] from corner ``start`` to corner ``end``."""

    curve: CurveFit = field(repr=False)
    start: int
    end: int
    residual: float  # largest residual along the vertex normals, mm


@dataclass(frozen=True)
class Geometry:
    """Fitted geometry of a segmentation: corners (C, 3), edges, faces, per-patch bounds.

    A border between two analytic patches lies on their intersection; where
    the two surfaces are (nearly) tangent or apart along it, the alternating
    projections do not meet and the smaller patch is listed in ``conflicts``
    (it should become free-form).
    """

    corner_points: np.ndarray = field(repr=False)
    corner_index: dict[int, int] = field(repr=False)
    edges: tuple[EdgeGeometry, ...] = field(repr=False)
    faces: tuple[FaceGeometry, ...] = field(repr=False)
    conflicts: tuple[int, ...] = ()  # analytic patches whose border with another analytic patch is ill-defined

    @property
    def bounds(self) -> np.ndarray:
        """Per patch: the two-sided bound, mm; infinite for the ``conflicts``."""
        b = np.array([f.bound for f in self.faces])
        b[list(self.conflicts)] = np.inf
        return b
