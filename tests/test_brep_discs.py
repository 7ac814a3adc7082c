"""Disc topology of patches and the peeling of non-disc patches (paramcad.brep.discs)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from paramcad.brep import BRepConfig
from paramcad.brep.discs import patch_is_disc, patch_stats, peel_discs
from paramcad.brep.mesh import mesh_topology


def _torus_topo(major: int = 32, minor: int = 12):
    m = trimesh.creation.torus(20.0, 5.0, major_sections=major, minor_sections=minor)
    return mesh_topology(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))


def _ring_band(topo, width_deg: float = 25.0) -> np.ndarray:
    """Faces of the torus whose centroid angle about z lies within width_deg of 0: an annulus."""
    c = topo.vertices[topo.faces].mean(axis=1)
    ang = np.degrees(np.arctan2(c[:, 1], c[:, 0]))
    return np.flatnonzero(np.abs(ang) < width_deg)


def _labels(n_faces: int, pieces: list[np.ndarray]) -> np.ndarray:
    lab = np.zeros(n_faces, dtype=np.int64)  # label 0: everything else
    for i, p in enumerate(pieces):
        lab[p] = i + 1
    return lab


def test_patch_stats_of_an_annulus_and_a_disc():
    topo = _torus_topo()
    band = _ring_band(topo)  # a tube slice: a cylinder (annulus), chi 0, two loops
    lab = np.zeros(len(topo.faces), dtype=np.int64)
    lab[band] = 1
    s = patch_stats(topo, lab)
    assert s["chi"][1] == 0 and s["loops"][1] == 2
    assert not patch_is_disc(topo, lab)[1]
    lab2 = np.zeros(len(topo.faces), dtype=np.int64)
    lab2[band[:1]] = 1
    assert patch_is_disc(topo, lab2)[1]


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.integers(3, 40))
def test_patch_stats_of_some_patches_equal_those_of_all(seed, n_seeds):
    """Figures for a subset of the patches (what a refinement tests) are those of the full
    computation on that subset; nearest-seed labels on a torus give annuli, pinched and
    disconnected patches as well as discs (the loop count of a pinched patch is not compared)."""
    from scipy.spatial import cKDTree

    topo = _torus_topo(24, 10)
    rng = np.random.default_rng(seed)
    c = topo.vertices[topo.faces].mean(axis=1)
    lab = cKDTree(c[rng.choice(len(c), n_seeds, replace=False)]).query(c)[1]
    full = patch_stats(topo, lab)
    sub = rng.choice(n_seeds, max(1, n_seeds // 3), replace=False)
    part = patch_stats(topo, lab, sub)
    for k in ("faces", "chi", "pinched", "boundary"):
        assert np.array_equal(part[k][sub], full[k][sub]), k
    plain = sub[~full["pinched"][sub]]
    assert np.array_equal(part["loops"][plain], full["loops"][plain])
    assert np.array_equal(patch_is_disc(topo, lab, sub)[sub], patch_is_disc(topo, lab)[sub])
    rest = np.setdiff1d(np.arange(n_seeds), sub)
    assert not patch_is_disc(topo, lab, sub)[rest].any() and (part["faces"][rest] == 0).all()


def test_peel_cuts_an_annulus_into_discs():
    topo = _torus_topo()
    band = _ring_band(topo)
    pieces = peel_discs(topo, band)
    assert len(pieces) >= 2  # an annulus is no disc: at least one cut
    assert np.array_equal(np.sort(np.concatenate(pieces)), np.sort(band))  # a partition
    assert patch_is_disc(topo, _labels(len(topo.faces), pieces))[1:].all()
    # greedy growth keeps the pieces large: most of the band is one disc
    assert max(len(p) for p in pieces) >= 0.5 * len(band)


def test_peel_leaves_a_disc_whole():
    topo = _torus_topo()
    band = _ring_band(topo)
    c = topo.vertices[topo.faces[band]].mean(axis=1)
    half = band[c[:, 2] > 0]  # the upper half of the band: a disc
    assert patch_is_disc(topo, _labels(len(topo.faces), [half]))[1]
    pieces = peel_discs(topo, half)
    assert len(pieces) == 1 and np.array_equal(pieces[0], np.sort(half))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), size=st.integers(1, 400))
def test_peel_gives_discs_for_any_face_set(seed, size):
    """Random face sets of a torus (any topology, possibly disconnected): the pieces
    partition the set and every piece is an edge-connected topological disc."""
    topo = _torus_topo(24, 10)
    rng = np.random.default_rng(seed)
    # a random walk region plus scattered faces: handles, holes and islands all occur
    f = int(rng.integers(len(topo.faces)))
    region = {f}
    for _ in range(size):
        f = int(topo.twin_face[f, rng.integers(3)])
        region.add(f)
        if rng.random() < 0.05:
            region.add(int(rng.integers(len(topo.faces))))
    faces = np.array(sorted(region))
    pieces = peel_discs(topo, faces)
    assert np.array_equal(np.sort(np.concatenate(pieces)), faces)
    lab = _labels(len(topo.faces), pieces)
    assert patch_is_disc(topo, lab)[1:].all()
    # edge-connected: one component per piece
    for p in pieces:
        inside = np.zeros(len(topo.faces), dtype=bool)
        inside[p] = True
        seen, stack = {int(p[0])}, [int(p[0])]
        while stack:
            x = stack.pop()
            for g in topo.twin_face[x]:
                if inside[g] and int(g) not in seen:
                    seen.add(int(g))
                    stack.append(int(g))
        assert len(seen) == len(p)


def test_enforce_peels_a_patch_that_stays_an_annulus():
    """A planted annulus patch under peel_round=0 is cut at once; the pieces are locked
    and no later merge of the disc loop glues them back."""
    from paramcad.brep.cells import edge_weights, scale_normals
    from paramcad.brep.validity import DiscRules, enforce_discs

    topo = _torus_topo()
    band = _ring_band(topo, 12.0)
    c = topo.vertices[topo.faces].mean(axis=1)
    labels = np.where(np.degrees(np.arctan2(c[:, 1], c[:, 0])) > 0, 0, 1).astype(np.int64)
    labels[band] = 2  # two big patches (each an annulus too) and the planted small band
    prim = np.full(3, -1, dtype=np.int64)
    cfg = BRepConfig(peel_round=0, min_patch_faces=4)
    weights = edge_weights(topo, cfg)
    normals = scale_normals(topo, cfg.normal_scale)
    rules = DiscRules(topo, [], cfg, weights, normals)
    new, new_prim, locked = enforce_discs(rules, labels, prim)
    assert patch_is_disc(topo, new).all()
    assert locked.any() and len(new_prim) == int(new.max()) + 1
    # a second pass keeps the locked pieces as they are
    again, _, locked2 = enforce_discs(rules, new, new_prim, locked)
    assert np.array_equal(locked, locked2)
    for q in np.unique(new[locked]):
        faces = np.flatnonzero(new == q)
        assert len(np.unique(again[faces])) == 1 and (again == again[faces[0]]).sum() == len(faces)


@pytest.mark.parametrize("name", ["peel_round", "repair_rounds"])
def test_round_settings_are_validated(name):
    with pytest.raises(ValueError, match=name):
        BRepConfig(**{name: -1})


def test_repair_split_is_locked_and_stays_split():
    """refine_segmentation(lock=True) (the repair of invalid faces) locks the halves of a
    split patch; a later refinement of other patches does not merge them back."""
    from paramcad.brep.refine import refine_segmentation
    from paramcad.brep.segmentation import segment

    m = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    topo = mesh_topology(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))
    cfg = BRepConfig(min_patches=20, max_patches=200)
    seg = segment(topo, cfg)
    n_f = np.bincount(seg.labels, minlength=seg.n_patches)
    q = int(np.argmax(n_f))
    faces = np.flatnonzero(seg.labels == q)
    rep = refine_segmentation(topo, seg, cfg, split=[q], limit=False, lock=True)
    assert rep.n_patches == seg.n_patches + 1
    assert rep.locked is not None and rep.locked[faces].all() and rep.locked.sum() == len(faces)
    halves = np.unique(rep.labels[faces])
    assert len(halves) == 2 and np.isin(rep.labels, halves).sum() == len(faces)
    # without lock nothing is locked
    plain = refine_segmentation(topo, seg, cfg, split=[q], limit=False)
    assert plain.locked is not None and not plain.locked.any()
    # refining another patch keeps the locked halves as they are
    other = int(np.argmax(np.where(np.isin(np.arange(rep.n_patches), halves), -1, np.bincount(rep.labels))))
    again = refine_segmentation(topo, rep, cfg, split=[other], limit=False)
    assert np.array_equal(again.locked, rep.locked)
    assert len(np.unique(again.labels[faces])) == 2 and np.isin(again.labels, np.unique(again.labels[faces])).sum() == len(faces)
    assert patch_is_disc(topo, again.labels).all()


def _sphere_segmentation():
    from paramcad.brep.segmentation import segment

    m = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    topo = mesh_topology(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))
    cfg = BRepConfig(min_patches=20, max_patches=200)
    return topo, cfg, segment(topo, cfg)


def _border_face(topo, labels):
    """A face with two neighbours in its own patch and one in another: (face, own, other)."""
    nb = labels[topo.twin_face]
    same = (nb == labels[:, None]).sum(axis=1)
    f = int(np.flatnonzero(same == 2)[0])
    other = int(nb[f][nb[f] != labels[f]][0])
    return f, int(labels[f]), other


def test_dissolve_gives_a_tiny_patch_to_the_right_neighbour():
    """dissolve_patches (the repair of invalid faces too small to split): a one-face patch on a
    border goes to the neighbour it shares more edges with, free-form neighbours first and
    unlocked before locked ones; the merged patch is locked, and an analytic neighbour
    of another primitive turns free-form."""
    from paramcad.brep.validity import dissolve_patches

    topo, _, seg = _sphere_segmentation()
    f, own, other = _border_face(topo, seg.labels)
    labels = seg.labels.copy()
    labels[f] = seg.n_patches  # a planted patch of one face
    planted = np.array([seg.n_patches])
    prim = np.full(seg.n_patches + 1, -1, dtype=np.int64)
    nothing = np.zeros(len(labels), dtype=bool)
    first_of = lambda lab, p: lab[np.flatnonzero(seg.labels == p)[0]]  # noqa: E731
    new, new_prim = dissolve_patches(topo, labels, prim, planted, nothing.copy())
    # back where it came from (2 shared edges against 1): the partition is the segmentation's again
    assert len(new_prim) == seg.n_patches
    assert len(np.unique(np.column_stack([new, seg.labels]), axis=0)) == seg.n_patches
    assert patch_is_disc(topo, new).all()
    # the own patch locked: the unlocked other one takes it
    locked = nothing.copy()
    locked[seg.labels == own] = True
    locked[f] = False
    new1, _ = dissolve_patches(topo, labels, prim, planted, locked)
    assert new1[f] == first_of(new1, other)
    # the merged patch is locked, all of it (the disc loop would split it again)
    assert locked[new1 == new1[f]].all() and locked.sum() == (seg.labels == own).sum() - 1 + (new1 == new1[f]).sum()
    # both locked: more shared edges wins
    locked = nothing.copy()
    locked[np.isin(seg.labels, [own, other])] = True
    locked[f] = False
    new1, _ = dissolve_patches(topo, labels, prim, planted, locked)
    assert new1[f] == first_of(new1, own) and locked[f]
    # the own patch analytic, the other free-form: it goes to the free-form one
    prim2 = prim.copy()
    prim2[own] = 0
    new2, prim_new2 = dissolve_patches(topo, labels, prim2, planted, nothing.copy())
    assert new2[f] == first_of(new2, other) and prim_new2[first_of(new2, own)] == 0
    # both analytic, of other primitives: more shared edges wins, and the merged patch is free-form
    prim3 = prim.copy()
    prim3[own], prim3[other] = 0, 1
    new3, prim_new3 = dissolve_patches(topo, labels, prim3, planted, nothing.copy())
    assert new3[f] == first_of(new3, own) and prim_new3[first_of(new3, own)] == -1


def test_repair_merges_a_patch_too_small_to_split():
    """refine_segmentation(dissolve=[q]) on a planted 6-face patch q (under the
    2 * min_patch_faces a split needs): the patch is gone, its faces joined a neighbour,
    every patch is a disc; asked to split it instead, the 6 faces stay a patch."""
    from paramcad.brep.refine import refine_segmentation
    from paramcad.brep.segmentation import Segmentation, extract_borders

    topo, cfg, seg = _sphere_segmentation()
    f, own, _ = _border_face(topo, seg.labels)
    labels = seg.labels.copy()
    tri = [f]  # 6 faces of the own patch grown from f: over min_patch_faces (4), under 8
    while len(tri) < 6:
        tri.append(next(int(g) for x in tri for g in topo.twin_face[x] if seg.labels[g] == own and g not in tri))
    labels[tri] = seg.n_patches
    prim = np.full(seg.n_patches + 1, -1, dtype=np.int64)
    assert patch_is_disc(topo, labels)[seg.n_patches]
    planted = Segmentation(labels, prim, (), *extract_borders(topo, labels))
    q = planted.n_patches - 1
    kept = refine_segmentation(topo, planted, cfg, split=[q], limit=False, lock=True)
    assert kept.n_patches == planted.n_patches  # (border smoothing may move a face or two of it)
    merged = refine_segmentation(topo, planted, cfg, dissolve=[q], limit=False, lock=True)
    assert merged.n_patches == planted.n_patches - 1
    host = merged.labels[tri[0]]
    assert (merged.labels[tri] == host).all() and (merged.labels == host).sum() > len(tri)
    assert patch_is_disc(topo, merged.labels).all()


def _folded_cap():
    """An icosphere split into a cap of polar angle < 120 deg (folded: the faces past
    90 deg face away from its mean normal, the pole) and the rest."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    topo = mesh_topology(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))
    polar = np.degrees(np.arccos(np.clip(topo.centroids[:, 2] / np.linalg.norm(topo.centroids, axis=1), -1, 1)))
    labels = (polar >= 120.0).astype(np.int64)  # 0: the folded cap, 1: the bottom cap
    return topo, labels, polar


def test_folded_patches_finds_a_cap_past_the_equator():
    """A cap of 120 deg folds over its mean plane, one of 80 deg does not (analytic oracle:
    the mean normal of a spherical cap is its axis; faces past 90 deg have cos < 0)."""
    from paramcad.brep.folds import folded_patches

    topo, labels, polar = _folded_cap()
    assert folded_patches(topo, labels).tolist() == [0]
    assert folded_patches(topo, labels, np.array([1])).tolist() == []
    small = np.where(polar < 80.0, 0, 1)  # now the other side (100 deg) folds
    assert folded_patches(topo, small).tolist() == [1]


def test_unfold_cuts_a_fold_into_discs_facing_one_way():
    """cut_patches_by_side cuts the folded cap into the pieces facing towards (polar < 90 deg) and away
    from its mean normal and locks them; refine_segmentation(unfold=...) then makes every
    piece a disc and none of them folds."""
    from paramcad.brep.folds import folded_patches
    from paramcad.brep.refine import refine_segmentation
    from paramcad.brep.segmentation import Segmentation, extract_borders
    from paramcad.brep.validity import cut_patches_by_side

    topo, labels, polar = _folded_cap()
    locked = np.zeros(len(labels), dtype=bool)
    new, prim = cut_patches_by_side(topo, labels, np.array([-1, -1]), np.array([0]), locked)
    assert len(prim) >= 3 and (prim == -1).all()  # (+ faces exactly at 90 deg, cut again)
    cap = labels == 0
    towards, away = np.unique(new[cap & (polar < 89.0)]), np.unique(new[cap & (polar > 91.0)])
    assert len(towards) == 1 and len(away) == 1 and towards[0] != away[0]
    assert locked[cap].all() and not locked[~cap].any()
    assert len(np.unique(new[~cap])) == 1 and np.unique(new[~cap])[0] not in (towards[0], away[0])
    # through the segmentation, on discs: the folded cap in two halves (0, 2), each still folded
    half = np.where(cap & (topo.centroids[:, 0] >= 0), 0, np.where(cap, 2, 1))
    seg = Segmentation(half, np.array([-1, -1, -1]), (), *extract_borders(topo, half))
    assert folded_patches(topo, seg.labels).tolist() == [0, 2]
    out = refine_segmentation(topo, seg, BRepConfig(min_patches=2, max_patches=200), unfold=[0], lock=True)
    assert patch_is_disc(topo, out.labels).all()
    pieces = np.unique(out.labels[half == 0])
    assert len(pieces) >= 2 and not len(folded_patches(topo, out.labels, pieces))
    assert out.locked is not None and out.locked[half == 0].all()


def test_refinement_leaves_the_other_patches_as_they_were():
    """refine_segmentation splits the requested patch and moves faces only between the
    patches that hold its faces: every patch that does not border it keeps exactly its
    faces (so its border curves and surface are not fitted again). On a noisy sphere the
    border smoothing and the disc loop, run over the whole mesh, moved faces everywhere."""
    from paramcad.brep.refine import refine_segmentation
    from paramcad.brep.segmentation import segment

    m = trimesh.creation.icosphere(subdivisions=5, radius=30.0)
    rng = np.random.default_rng(3)
    v = np.asarray(m.vertices, dtype=np.float64)
    v *= (1.0 + 0.004 * rng.standard_normal(len(v)))[:, None]  # radial noise, 0.12 mm rms
    topo = mesh_topology(v, np.asarray(m.faces, dtype=np.int64))
    cfg = BRepConfig(min_patches=60, max_patches=400)
    seg = segment(topo, cfg)
    n_f = np.bincount(seg.labels, minlength=seg.n_patches)
    q = int(np.argmax(n_f))
    new = refine_segmentation(topo, seg, cfg, split=[q], limit=False)
    assert new.n_patches >= seg.n_patches + 1
    assert len(np.unique(new.labels[seg.labels == q])) >= 2
    near = {q} | {b.left for b in seg.borders if b.right == q} | {b.right for b in seg.borders if b.left == q}
    before = {tuple(f) for p, f in enumerate(seg.patch_faces()) if p not in near}
    after = {tuple(f) for f in new.patch_faces()}
    assert before <= after
    assert patch_is_disc(topo, new.labels).all()


def test_a_sliver_cut_off_by_a_split_goes_to_a_neighbour_not_back():
    """shed_slivers: the piece of a split patch under min_patch_faces joins the neighbour
    it shares most edges with among the other patches, not its sibling (merged back into
    the sibling the split would undo itself)."""
    from paramcad.brep.validity import shed_slivers

    topo, cfg, seg = _sphere_segmentation()
    f, q, r = _border_face(topo, seg.labels)
    parent = np.flatnonzero(seg.labels == q)
    labels = seg.labels.copy()
    labels[f] = seg.n_patches  # the split's sliver: one face on the border with r
    prim = np.concatenate([seg.patch_primitive, [seg.patch_primitive[q]]])
    out, prim_out = shed_slivers(topo, labels, prim, [parent], cfg.min_patch_faces, np.zeros(len(labels), bool))
    assert len(prim_out) == seg.n_patches
    assert out[f] == out[np.flatnonzero(seg.labels == r)[0]]  # joined r
    assert len(np.unique(out[parent])) == 2 and (out == out[f]).sum() == (seg.labels == r).sum() + 1
    # a sliver with no other free neighbour of its kind stays (nothing to give it to)
    alone, _ = shed_slivers(topo, labels, prim, [np.arange(len(labels))], cfg.min_patch_faces,
                               np.zeros(len(labels), bool))
    assert np.array_equal(alone, labels)
