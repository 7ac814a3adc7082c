"""Removal of small handles (topological noise) from a closed mesh (ours; after Guskov & Wood 2001).

Why. Screened Poisson opens tunnels through thin walls where the sampling
leaves a gap in one skin: on the families' 1.5-2 mm walls the meshes came out
with genus 10-70 at 2,048 points and 239-434 (shells) at 25,000, against a
true 0-15 (``docs/reconstruct.md``). A tunnel is a handle: the B-Rep stage's
segmentation must cut every patch into discs and raises on them.

How. A tunnel is short around its waist. For seeds spread over the mesh (one
vertex per cell of a grid of ``radius / 2``, ``radius = 0.75 max_loop``):

1. The region R: faces whose three vertices are within edge-path distance
   ``radius`` of the seed (``scipy.sparse.csgraph.dijkstra`` with a limit).
2. Tree-cotree on R (Eppstein 2003): T the shortest-path tree from the seed
   over R's edges; C a spanning tree of R's dual graph over the edges not in
   T, where all of R's boundary edges lead to one extra "outside" node. Each
   edge in neither closes a loop that is not contractible in R (a disc has
   none; a ball over a tunnel through a wall, an annulus, has one: the waist).
   Its loop: the two tree paths from its ends to their lowest common
   ancestor, plus the edge.
3. Loops no longer than ``max_loop`` are kept, shortest first and vertex-
   disjoint; the mesh is cut along each (the faces on the right of the loop
   get copies of its vertices) and both holes are capped (a fan around a new
   centre vertex each, the two caps shifted apart). Loops whose cuts would
   split the mesh (the waist of a thin peg, a second loop around one tube)
   and loops whose caps would cross the surface are left alone.
4. Rounds repeat until no loop is found or ``rounds`` is reached.

Each cut-and-fill lowers the genus by one. Real through-holes of a part are
handles too: ``max_loop`` (default 8 x the points' median spacing,
``HandleConfig.loop_factor``, set by :func:`paramcad.reconstruct.reconstruct_mesh`)
keeps holes wider than the sampling can resolve. The loops pass through a
seed, so a waist w is found when w plus twice the seed's distance to it fits
``max_loop``. Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, dijkstra

__all__ = ["genus", "small_handle_loops", "cut_loops", "cap_cuts", "remove_small_handles"]


def _edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges (E, 2) sorted per row, and for each face its 3 edge ids (F, 3)."""
    he = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    key = np.sort(he, axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    return uniq, inv.reshape(-1, 3)


def genus(vertices: np.ndarray, faces: np.ndarray) -> int:
    """Genus of a closed, connected, orientable mesh, from its Euler characteristic V - E + F = 2 - 2g."""
    used = np.unique(faces)
    e, _ = _edges(faces)
    return int((2 - (len(used) - len(e) + len(faces))) // 2)


def _vertex_faces(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Faces around every vertex: ``order[start[i]:start[i + 1]]`` (CSR)."""
    flat = faces.reshape(-1)
    order = np.argsort(flat, kind="stable")
    start = np.searchsorted(flat[order], np.arange(n_vertices + 1))
    return order // 3, start


def _seeds(vertices: np.ndarray, cell: float) -> np.ndarray:
    key = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return np.sort(first)


def _region_loops(
    seed: int, dist: np.ndarray, faces: np.ndarray, face_edges: np.ndarray, edges: np.ndarray,
    lengths: np.ndarray, radius: float, vf_order: np.ndarray, vf_start: np.ndarray,
) -> list[tuple[float, list[int]]]:
    """Loops of the tree-cotree of the ball around ``seed`` (module docstring, steps 1-2)."""
    reached = np.flatnonzero(np.isfinite(dist) & (dist <= radius))
    lo, hi = vf_start[reached], vf_start[reached + 1]
    flat = np.repeat(lo - np.r_[0, np.cumsum(hi - lo)[:-1]], hi - lo) + np.arange(int((hi - lo).sum()))
    cand = np.unique(vf_order[flat])
    inside = np.zeros(len(dist), dtype=bool)
    inside[reached] = True
    fid = cand[inside[faces[cand]].all(axis=1)]
    if len(fid) < 3:
        return []
    fe = face_edges[fid]  # (r, 3) edge ids
    eid, local_e, count = np.unique(fe.reshape(-1), return_inverse=True, return_counts=True)
    local_e = local_e.reshape(-1, 3)
    verts = np.unique(edges[eid])
    n_v, n_e, n_f = len(verts), len(eid), len(fid)
    # quick test: a disc region (the usual case) has E - V - F + 1 = 0 with the outside node
    if n_e - n_v - n_f + 1 <= 0 or not (count == 1).any():
        return []
    # shortest-path tree from the seed over the region's edges
    vloc = -np.ones(len(dist), dtype=np.int64)
    vloc[verts] = np.arange(n_v)
    a, b = vloc[edges[eid, 0]], vloc[edges[eid, 1]]
    w = lengths[eid]
    g = coo_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(n_v, n_v)).tocsr()
    d, pred = dijkstra(g, indices=int(vloc[seed]), return_predecessors=True)
    reach = np.isfinite(d)
    tree = np.zeros(n_e, dtype=bool)
    # an edge is a tree edge when one end is the other's predecessor
    tree |= (pred[a] == b) | (pred[b] == a)
    # cotree: BFS over faces through non-tree edges; boundary edges join the outside node (id n_f)
    flat_e = local_e.reshape(-1)
    face_of = np.repeat(np.arange(n_f), 3)
    order = np.argsort(flat_e, kind="stable")
    first = np.searchsorted(flat_e[order], np.arange(n_e))
    own1 = face_of[order[first]]
    own2 = np.where(count == 2, face_of[order[np.minimum(first + 1, len(order) - 1)]], n_f)
    free = np.flatnonzero(~tree)
    lo, hi = np.minimum(own1[free], own2[free]), np.maximum(own1[free], own2[free])
    key = lo * (n_f + 1) + hi
    ukey, upos = np.unique(key, return_index=True)  # parallel dual edges: the first one may join the tree
    ue = free[upos]
    dual = coo_matrix((np.ones(len(ukey)), (ukey // (n_f + 1), ukey % (n_f + 1))), shape=(n_f + 1, n_f + 1))
    _, dpred = breadth_first_order(dual.tocsr(), n_f, directed=False, return_predecessors=True)
    node = np.flatnonzero(dpred >= 0)
    tkey = np.minimum(node, dpred[node]) * (n_f + 1) + np.maximum(node, dpred[node])
    cotree = np.zeros(n_e, dtype=bool)
    cotree[ue[np.searchsorted(ukey, tkey)]] = True
    loops = []
    for e_i in np.flatnonzero(~tree & ~cotree):
        u, v = int(a[e_i]), int(b[e_i])
        if not (reach[u] and reach[v]):
            continue
        pu, pv = [u], [v]
        anc_u = {u: 0}
        while pred[pu[-1]] >= 0:
            pu.append(int(pred[pu[-1]]))
            anc_u[pu[-1]] = len(pu) - 1
        while pv[-1] not in anc_u and pred[pv[-1]] >= 0:
            pv.append(int(pred[pv[-1]]))
        if pv[-1] not in anc_u:
            continue
        cut = anc_u[pv[-1]]
        cycle = pu[: cut + 1][::-1] + pv[:-1]  # lca ... u, then the edge u -> v, then v ... back to lca
        length = float(d[u] + d[v] - 2 * d[pv[-1]] + w[e_i])
        loops.append((length, [int(verts[x]) for x in cycle]))
    return loops


def small_handle_loops(vertices: np.ndarray, faces: np.ndarray, max_loop: float) -> list[tuple[float, list[int]]]:
    """Candidate loops (length mm, vertex cycle) no longer than ``max_loop``, shortest first, vertex-disjoint."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    edges, face_edges = _edges(f)
    lengths = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    n = len(v)
    graph = coo_matrix((np.r_[lengths, lengths], (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                       shape=(n, n)).tocsr()
    radius = 0.75 * max_loop  # the loops close through the ball's seed; those up to max_loop are kept
    seeds = _seeds(v, 0.5 * radius)
    vf_order, vf_start = _vertex_faces(f, n)
    found: list[tuple[float, list[int]]] = []
    for start in range(0, len(seeds), 64):
        batch = seeds[start:start + 64]
        dist = dijkstra(graph, indices=batch, limit=radius * 1.0001)
        for row, s in zip(dist, batch):
            found.extend(x for x in _region_loops(int(s), row, f, face_edges, edges, lengths, radius,
                                                  vf_order, vf_start)
                         if x[0] <= max_loop and len(x[1]) >= 3)
    found.sort(key=lambda x: x[0])
    used = np.zeros(n, dtype=bool)
    chosen: list[tuple[float, list[int]]] = []
    for length, cyc in found:
        if len(set(cyc)) != len(cyc) or used[cyc].any():
            continue
        chosen.append((length, cyc))
        used[cyc] = True
    return chosen


def _left_fan(c: int, nxt: int, prv: int, inc: np.ndarray, faces: np.ndarray) -> set[int] | None:
    """Faces around vertex c from the one with half-edge c -> nxt, turning until the one with prv -> c."""
    after = {}
    for fi in inc:
        tri = faces[fi]
        k = int(np.flatnonzero(tri == c)[0])
        after[int(tri[(k + 1) % 3])] = (int(fi), int(tri[(k + 2) % 3]))
    if nxt not in after:
        return None
    fan, x = set(), nxt
    for _ in range(len(inc)):
        fi, y = after[x]
        fan.add(fi)
        if y == prv:
            return fan
        if y not in after:
            return None
        x = y
    return None


def cut_loops(
    vertices: np.ndarray, faces: np.ndarray, loops: list[list[int]]
) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, int, int]]]:
    """Cut the mesh open along vertex-disjoint simple loops: the faces on each loop's right get copies
    of its vertices. Returns (vertices, faces, cut) with two boundary loops per cut and, for every
    loop cut, (its index, a face on its left, a face on its right, the id of the copy of its first
    vertex; the copies are consecutive); a loop through a vertex whose faces do not form one fan
    is not cut."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.array(faces, dtype=np.int64)
    order, starts = _vertex_faces(f, len(v))
    new_v = [v]
    next_id = len(v)
    sides = []
    for j, cyc in enumerate(loops):
        k = len(cyc)
        plan = []
        for i, c in enumerate(cyc):
            inc = order[starts[c]:starts[c + 1]]
            fan = _left_fan(c, cyc[(i + 1) % k], cyc[i - 1], inc, f)
            if fan is None:
                plan = None
                break
            plan.append((c, [int(x) for x in inc if int(x) not in fan], next(iter(fan))))
        if plan is None or not all(p[1] for p in plan):
            continue
        sides.append((j, plan[0][2], plan[0][1][0], next_id))
        for c, right, _ in plan:
            for fi in right:
                f[fi][f[fi] == c] = next_id
            new_v.append(v[c:c + 1])
            next_id += 1
    return np.vstack(new_v), f, sides


def cap_cuts(
    vertices: np.ndarray, faces: np.ndarray, loops: list[list[int]], sides: list[tuple[int, int, int, int]],
    relax: int = 3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Close both holes of every cut with a fan around a new centre vertex (no chord between loop
    vertices, so no edge is doubled), shift each cap with its loop by 0.3 loop edges towards its own
    side and relax them (``relax`` Laplacian steps of 0.5 on those vertices only), so that the two
    caps of a cut do not touch. (Concentric rings instead of one fan were tried: more crossings
    refused, genus 7 -> 12 left on a motor can, and slower checks.)
    Returns (vertices, faces, owner): owner (V,) int, the index into ``loops`` of the loop a
    vertex (on it, its copy or a cap centre) belongs to, else -1."""
    base = np.asarray(vertices, dtype=np.float64)
    v = [base]
    f = [np.asarray(faces, dtype=np.int64)]
    n = len(base)
    owned: list[np.ndarray] = []
    owners: list[int] = []
    for j, _, _, first_copy in sides:
        left = np.asarray(loops[j], dtype=np.int64)
        right = first_copy + np.arange(len(left))
        for ring, flip in ((left, True), (right, False)):
            centre = n
            n += 1
            v.append(base[ring].mean(axis=0, keepdims=True))
            nxt = np.roll(ring, -1)
            fan = np.stack([nxt, ring, np.full_like(ring, centre)], axis=1)
            f.append(fan if flip else fan[:, ::-1])
            owned.append(np.r_[ring, centre])
            owners.append(j)
    V, F = np.vstack(v), np.vstack(f)
    owner = -np.ones(len(V), dtype=np.int64)
    for ids, j in zip(owned, owners):
        owner[ids] = j
    if not owned:
        return V, F, owner
    mv = np.unique(np.concatenate(owned))
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    a = coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                   shape=(len(V), len(V))).tocsr()
    deg = np.asarray(a.sum(axis=1)).ravel()
    for ids in owned:  # shift each cap as a whole towards its own side: the two caps of a cut never touch
        ring = ids[:-1]
        d = ((a[ring] @ V) / deg[ring, None] - V[ring]).mean(axis=0)
        norm = np.linalg.norm(d)
        if norm > 0:
            step = 0.3 * np.linalg.norm(V[np.roll(ring, -1)] - V[ring], axis=1).mean()
            V[ids] += step * d / norm
    for _ in range(relax):
        avg = (a[mv] @ V) / deg[mv, None]
        V[mv] = 0.5 * V[mv] + 0.5 * avg
    return V, F, owner


def _crossing_caps(vertices: np.ndarray, faces: np.ndarray, owner: np.ndarray) -> set[int]:
    """Loops (ids in ``owner``) whose faces intersect another face of the mesh. Only the faces near
    the cuts are tested (a ball around each loop), not the whole mesh."""
    from scipy.spatial import cKDTree

    from paramcad.reconstruct.checks import self_intersecting_pairs

    ids = np.flatnonzero(owner >= 0)
    if not len(ids):
        return set()
    groups = owner[ids]
    near = np.zeros(len(vertices), dtype=bool)
    tree = cKDTree(vertices)
    for j in np.unique(groups):
        ring = vertices[ids[groups == j]]
        c = ring.mean(axis=0)
        near[tree.query_ball_point(c, 1.5 * float(np.linalg.norm(ring - c, axis=1).max()) + 1e-9)] = True
    sub = np.flatnonzero(near[faces].any(axis=1))
    pairs = self_intersecting_pairs(vertices, faces[sub])
    if not len(pairs):
        return set()
    return set(owner[faces[sub[pairs.reshape(-1)]]].reshape(-1).tolist()) - {-1}


def _largest_piece(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The largest edge-connected component (by area) and the share of the area outside it."""
    from paramcad.reconstruct.poisson import face_components

    labels = face_components(f, len(v))
    if labels.max() == 0:
        return v, f, 0.0
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    per = np.bincount(labels, weights=area)
    keep = labels == int(np.argmax(per))
    used = np.unique(f[keep])
    remap = -np.ones(len(v), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return v[used], remap[f[keep]], float(1.0 - per.max() / per.sum())


def remove_small_handles(
    vertices: np.ndarray, faces: np.ndarray, max_loop: float, rounds: int = 6, max_loop_vertices: int = 256,
    max_area_lost: float = 0.01,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Cut and cap the handles whose waist is at most ``max_loop`` mm (module docstring).

    vertices : (V, 3) float, mm; faces : (F, 3) int, a closed, connected, outward mesh.
    The cuts of one round must leave the mesh in one piece: where they split it,
    a spanning forest of the pieces stays uncut (the waist of a peg, a second
    loop around the same tube). Loops whose caps intersect the surface are left
    uncut. A round that drops more than ``max_area_lost`` of the area is not
    applied. Loops of more than ``max_loop_vertices`` vertices are not cut.
    Returns (vertices, faces, info): genus before / after, loops cut / left,
    rounds run, area share dropped.
    """
    from paramcad.reconstruct.poisson import face_components

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    g = genus(v, f)  # the genus of the current (v, f), kept up to date instead of recounted
    info = {"genus_before": g, "loops_cut": 0, "loops_left": 0, "rounds": 0, "area_dropped": 0.0}
    _, face_edges = _edges(f)
    if (np.bincount(face_edges.reshape(-1)) != 2).any():  # not closed and manifold: genus has no meaning here
        info.update(genus_after=g, skipped="not a closed manifold mesh")
        return v, f, info
    for _ in range(rounds):
        if g <= 0:
            break
        loops = [cyc for _, cyc in small_handle_loops(v, f, max_loop) if len(cyc) <= max_loop_vertices]
        if not loops:
            break
        info["rounds"] += 1
        cv, cf, sides = cut_loops(v, f, loops)
        labels = face_components(cf, len(cv))
        if labels.max() > 0:
            # the cuts split the mesh: keep uncut a spanning forest of the pieces (loops joining two of them)
            parent = list(range(int(labels.max()) + 1))

            def find(x: int) -> int:
                while parent[x] != x:
                    parent[x] = parent[parent[x]]
                    x = parent[x]
                return x

            keep = []
            for j, left, right, _ in sides:
                a, b = find(int(labels[left])), find(int(labels[right]))
                if a == b:
                    keep.append(loops[j])
                else:
                    parent[a] = b
            info["loops_left"] += len(sides) - len(keep)
            loops = keep
            if not loops:
                break
            cv, cf, sides = cut_loops(v, f, loops)
        for _attempt in range(3):  # caps that cross the surface: leave their loops uncut, redo the round
            nv, nf, owner = cap_cuts(cv, cf, loops, sides)
            hit = _crossing_caps(nv, nf, owner)
            if not hit:
                break
            info["loops_left"] += len(hit)
            loops = [c for j, c in enumerate(loops) if j not in hit]
            cv, cf, sides = cut_loops(v, f, loops)
        if hit or not loops:
            break
        nv, nf, lost = _largest_piece(nv, nf)
        g_new = genus(nv, nf)
        if lost > max_area_lost or g_new >= g:
            break
        info["loops_cut"] += len(sides)
        info["area_dropped"] += lost
        v, f, g = nv, nf, g_new
    info["genus_after"] = g
    return v, f, info
