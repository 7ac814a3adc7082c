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
patches for a repair round.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from paramcad.brep.mesh import MeshTopology

__all__ = ["RoundTrip", "step_round_trip", "patches_at"]


@dataclass(frozen=True)
class RoundTrip:
    """valid : the first file that reads back BRepCheck-valid was found.
    uncertainty : its length uncertainty, mm (None: OCCT's own choice, or none valid).
    broken_centroids : (k, 3) float, mm: centroids of the read-back faces BRepCheck
    rejects at the first uncertainty (empty when ``valid``)."""

    valid: bool
    uncertainty: float | None
    broken_centroids: np.ndarray


def _invalid_centroids(shape: Any) -> np.ndarray:
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer

    out = []
    exp = TopExp_Explorer(shape, TopAbs_FACE)
    while exp.More():
        face = exp.Current()
        if not BRepCheck_Analyzer(face).IsValid():
            g = GProp_GProps()
            BRepGProp.SurfaceProperties_s(face, g)
            c = g.CentreOfMass()
            out.append((c.X(), c.Y(), c.Z()))
        exp.Next()
    return np.asarray(out, dtype=np.float64).reshape(-1, 3)


def step_round_trip(solid: Any) -> RoundTrip:
    """Write ``solid`` to a temporary STEP file at each of ``STEP_UNCERTAINTIES``
    and read it back with OCCT's reader, until one reads back BRepCheck-valid."""
    from OCP.BRepCheck import BRepCheck_Analyzer

    from paramcad.errors import FileFormatError
    from paramcad.io.step import STEP_UNCERTAINTIES, read_step, write_step

    first: np.ndarray | None = None
    with tempfile.TemporaryDirectory(prefix="paramcad-roundtrip-") as tmp:
        path = Path(tmp) / "solid.step"
        for u in STEP_UNCERTAINTIES:
            write_step(solid, path, uncertainty=u, verify=False)
            try:
                shape = read_step(path).shape
            except FileFormatError:  # no solid came back: nothing to point at
                first = np.zeros((0, 3)) if first is None else first
                continue
            if BRepCheck_Analyzer(shape).IsValid():
                return RoundTrip(True, u, np.zeros((0, 3)))
            if first is None:
                first = _invalid_centroids(shape)
    return RoundTrip(False, None, first if first is not None else np.zeros((0, 3)))


def patches_at(points: np.ndarray, topo: MeshTopology, labels: np.ndarray) -> np.ndarray:
    """The patches of the mesh triangles nearest to ``points`` ((k, 3), mm), sorted, unique."""
    from scipy.spatial import cKDTree

    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    centroids = topo.vertices[topo.faces].mean(axis=1)
    _, nearest = cKDTree(centroids).query(np.asarray(points, dtype=np.float64))
    return np.unique(np.asarray(labels)[nearest]).astype(np.int64)
