"""The mesh around one border chain, as the surface a free-form border curve is moved onto.

A border curve between two free-form patches is fitted to its chain of mesh
vertices, sampled, moved onto "the surface" and refitted
(:func:`paramcad.brep.borders._fit_border`). That surface is the mesh itself:
the triangles within two rings of the chain, and a point moves to its
closest point on them (libigl's ``point_mesh_squared_distance``, exact over all
of them; until session 27 trimesh's ``closest_point`` among the 24 triangles
with the nearest centroids, 4.5 times slower on 25 points and 250 triangles).

Why the mesh and not a smooth stand-in: the first version moved the samples
onto ONE least-squares cubic height field of the chain's neighbourhood (a
zig-zag chain then gives a smooth curve). On a 25,000-point knob mesh (92k
vertices, 0.53 mm edges), with the corners on the mesh, 215 of 2,978
free-form border curves lay more than 0.05 mm from the mesh (largest
0.17 mm): a chain 20–40 mm long bends more than one cubic can follow, and
local two-ring quadrics (tried) smooth over the creases that many borders
follow. Projected onto the mesh, no curve lay more than 0.028 mm from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from paramcad.brep.mesh import MeshTopology

__all__ = ["ChainNeighbourhood", "chain_neighbourhood", "vertex_neighbours"]


def vertex_neighbours(topo: MeshTopology) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency of the mesh vertices: offsets (V + 1,) and neighbour ids (2E,)."""
    e = topo.edges
    a = np.concatenate([e[:, 0], e[:, 1]])
    b = np.concatenate([e[:, 1], e[:, 0]])
    order = np.argsort(a, kind="stable")
    counts = np.bincount(a, minlength=len(topo.vertices))
    return np.concatenate([[0], np.cumsum(counts)]), b[order]


@dataclass(frozen=True)
class ChainNeighbourhood:
    """Triangles around a chain and the chain's vertex normals.

    triangles : (T, 3, 3) mm; stations : (m, 3) the chain's
    vertices; normals : (m, 3) their unit vertex normals.
    """

    triangles: np.ndarray = field(repr=False)
    stations: np.ndarray = field(repr=False)
    normals: np.ndarray = field(repr=False)

    def project(self, x: np.ndarray) -> np.ndarray:
        """(n, 3): the closest points on the triangles to the points x (n, 3), mm."""
        import igl

        x = np.ascontiguousarray(x, dtype=np.float64)
        t = len(self.triangles)
        v = np.ascontiguousarray(self.triangles.reshape(-1, 3))
        return igl.point_mesh_squared_distance(x, v, np.arange(3 * t, dtype=np.int64).reshape(t, 3))[2]

    def normal_at(self, x: np.ndarray) -> np.ndarray:
        """(n, 3) the unit vertex normal of the nearest chain vertex to each point x."""
        x = np.asarray(x, dtype=np.float64)
        i = ((x[:, None, :] - self.stations[None, :, :]) ** 2).sum(-1).argmin(axis=1)
        return self.normals[i]


def chain_neighbourhood(
    topo: MeshTopology,
    chain: np.ndarray,
    vertex_normals: np.ndarray,
    adjacency: tuple[np.ndarray, np.ndarray],
    rings: int = 2,
) -> ChainNeighbourhood:
    """:class:`ChainNeighbourhood` of the mesh vertices ``chain`` (m,) int: the faces of
    every vertex within ``rings`` edges of the chain.

    vertex_normals : (V, 3) unit normals; adjacency : :func:`vertex_neighbours`.
    """
    offsets, nbrs = adjacency
    vid = np.asarray(chain, dtype=np.int64)
    near = np.unique(vid)
    front = near
    for _ in range(rings):
        nxt = np.unique(np.concatenate([nbrs[offsets[c] : offsets[c + 1]] for c in front]))
        front = np.setdiff1d(nxt, near, assume_unique=True)
        near = np.union1d(near, front)
    faces = np.unique(np.concatenate([topo.faces_of_vertex(int(c)) for c in near]))
    tri = topo.vertices[topo.faces[faces]].astype(np.float64)
    return ChainNeighbourhood(tri, topo.vertices[vid].astype(np.float64),
                              np.asarray(vertex_normals, dtype=np.float64)[vid])
