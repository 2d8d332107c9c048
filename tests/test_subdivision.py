"""Subdivision never culls medium: every point inside an object (F < 0, F evaluated at the point)
that the camera sees lies in a leaf cell listing that object, with every perturbation whose
support holds the point (Q_i > 0 there) live in it -- whether the root tiles are the leaf tiles
(few perturbations) or coarser (many), and for each worker's share of the tiles."""

import os

import numpy as np
import pytest

from fclouds import quadrics as qd
from fclouds import scene as sc
from fclouds.camera import Camera
from fclouds.objects import compile_scene
from fclouds.subdivision import subdivide

from reference import trs, untextured_cumulus

EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")


def _cumulus():
    d = untextured_cumulus(edge=0.25, density=4.0)
    return sc.validate(d, base_dir=EXAMPLES)


def _many_bulges(n=400):
    """A rotated, scaled ellipsoid with n small bulges and carvings scattered over it."""
    d = untextured_cumulus(edge=0.1, density=4.0)
    rng = np.random.default_rng(7)
    obj = d["objects"][0]
    obj["perturbations"] = [{"center": list(rng.uniform(-1.6, 1.6, 3) * [1.0, 0.8, 0.5]),
                             "radii": list(rng.uniform(0.08, 0.3, 3)),
                             "amplitude": float(rng.choice([-1.0, 0.6]) * rng.uniform(0.5, 2))}
                            for _ in range(n)]
    obj["matrix_world"] = trs((0.2, 0.1, 0.0), (1, 2, 3), 0.4, (1.1, 0.9, 1.0)).tolist()
    return sc.validate(d, base_dir=EXAMPLES)


def _inside_points(camera, obj, n, rng):
    """Points in the object's world box that the camera sees, with F there (object space; inf
    outside the object's clip box) and each perturbation's Q."""
    lo, hi = obj.world_box()
    p = lo + (hi - lo) * rng.random((n, 3))
    px, py, t = camera.project(p)
    seen = (px >= 0) & (px < camera.width) & (py >= 0) & (py < camera.height) & \
        (t > camera.near) & (t < camera.far)
    p, px, py, t = p[seen], px[seen], py[seen], t[seen]
    q = obj.to_object(p)
    F = np.where(obj.in_box(q), obj.F(q), np.inf)       # (outside its clip box: no medium)
    Q = qd.evaluate(obj.pcoef, q) if obj.npert else np.zeros((len(q), 0))
    return px, py, t, F, Q


@pytest.mark.parametrize("build,size", [(_cumulus, (320, 180)), (_cumulus, (1280, 720)),
                                        (_many_bulges, (320, 180))],
                         ids=["12-bulges-leaf-tile-roots", "12-bulges-coarser-roots",
                              "400-bulges-coarser-roots"])
@pytest.mark.parametrize("share", [None, 2], ids=["whole", "worker-shares"])
def test_leaves_hold_every_inside_point_and_its_perturbations(build, size, share):
    scene = build()
    W, H = size
    camera = Camera(scene["camera"], W, H)
    cs = compile_scene(scene, EXAMPLES)
    obj = cs.objects[0]
    shares = [None] if share is None else [(k, share) for k in range(share)]
    parts = [subdivide(camera, cs, leaf=16, share=s) for s in shares]
    rng = np.random.default_rng(11)
    px, py, t, F, Q = _inside_points(camera, obj, 20000, rng)
    inside = np.nonzero(F < -1e-9)[0]
    assert len(inside) > 500
    found = np.zeros(len(px), dtype=bool)
    for L in parts:
        for c in range(len(L.x0)):
            # the points in leaf c (inside the object or not: F is sampled all over a leaf)
            m = np.nonzero((px >= L.x0[c]) & (px < L.x1[c]) & (py >= L.y0[c]) & (py < L.y1[c])
                           & (t >= L.t0[c]) & (t <= L.t1[c]))[0]
            if len(m) == 0:
                continue
            assert not found[m].any(), "leaves overlap"
            found[m] = True
            pairs = np.nonzero((L.pair_cell == c) & (L.pair_obj == 0))[0]
            if len(pairs) == 0:
                assert not (F[m] < -1e-9).any(), "a leaf holding inside points omits the object"
                continue
            live = L.trip_pert[L.trip_pair == pairs[0]]
            dropped = np.setdiff1d(np.arange(obj.npert), live)
            assert not (Q[np.ix_(m, dropped)] > 0).any(), \
                "a perturbation whose support reaches a leaf's point was pruned there"
    found = found[inside]
    assert found.all(), f"{(~found).sum()} inside points lie in no leaf"


def _shell():
    """A thin shell: an ellipsoid carved by one big dent (a single perturbation: the root's depth
    splits are made at once, several deep)."""
    d = untextured_cumulus(edge=0.05, density=1.5)
    d["objects"][0]["perturbations"] = [{"center": [0.0, 0.0, 0.0], "radii": [1.85, 1.35, 0.87],
                                         "amplitude": 40.0}]
    return sc.validate(d, base_dir=EXAMPLES)


def _leaf_rows(L):
    """Each leaf as (x0, y0, x1, y1, t0, t1, F bounds, live perturbations), sorted."""
    rows = []
    for c in range(len(L.x0)):
        p = np.nonzero(L.pair_cell == c)[0]
        rows.append((int(L.x0[c]), int(L.y0[c]), int(L.x1[c]), int(L.y1[c]), float(L.t0[c]),
                     float(L.t1[c]), tuple(L.pair_lo[p]), tuple(L.pair_hi[p]),
                     tuple(tuple(sorted(L.trip_pert[L.trip_pair == q])) for q in p)))
    return sorted(rows)


@pytest.mark.parametrize("build", [_shell, _cumulus], ids=["shell-1-bulge", "cumulus-12-bulges"])
@pytest.mark.parametrize("share", [None, (0, 2), (1, 2)], ids=["whole", "worker-0", "worker-1"])
def test_root_depth_splits_made_at_once_give_the_leaves_of_splitting_level_by_level(
        build, share, monkeypatch):
    """The root cells' first depth splits, made before any bound (subdivision.ROOT_CELLS), yield
    exactly the leaves -- cells, F bounds, live perturbations -- that splitting one level at a
    time does where no slice they make is filled by its objects (a filled cell is not split
    level by level; its slices hold the same medium, and the march merges them again).  The
    shares' cells together are the whole render's: tests/test_parallel.py."""
    from fclouds import subdivision
    scene = build()
    camera = Camera(scene["camera"], 320, 180)
    cs = compile_scene(scene, EXAMPLES)
    stats = {}
    at_once = subdivide(camera, cs, leaf=16, share=share, stats=stats)
    monkeypatch.setattr(subdivision, "ROOT_CELLS", 0)
    stats1 = {}
    by_level = subdivide(camera, cs, leaf=16, share=share, stats=stats1)
    assert len(at_once.x0) > 50
    assert _leaf_rows(at_once) == _leaf_rows(by_level)
    if build is _shell:          # the splits were made at once: fewer levels of bounds
        assert stats["cells_visited"] != stats1["cells_visited"]
