"""Disc topology of mesh patches: per-patch Euler characteristic and boundary loops,
and the cut of a patch that is not a disc into disc pieces.

A B-Rep face needs a patch that is a topological disc: Euler characteristic
V - E + F = 1, one boundary loop, no pinched vertex (a vertex where the
boundary passes twice). :func:`patch_is_disc` tests every patch at once;
:func:`peel_discs` cuts one patch into pieces that are discs by construction,
for the few small patches around a mesh's tiny handles (a Poisson mesh of a
2,048-point radome: 2 of 3,303 patches, 16 and 31 faces, an annulus and a
pinched strip) where splits by k-means and merges cycle without end.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from paramcad.brep.mesh import MeshTopology

__all__ = ["half_edges", "label_components", "patch_stats", "patch_is_disc", "peel_discs"]


def half_edges(topo: MeshTopology, labels: np.ndarray, faces: np.ndarray | None = None
               ) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Flattened half-edges a -> b of every face (or of the face ids ``faces``):
    (nv, patches, a, b, twin face, label of the face)."""
    tri, twin = (topo.faces, topo.twin_face) if faces is None else (topo.faces[faces], topo.twin_face[faces])
    fl = labels if faces is None else labels[faces]
    a = tri.reshape(-1)
    b = tri[:, [1, 2, 0]].reshape(-1)
    return len(topo.vertices), int(labels.max()) + 1, a, b, twin.reshape(-1), np.repeat(fl, 3)


def label_components(topo: MeshTopology, labels: np.ndarray) -> np.ndarray:
    """(F,) component id of every face, over the edges between faces of one label."""
    n = len(topo.faces)
    f = np.repeat(np.arange(n), 3)
    g = topo.twin_face.reshape(-1)
    m = labels[f] == labels[g]
    graph = coo_matrix((np.ones(int(m.sum())), (f[m], g[m])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def patch_stats(topo: MeshTopology, labels: np.ndarray, patches: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per patch (P,): faces, chi, boundary loops, pinched, boundary half-edges; vectorised over
    all patches, or over the patch ids ``patches`` only (a patch's figures depend on its own
    faces alone; the others read 0 faces, no loop). The loop count of a pinched patch depends
    on how its boundary is paired at the pinched vertex (it is no disc either way)."""
    faces = None
    if patches is not None:
        want = np.zeros(int(labels.max()) + 1, dtype=bool)
        want[np.asarray(patches, dtype=np.int64)] = True
        faces = np.flatnonzero(want[labels])
    nv, p, a, b, g, lab = half_edges(topo, labels, faces)
    bnd = lab != labels[g]
    n_f = np.bincount(lab[::3], minlength=p)
    n_b = np.bincount(lab[bnd], minlength=p)
    n_e = (3 * n_f + n_b) // 2
    pv = np.unique(lab * nv + a)
    n_v = np.bincount(pv // nv, minlength=p)
    chi = n_v - n_e + n_f
    ba, bb, bl = a[bnd], b[bnd], lab[bnd]
    key = bl * nv + ba
    uk, cnt = np.unique(key, return_counts=True)
    pinched = np.zeros(p, dtype=bool)
    pinched[(uk[cnt > 1] // nv)] = True
    # boundary loops: successor of (l, a -> b) is the boundary half-edge (l, b -> .)
    order = np.argsort(key)
    nxt_key = bl * nv + bb
    pos = np.searchsorted(key[order], nxt_key)
    pos = np.clip(pos, 0, len(order) - 1)
    ok = key[order][pos] == nxt_key
    hb = np.arange(len(key))
    loops = np.zeros(p, dtype=np.int64)
    if len(key):
        gr = coo_matrix((np.ones(int(ok.sum())), (hb[ok], order[pos[ok]])), shape=(len(key), len(key)))
        n_comp, comp = connected_components(gr, directed=False)
        # one loop a (patch, component) pair; a loop lies in one patch, so its first label is its patch
        first = np.full(n_comp, -1, dtype=np.int64)
        first[comp[::-1]] = bl[::-1]
        loops = np.bincount(first, minlength=p)
    return {"faces": n_f, "chi": chi, "loops": loops, "pinched": pinched, "boundary": n_b}


def patch_is_disc(topo: MeshTopology, labels: np.ndarray, patches: np.ndarray | None = None) -> np.ndarray:
    """(P,) bool: the patch is a topological disc (connected patches assumed); with ``patches``
    only those are tested (the others read False)."""
    s = patch_stats(topo, labels, patches)
    return (s["chi"] == 1) & (s["loops"] == 1) & ~s["pinched"] & (s["boundary"] > 0)


def peel_discs(topo: MeshTopology, faces: np.ndarray) -> list[np.ndarray]:
    """Cut a face set into edge-connected disc pieces (greedy region growing).

    faces : (n,) int, face ids (any topology). Returns the pieces as face-id
    arrays that partition ``faces``; each is a topological disc. A piece grows
    from its lowest unassigned face by adding a neighbouring face of the set
    that shares one edge with the piece and whose third vertex is not yet on
    it, or that shares two edges (it fills a notch): both keep a disc a disc
    (Euler characteristic and the single boundary loop are unchanged, no
    vertex is pinched), so a single face, a disc, stays one while it grows.
    """
    faces = np.asarray(faces, dtype=np.int64)
    left = set(int(x) for x in faces)
    tri = topo.faces
    twin = topo.twin_face
    pieces: list[np.ndarray] = []
    while left:
        seed = min(left)
        left.discard(seed)
        piece = [seed]
        inside = {seed}
        verts = set(int(x) for x in tri[seed])
        frontier = {int(g) for g in twin[seed] if int(g) in left}
        grown = True
        while grown and frontier:
            grown = False
            for x in sorted(frontier):
                shared = [j for j in range(3) if int(twin[x, j]) in inside]
                if len(shared) == 1:
                    j = shared[0]
                    ok = int(tri[x, (j + 2) % 3]) not in verts  # the vertex opposite the shared edge
                else:
                    ok = len(shared) == 2
                if not ok:
                    continue
                frontier.discard(x)
                left.discard(x)
                inside.add(x)
                piece.append(x)
                verts.update(int(y) for y in tri[x])
                frontier.update(int(g) for g in twin[x] if int(g) in left)
                grown = True
        pieces.append(np.array(sorted(piece), dtype=np.int64))
    return pieces
