"""Adaptive pixels (fclouds.adaptive): at loose tolerances a lattice of pixels is traced first and
the others only where it disagrees.  Truths: fields whose neighbour mean is exact (affine), a
step edge, a T = 0.5 contour, the analytic chord of a homogeneous ellipsoid (with and without an
occluder cutting it), and the same scene traced at every pixel."""

import math

import numpy as np
import pytest

from fclouds import adaptive, render_scene
from fclouds import scene as sc

from reference import look_at, trs
from test_render import CAMERAS, alpha_of, ellipsoid, ellipsoid_chords, make_scene


def _tiles(W, H, leaf):
    ntx, nty = -(-W // leaf), -(-H // leaf)
    t = np.arange(ntx * nty)
    return (t % ntx) * leaf, (t // ntx) * leaf


def _canvas(field, W, H, leaf):
    """V (5, tiles * leaf * leaf), channels first, of an image field (H, W, 5), NaN outside
    the image."""
    tx0, ty0 = _tiles(W, H, leaf)
    ox, oy = np.meshgrid(np.arange(leaf), np.arange(leaf))
    px = tx0[:, None] + ox.ravel()[None, :]
    py = ty0[:, None] + oy.ravel()[None, :]
    ok = (px < W) & (py < H)
    V = np.full(px.shape + (5,), np.nan)
    V[ok] = field[py[ok], px[ok]]
    return V.reshape(-1, 5).T.copy(), ok.reshape(-1), tx0, ty0, (px, py)


@pytest.mark.parametrize("W,H", [(48, 32), (37, 21)])
def test_affine_fields_are_filled_exactly_and_nothing_more_is_traced(W, H):
    """The mean of a pixel's two (or four) lattice neighbours is the bilinear interpolation at
    its position: exact for an affine field.  A gentle gradient (neighbours within theta of
    each other) takes no extra rays, and every valid pixel ends up set, cropped tiles too."""
    leaf = 16
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    f = np.stack([0.5 + 0.002 * x, 0.4 + 0.001 * y, 0.3 + 0.001 * (x + y),
                  0.45 - 0.001 * x, 5.0 + 0.001 * y], axis=-1)   # T < 0.5: a depth
    V, ok, tx0, ty0, _ = _canvas(f, W, H, leaf)
    lat = adaptive.lattice(tx0, ty0, leaf, W, H)
    assert 0.25 < lat.sum() / ok.sum() < 0.45
    truth = V.copy()
    V[:, ~lat.reshape(-1)] = np.nan                 # only the lattice is known
    trace = adaptive.refine_and_fill(V, lat, tx0, ty0, leaf, W, H, adaptive.theta(0.05))
    assert not trace.any()
    assert np.isfinite(V[:, ok]).all()
    assert np.abs(V[:, ok] - truth[:, ok]).max() <= 1e-12


def test_a_step_edge_is_traced_where_the_neighbours_straddle_it():
    """An opaque half-plane (alpha 1 left of x = 10.5, colour too): every pixel whose lattice
    neighbours straddle the edge is traced, the others are exact."""
    W, H, leaf = 32, 16, 16
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    inside = x <= 10.5 + 0.3 * y
    f = np.zeros((H, W, 5))
    f[..., :3] = np.where(inside, 0.8, 0.2)[..., None]
    f[..., 3] = np.where(inside, 0.0, 1.0)
    f[..., 4] = np.where(inside, 7.0, np.inf)
    V, ok, tx0, ty0, (px, py) = _canvas(f, W, H, leaf)
    lat = adaptive.lattice(tx0, ty0, leaf, W, H).reshape(-1)
    truth = V.copy()
    V[:, ~lat] = np.nan
    trace = adaptive.refine_and_fill(V, lat.reshape(len(tx0), -1), tx0, ty0, leaf, W, H,
                                     adaptive.theta(0.1)).reshape(-1)
    filled = ok & ~lat & ~trace
    assert trace.sum() > 0 and filled.sum() > 0
    # what is filled is right, what is not is traced (no pixel of the edge interpolated)
    assert np.array_equal(V[:4, filled], truth[:4, filled])
    assert np.array_equal(V[4, filled], truth[4, filled])
    # the traced pixels are the ones next to the edge
    edge_x = 10.5 + 0.3 * py.reshape(-1)
    assert np.all(np.abs(px.reshape(-1)[trace] - edge_x[trace]) < 2.5)


def test_a_filled_pixel_has_a_depth_where_its_transmittance_is_below_half():
    """The depth pass is where a ray's T falls to 0.5 (none where it never does).  Across a
    gentle contour of T = 0.5 the lattice neighbours of a pixel may have a depth or not; the
    pixel is not traced for that (its colour and alpha interpolate fine), and gets a depth
    exactly where its interpolated T is below 0.5: the mean of its neighbours' that have one."""
    W, H, leaf = 32, 32, 16
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    T = 0.5 + 0.004 * (x - 10.3) + 0.002 * (y - 7.7)
    f = np.zeros((H, W, 5))
    f[..., :3] = 0.5
    f[..., 3] = T
    f[..., 4] = np.where(T < 0.5, 5.0 + 0.001 * x, np.inf)
    V, ok, tx0, ty0, _ = _canvas(f, W, H, leaf)
    lat = adaptive.lattice(tx0, ty0, leaf, W, H)
    truth = V.copy()
    V[:, ~lat.reshape(-1)] = np.nan
    trace = adaptive.refine_and_fill(V, lat, tx0, ty0, leaf, W, H, adaptive.theta(0.1))
    assert not trace.any()
    filled = ok & ~lat.reshape(-1)
    mixed = filled & (np.isfinite(truth[4]) != np.isfinite(V[4]))
    assert np.array_equal(np.isfinite(V[4, filled]), V[3, filled] < 0.5)
    # only pixels right at the contour can fall on the other side of it
    assert np.all(np.abs(truth[3, mixed] - 0.5) < 0.01)
    has = filled & np.isfinite(V[4]) & np.isfinite(truth[4])
    assert has.sum() > 50 and np.abs(V[4, has] - truth[4, has]).max() <= 0.0011


def test_homogeneous_ellipsoid_with_adaptive_pixels_matches_its_chords():
    """Analytic truth alpha = 1 - exp(-sigma chord) per pixel (ambient light, albedo 1:
    radiance = alpha), at tolerance 0.05: within the tolerance over the image and within
    theta / 2 at every pixel (an interpolated pixel lies between neighbours within theta of
    each other), with fewer than half the rays of tracing every pixel (of the tiles the object
    is in)."""
    sigma, tol = 1.7, 0.05
    cam = dict(CAMERAS["perspective-outside"], width=96, height=72)
    M = trs((0.2, -0.1, 0.3), (1, 2, 0.5), 0.7, (1.3, 0.8, 1.1))
    scene = make_scene([ellipsoid((2, 1.5, 1), M, sigma)], cam=cam, render={"tolerance": tol})
    chord, _ = ellipsoid_chords(scene)
    want = -np.expm1(-sigma * chord)
    res = render_scene(scene)
    full = render_scene(make_scene([ellipsoid((2, 1.5, 1), M, sigma)], cam=cam,
                                   render={"tolerance": tol, "adaptive_pixels": False}))
    a = alpha_of(res)
    assert (chord > 0).sum() > 1000
    assert np.sqrt(np.mean((a - want) ** 2)) <= tol * res.rgba[..., :3].mean()
    assert np.abs(a - want).max() <= adaptive.theta(tol) / 2
    assert np.abs(res.rgba[..., 0].ravel() - want).max() <= adaptive.theta(tol) / 2
    assert res.stats["rays"] < 0.5 * full.stats["rays"]
    # off below MIN_TOLERANCE: every pixel of the busy tiles traced
    fine = render_scene(make_scene([ellipsoid((2, 1.5, 1), M, sigma)], cam=cam,
                                   render={"tolerance": 0.01}))
    assert fine.stats["rays"] == full.stats["rays"]


def test_lit_textured_cloud_stays_within_the_tolerance_of_tracing_every_pixel():
    """The textured, sun-lit demo cumulus at 160 x 90 and tolerance 0.05: the adaptive image
    against every pixel traced, relative RMSE (the tolerance's metric) well within the
    tolerance; its depth pass, where both have one, within theta / 4 relative at 99 % of the
    pixels and theta / 2 at all, and a depth at the same pixels but for under 1 % (along the
    T = 0.5 contour)."""
    import os
    base = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")
    data = sc.load(os.path.join(base, "cumulus.json"))
    data["camera"]["width"], data["camera"]["height"] = 160, 90
    out = {}
    for ad in (True, False):
        data["render"].update(tolerance=0.05, adaptive_pixels=ad)
        out[ad] = render_scene(sc.validate(data, base_dir=base), base_dir=base)
    a, f = out[True], out[False]
    mean = f.rgba[..., :3].astype(np.float64).mean()
    err = np.sqrt(np.mean((a.rgba.astype(np.float64) - f.rgba) ** 2)) / mean
    assert err <= 0.25 * 0.05
    assert a.stats["rays"] < 0.75 * f.stats["rays"]
    both = (a.depth < 1e9) & (f.depth < 1e9)
    assert both.sum() > 1000
    rel = np.abs(a.depth[both] - f.depth[both]) / f.depth[both]
    # a depth is interpolated between neighbours within theta / 2 of each other (relative)
    assert np.percentile(rel, 99) <= adaptive.theta(0.05) / 4
    assert rel.max() <= adaptive.theta(0.05) / 2
    assert ((a.depth < 1e9) != (f.depth < 1e9)).mean() < 0.01


def test_an_adaptive_image_does_not_depend_on_threads_or_processes():
    """The lattice and the decisions are per leaf tile: how tiles are batched (threads,
    worker processes) cannot change them.  Truth: the one-thread image."""
    obj = ellipsoid((1.0, 0.8, 0.6), trs((0.5, 0, 0.3)), 4.0, edge=0.2)
    obj["perturbations"] = [{"center": [0.3, 0, 0.3], "radii": [0.3, 0.3, 0.3], "amplitude": -1.5}]
    sun = {"type": "sun", "direction": [0.3, 0.2, -1.0], "irradiance": 3.0}
    cam = dict(CAMERAS["perspective-outside"], width=80, height=60,
               matrix_world=look_at((0.5, -5, 1.5), (0.3, 0, 0.3)))
    imgs = []
    for threads, par in ((1, "threads"), (2, "threads"), (2, "processes")):
        scene = make_scene([obj], cam=cam,
                           lights=[sun, {"type": "ambient", "color": [0.2, 0.2, 0.3]}],
                           background=[0.3, 0.4, 0.5],
                           render={"tolerance": 0.1, "threads": threads, "parallel": par})
        imgs.append(render_scene(scene))
    assert imgs[0].stats["rays"] < 0.75 * 80 * 60
    for r in imgs[1:]:
        assert np.abs(r.rgba - imgs[0].rgba).max() <= 1e-6
        assert np.array_equal(r.depth < 1e9, imgs[0].depth < 1e9)
    assert math.isfinite(float(imgs[0].rgba.sum()))


def test_an_occluders_edges_are_traced_however_thin():
    """Geometry rendered elsewhere ends each ray at its depth (render_scene's occluder_depth,
    known for every pixel before any ray): a one-pixel bar along an odd column (between lattice
    pixels) in front of the ellipsoid and a wall cutting it from behind.  Truth: the analytic
    chord cut at the occluder (alpha = 1 - exp(-sigma max(min(s1, s_occ) - s0, 0))); the bar's
    pixels and the wall's first column exact (both odd columns, between lattice pixels), every
    pixel within theta / 2, fewer rays than every pixel."""
    from reference import pixel_rays
    sigma, tol = 1.7, 0.1
    W, H = 96, 72
    cam = dict(CAMERAS["perspective-outside"], width=W, height=H)
    scene = make_scene([ellipsoid((2, 1.5, 1), None, sigma)], cam=cam, render={"tolerance": tol})
    chord, s0 = ellipsoid_chords(scene)
    _, _, dpl = pixel_rays(scene["camera"])
    occ = np.full((H, W), np.inf)
    occ[:, 41] = 7.3                  # a bar inside the ellipsoid's front (depths 6.7 .. 9.6)
    occ[:, 55:] = 8.0                 # a wall through its middle on the right
    s_occ = occ.ravel() / dpl
    inside = chord > 0
    want = np.zeros_like(chord)
    want[inside] = -np.expm1(-sigma * np.clip(np.minimum(s0 + chord, s_occ)[inside] - s0[inside],
                                              0.0, None))
    res = render_scene(scene, occluder_depth=occ)
    full = render_scene(make_scene([ellipsoid((2, 1.5, 1), None, sigma)], cam=cam,
                                   render={"tolerance": tol, "adaptive_pixels": False}),
                        occluder_depth=occ)
    a = alpha_of(res).reshape(H, W)
    w = want.reshape(H, W)
    cut = (np.abs(w - -np.expm1(-sigma * chord).reshape(H, W)) > 0.05)
    assert cut[:, 41].sum() > 10 and cut[:, 55:].sum() > 100   # the occluders cut the medium
    assert np.abs(alpha_of(full) - want).max() <= 1e-3
    for col in (41, 55):                # odd columns: between lattice pixels, yet traced
        assert np.abs(a[:, col] - w[:, col]).max() <= 1e-3
    assert np.abs(a - w).max() <= adaptive.theta(tol) / 2
    assert res.stats["rays"] < 0.6 * full.stats["rays"]


@pytest.mark.parametrize("size", [(7, 3), (3, 7), (96, 72)])
def test_a_feature_smaller_than_the_lattice_is_traced(size):
    """A cloud a few pixels across (the whole cloud of a 7 x 3 thumbnail; a small second cloud
    beside a large one) could lie wholly between lattice pixels and vanish; the tiles its box
    covers trace every pixel (adaptive.small_feature_tiles).  Truth: the analytic chords of the
    homogeneous ellipsoids (ambient light, hard edges: alpha = 1 - exp(-sigma chord)), every
    pixel within 1e-3 at tolerance 0.1 (it erred 0.99 on the thumbnail without)."""
    W, H = size
    sigma = 3.0
    cam = dict(CAMERAS["perspective-outside"], width=W, height=H)
    small = ellipsoid((0.12, 0.12, 0.12), trs((2.4, 0.0, 1.3)), sigma)
    objs = [ellipsoid((2, 1.5, 1), None, sigma)] + ([small] if W > 10 else [])
    scene = make_scene(objs, cam=cam, render={"tolerance": 0.1})
    res = render_scene(scene)
    want = -np.expm1(-sigma * sum(ellipsoid_chords(scene, k)[0] for k in range(len(objs))))
    a = alpha_of(res)
    if W > 10:
        ch, _ = ellipsoid_chords(scene, 1)
        assert 3 <= (ch > 0).sum() <= 40                 # the small cloud: a few pixels
        assert np.abs(a - want)[ch > 0].max() <= 1e-3
        assert res.stats["rays"] < 0.75 * W * H          # the large one still interpolated
    else:
        assert (want > 0.5).sum() >= 3
        assert np.abs(a - want).max() <= 1e-3


def test_auto_leaf_tiles_are_wide_where_adaptive_pixels_trace():
    """render.leaf_tile "auto" (the default): 32-pixel leaf tiles where adaptive pixels trace a
    lattice first (tolerance 0.02 and looser, one sample a pixel), 16 where every pixel is
    traced.  Truth: the same scene with those sizes set, bit for bit, and the analytic chords
    of the homogeneous ellipsoid within the tolerance either way."""
    sigma = 1.7
    cam = dict(CAMERAS["perspective-outside"], width=96, height=72)
    M = trs((0.2, -0.1, 0.3), (1, 2, 0.5), 0.7, (1.3, 0.8, 1.1))

    def render(**r):
        return render_scene(make_scene([ellipsoid((2, 1.5, 1), M, sigma)], cam=cam, render=r))
    for r, wide in ((dict(tolerance=0.05), True), (dict(tolerance=0.01), False),
                    (dict(tolerance=0.05, samples_per_pixel=4), False),
                    (dict(tolerance=0.05, adaptive_pixels=False), False)):
        auto = render(**r)
        fixed = render(**r, leaf_tile=32 if wide else 16)
        other = render(**r, leaf_tile=16 if wide else 32)
        assert np.array_equal(auto.rgba, fixed.rgba), r
        assert auto.stats["leaves"] == fixed.stats["leaves"] != other.stats["leaves"], r
    chord, _ = ellipsoid_chords(make_scene([ellipsoid((2, 1.5, 1), M, sigma)], cam=cam))
    want = -np.expm1(-sigma * chord)
    res = render(tolerance=0.05)
    assert np.sqrt(np.mean((alpha_of(res) - want) ** 2)) <= 0.05 * res.rgba[..., :3].mean()
