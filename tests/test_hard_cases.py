"""Hard-case stability suite (issue 5).

Every test renders a small scene with `fclouds.render_scene` and checks, against a truth that
shares no code with the renderer (tests/hardcase_truth.py, written from docs/scene-format.md):

* sanity -- no NaN/Inf in rgba, depth or transmittance; 0 <= T <= 1; alpha in [0, 1]; alpha = 1 - T;
* agreement -- with an analytic value (ellipsoid chords, alpha = 1 - exp(-sigma chord)) or a brute
  force (F sampled very finely along each ray and its sign changes bisected; midpoint march with
  thousands of steps) within the tolerance stated in the test's docstring;
* convergence where the quality setting matters -- rendering at render.tolerance 1e-2, 1e-3, 1e-4
  the error does not increase (up to float32 rounding of the output, 2e-6) and the finest is
  within its bound.

The scenes are albedo-1 media under ambient light 1 on a black background, so RGB = alpha; the
"relative RMSE" is the metric docs/scene-format.md gives for render.tolerance: RMSE of linear RGBA
over all pixels and channels, divided by the mean of the reference RGBA.
"""

import functools
import math

import numpy as np
import pytest

from fclouds import render_scene
from fclouds import scene as sc

import hardcase_truth as ht
from hardcase_truth import (alpha_of, assert_sane, chord_by_roots, ellipsoid, ellipsoid_chord,
                            ellipsoid_interval, make_scene, ortho, persp, pixel_rays, rel_rmse,
                            rgba_from_alpha)
from reference import trs

TOLS = (1e-2, 1e-3, 1e-4)
F32_SLACK = 2e-6          # float32 rounding of the output: "non-increasing" up to this

def tol_params():
    """TOLS as pytest params."""
    return [pytest.param(t, id=f"tol={t:g}") for t in TOLS]


_CACHE = {}


def render(scene, base_dir=None):
    key = (sc.dumps(scene), str(base_dir))
    if key not in _CACHE:
        res = render_scene(scene, base_dir=base_dir)
        assert_sane(res)
        _CACHE[key] = res
    return _CACHE[key]


@pytest.fixture(scope="module")
def gdir(tmp_path_factory):
    """Directory of the grid textures: ones.npy (4^3 of 1), zeros.npy, checker.npy (0/1)."""
    d = tmp_path_factory.mktemp("grids")
    np.save(d / "ones.npy", np.ones((4, 4, 4)))
    np.save(d / "zeros.npy", np.zeros((4, 4, 4)))
    i, j, k = np.indices((4, 4, 4))
    np.save(d / "checker.npy", ((i + j + k) % 2).astype(float))
    return d


ONES = {"type": "grid", "file": "ones.npy", "size": [1.0, 1.0, 1.0]}   # = no texture, but marched


def at_tol(scene, tol, base_dir=None, **render_kw):
    s = dict(scene)
    s["render"] = dict(scene["render"], tolerance=tol, **render_kw)
    return render(sc.validate(s, base_dir=base_dir), base_dir)


def check_level(scene, truth_alpha, tol, base_dir=None, max_bound=1e-3, mode=None):
    """The convergence check at one tolerance level.  Asserts: relative RMSE (the documented
    metric) <= tol; not larger than at the next coarser level of TOLS (+ F32_SLACK); and, when
    max_bound is given and tol <= 1e-3 (the default and finer), max |alpha error| <= max_bound."""
    truth_alpha = np.asarray(truth_alpha, float)
    ref = rgba_from_alpha(truth_alpha)
    res = at_tol(scene, tol, base_dir)
    if mode is not None:
        assert res.stats["mode"] == mode
    e = rel_rmse(res, ref)
    assert e <= tol, f"relative RMSE {e:.3g} > tolerance {tol:g}"
    i = TOLS.index(tol)
    if i > 0:
        e_prev = rel_rmse(at_tol(scene, TOLS[i - 1], base_dir), ref)
        assert e <= e_prev + F32_SLACK, f"error grew from {e_prev:.3g} (tol {TOLS[i - 1]:g}) to {e:.3g}"
    if max_bound is not None and tol <= 1e-3:
        m = float(np.abs(alpha_of(res) - truth_alpha).max())
        assert m <= max_bound, f"max |alpha error| {m:.3g} > {max_bound:g}"
    return res


# =============================================================================================
# grazing rays at silhouettes
# =============================================================================================
@pytest.mark.parametrize("tol", tol_params())
@pytest.mark.parametrize("sigma", [1e2, 1e4])
def test_grazing_limb_orthographic_exact(sigma, tol):
    """Truth: analytic chord 2 sqrt(1 - x^2) of the unit sphere for the parallel rays of an
    orthographic view 0.02 high zoomed on the limb x = 1 (chords 0 .. 0.18, a third of the pixels
    miss); alpha = 1 - exp(-sigma chord).  Bound (check_level): relative RMSE <= tolerance, not
    above the coarser level's, max |alpha error| <= 1e-3 at tolerance <= 1e-3."""
    cam = ortho((1.0 - 0.004, -5, 0), (1.0 - 0.004, 0, 0), 0.02, w=24, h=16, near=0.01)
    scene = make_scene([ellipsoid((1, 1, 1), None, sigma)], cam)
    chord, _, _ = ellipsoid_chord(cam, np.eye(4), (1, 1, 1))
    assert (chord == 0).any() and (chord > 0).any()
    check_level(scene, -np.expm1(-sigma * chord), tol, mode="exact")


def test_grazing_limb_perspective_narrow_fov():
    """Truth: analytic chords; a 0.3 degree perspective view from 5 units aimed at the tangent
    point of a dense (sigma 500) rotated ellipsoid's silhouette.  Bound: max |alpha error| <= 1e-3."""
    M = trs((0.1, 0.2, -0.1), (1, 1, 0), 0.4, (1.0, 1.2, 0.8))
    eye = np.array([0.0, -5.0, 0.0])
    # find the silhouette along +x in the horizontal plane through the eye: bisect the impact angle
    lo, hi = 0.0, 0.5
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        d = np.array([[math.sin(mid), math.cos(mid), 0.0]])
        s0, _ = ellipsoid_interval(eye[None], d, M, (1, 1, 1))
        lo, hi = (mid, hi) if np.isfinite(s0[0]) else (lo, mid)
    target = eye + 5.0 * np.array([math.sin(lo), math.cos(lo), 0.0])
    cam = persp(eye, target, fov=0.3, w=24, h=16)
    sigma = 500.0
    scene = make_scene([ellipsoid((1, 1, 1), M, sigma)], cam)
    chord, _, _ = ellipsoid_chord(cam, M, (1, 1, 1))
    assert (chord == 0).any() and (chord > 0).any()
    res = render(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-sigma * chord))).max() <= 1e-3


@pytest.mark.parametrize("tol", tol_params())
def test_grazing_limb_marched(gdir, tol):
    """Truth: analytic chords of the dense (sigma 1e3) unit sphere at the limb, as in the exact
    case, but the material has an all-ones grid texture (same density) so the marched Z-scan with
    its located hard-edge crossings runs.  Bound (check_level): relative RMSE <= tolerance,
    non-increasing, max |alpha error| <= 1e-3 at tolerance <= 1e-3."""
    cam = ortho((1.0 - 0.004, -5, 0), (1.0 - 0.004, 0, 0), 0.02, w=24, h=16, near=0.01)
    sigma = 1e3
    scene = make_scene([ellipsoid((1, 1, 1), None, sigma, texture=ONES)], cam, base_dir=gdir)
    chord, _, _ = ellipsoid_chord(cam, np.eye(4), (1, 1, 1))
    check_level(scene, -np.expm1(-sigma * chord), tol, gdir, mode="marched")


# =============================================================================================
# shells and perturbations thinner than a pixel and a step
# =============================================================================================
def thin_shell(amp=1e6, rd=0.999):
    """Unit sphere with a dent of amplitude amp and radius rd centred at the origin: inside the
    dent F = rho^2 - 1 + amp (1 - rho^2/rd^2)^3 > 0 down to the root rho0, so what is left is a
    skin rho0 <= rho <= 1 (about 1.6e-3 thick for the defaults)."""
    lo, hi = 0.0, rd
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        g = mid * mid - 1 + amp * (1 - mid * mid / (rd * rd)) ** 3
        lo, hi = (mid, hi) if g > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def shell_chord(o, d, rho0):
    """Chord of rays through the spherical skin rho0 <= |x| <= 1 (analytic: two concentric
    sphere chords)."""
    s0, s1 = ellipsoid_interval(o, d, np.eye(4), (1, 1, 1))
    t0, t1 = ellipsoid_interval(o, d, np.eye(4), (rho0,) * 3)
    outer = np.where(np.isfinite(s0), s1 - s0, 0.0)
    inner = np.where(np.isfinite(t0), t1 - t0, 0.0)
    return outer - inner


def _shell_object(sigma, **mat):
    obj = ellipsoid((1, 1, 1), None, sigma, **mat)
    obj["perturbations"] = [{"center": [0, 0, 0], "radii": [0.999] * 3, "amplitude": 1e6}]
    return obj


SHELL_CAM = ortho((0.013, -5, 0.021), (0.013, 0, 0.021), 2.2, w=32, h=32, near=0.01)


@pytest.mark.parametrize("tol", tol_params())
def test_thin_shell_exact(tol):
    """A skin 1.6e-3 thick (a unit sphere hollowed by a dent of amplitude 1e6, radius 0.999) --
    thinner than a pixel (0.069) and than the step (extent/32 = 0.0625).  Truth: analytic chord
    through the shell rho0 <= |x| <= 1, rho0 the root of rho^2 - 1 + 1e6 (1 - rho^2/0.999^2)^3
    (bisection).  sigma 200: alpha ~0.5 at the centre.  Bound (check_level): relative RMSE <=
    tolerance, non-increasing, max |alpha error| <= 1e-3 at tolerance <= 1e-3."""
    rho0 = thin_shell()
    assert 1.2e-3 < 1 - rho0 < 2.5e-3
    sigma = 200.0
    scene = make_scene([_shell_object(sigma)], SHELL_CAM)
    o, d, _ = pixel_rays(SHELL_CAM)
    truth = -np.expm1(-sigma * shell_chord(o, d, rho0))
    assert truth.max() > 0.4
    check_level(scene, truth, tol, mode="exact")


@pytest.mark.parametrize("tol", tol_params())
def test_thin_shell_marched(gdir, tol):
    """The thin shell of test_thin_shell_exact with an all-ones grid texture (same density; marched
    Z-scan).  Truth: the same analytic shell chords.  Bound (check_level) as there."""
    rho0 = thin_shell()
    sigma = 200.0
    scene = make_scene([_shell_object(sigma, texture=ONES)], SHELL_CAM, base_dir=gdir)
    o, d, _ = pixel_rays(SHELL_CAM)
    check_level(scene, -np.expm1(-sigma * shell_chord(o, d, rho0)), tol, gdir, mode="marched")


def _soft_shell():
    """A unit sphere hollowed by a dent (radius 0.9, amplitude 40) with a soft edge w = 0.2 as
    wide as the skin left: the density rises from zero right where a ray's march begins and
    ends (the hull of F <= 0 along it)."""
    obj = ellipsoid((1, 1, 1), None, 2.0, edge=0.2)
    obj["perturbations"] = [{"center": [0, 0, 0], "radii": [0.9] * 3, "amplitude": 40.0}]
    return obj


SOFT_SHELL_CAM = persp((0.2, -4, 0.3), (0, 0, 0), fov=32, w=32, h=24)


def march_truth(obj, cam, centre, radius, n, texture=None):
    """Alpha of every pixel by the brute-force midpoint march (hardcase_truth.march) of n steps
    over the pixel ray's chord of the sphere (centre, radius) enclosing the object."""
    scene = make_scene([obj], cam)
    o, d, _ = pixel_rays(cam)
    s0, s1 = ellipsoid_interval(o, d, trs(centre, scale=(radius,) * 3), (1, 1, 1))
    m = np.isfinite(s0)
    truth = np.zeros(len(o))
    truth[m] = ht.march(scene["objects"][0], o[m], d[m], s0[m], s1[m], n, texture=texture)
    return truth


@functools.lru_cache(maxsize=None)
def soft_shell_truth():
    truth = march_truth(_soft_shell(), SOFT_SHELL_CAM, (0, 0, 0), 1.0, 10000)
    assert truth.max() > 0.5 and (truth > 0.01).mean() > 0.3
    return truth


@pytest.mark.parametrize("tol", tol_params())
def test_soft_shell_rising_at_the_hull(tol):
    """The soft-edged shell of _soft_shell (sigma 2), ambient light, perspective.  Its soft band
    starts where each ray's march does, the first step a random fraction of a step: a midpoint
    sample there sees the band's far side and counted the whole step at that density (the
    relative RMSE was 1.3 %, 0.21 % and 0.020 % at tolerances 1e-2, 1e-3, 1e-4).  Truth:
    brute-force midpoint march of 10000 steps per ray over the unit sphere's chord (5000 and
    20000 steps agree to 8e-7).  Bound (check_level): relative RMSE <= tolerance,
    non-increasing, max |alpha error| <= 1e-3 at tolerance <= 1e-3."""
    scene = make_scene([_soft_shell()], SOFT_SHELL_CAM)
    check_level(scene, soft_shell_truth(), tol, mode="marched")


def _needle(sigma, **mat):
    obj = ellipsoid((1, 1, 1), None, sigma, **mat)
    # F < 0 in a sliver about 2e-3 wide along z in (1, 1.5): thinner than a pixel (8e-3)
    obj["perturbations"] = [{"center": [0, 0, 1.2], "radii": [0.004, 0.004, 0.5],
                             "amplitude": -1e4}]
    return obj


NEEDLE_CAM = ortho((0.0011, -5, 1.3), (0.0011, 0, 1.3), 0.128, w=16, h=16, near=0.01)


@functools.lru_cache(maxsize=None)
def needle_chord():
    obj = make_scene([_needle(1.0)], NEEDLE_CAM)["objects"][0]
    o, d, _ = pixel_rays(NEEDLE_CAM)
    return chord_by_roots(obj, o, d, 4.5, 5.5, n=20000)


@pytest.mark.parametrize("tol", tol_params())
def test_needle_bulge_exact(tol):
    """A needle bulge (amplitude -1e4, radii 0.004 x 0.004 x 0.5) sticking out of a unit sphere,
    about 5e-3 wide, seen in an orthographic view with 8e-3 pixels.  Truth: chord of F <= 0 along
    every pixel ray by 20000-point sampling of F over s in [4.5, 5.5] and bisection of every sign
    change (checked against 40000 points over [4.9, 5.1]: identical to 1e-15); sigma 300.  Bound
    (check_level): relative RMSE <= tolerance, non-increasing, max |alpha error| <= 1e-3 at
    tolerance <= 1e-3."""
    sigma = 300.0
    scene = make_scene([_needle(sigma)], NEEDLE_CAM)
    chord = needle_chord()
    truth = -np.expm1(-sigma * chord)
    assert truth.max() > 0.3 and (chord == 0).sum() > 100
    check_level(scene, truth, tol, mode="exact")


@pytest.mark.parametrize("tol", tol_params())
def test_needle_bulge_marched(gdir, tol):
    """The needle of test_needle_bulge_exact with an all-ones grid texture (marched Z-scan).  Same
    truth and bound."""
    sigma = 300.0
    scene = make_scene([_needle(sigma, texture=ONES)], NEEDLE_CAM, base_dir=gdir)
    chord = needle_chord()
    check_level(scene, -np.expm1(-sigma * chord), tol, gdir, mode="marched")


_DISC = {"center": [0.5, 0.0, 0.5], "radii": [1e-4, 0.5, 0.5], "amplitude": 40.0}
DISC_CAM = persp((0, -8, 1), (0, 0, 0), fov=40, w=40, h=30)


@pytest.mark.parametrize("tol", [0.05, 0.01])
def test_a_bulge_too_thin_to_matter_does_not_set_the_steps(tol):
    """A dent 2e-4 thin and 1 across (radii 1e-4 x 0.5 x 0.5, amplitude 40) in a soft-edged
    ellipsoid (2 x 1.5 x 1, sigma 2, edge 0.1) holds an optical depth of 4e-4 across it: the
    camera steps follow the bulges' size (renderer.object_step), but not one this thin (it
    took 6.6 M / 14.7 M samples at tolerance 0.05 / 0.01 against 3.2 k / 7.9 k without it;
    now 5.2 k / 7.9 k, the dent's own refinement where rays cross it).  Truth: brute force
    (hardcase_truth.march, 4000 steps over the chord) of the ellipsoid without the dent, which
    moves the image by about its optical depth (5e-5 of the mean at tolerance 1e-3 and steps
    of 0.002).  The render: within the tolerance of it (0.03x, 0.02x), with at most 2x the
    samples of the ellipsoid alone."""
    plain = ellipsoid((2.0, 1.5, 1.0), None, 2.0, edge=0.1)
    dented = dict(plain, perturbations=[dict(_DISC)])
    o, d, _ = pixel_rays(DISC_CAM)
    s0, s1 = ellipsoid_interval(o, d, np.eye(4), (2.0, 1.5, 1.0))
    m = np.isfinite(s0)
    truth = np.zeros(len(o))
    truth[m] = ht.march(make_scene([plain], DISC_CAM)["objects"][0], o[m], d[m], s0[m], s1[m],
                        4000)
    assert truth.max() > 0.5
    alone = render(make_scene([plain], DISC_CAM, render={"tolerance": tol}))
    res = render(make_scene([dented], DISC_CAM, render={"tolerance": tol}))
    assert res.stats["samples"] <= 2.0 * alone.stats["samples"], (res.stats["samples"], alone.stats["samples"])
    assert rel_rmse(res, rgba_from_alpha(truth)) <= tol


# =============================================================================================
# near plane, behind the camera, camera inside, camera on F = 0
# =============================================================================================
@pytest.mark.parametrize("kind", ["perspective", "orthographic"])
def test_near_and_far_planes_cut_the_object(kind):
    """The sphere spans depths 2..4; near = 2.6 and far = 3.7 cut it on both sides.  Truth:
    analytic chord clipped to the distance range [near, far] / (depth per unit length) of each
    ray.  Bound: max |alpha error| <= 1e-3."""
    if kind == "perspective":
        cam = persp((0.1, -3, 0.05), (0, 0, 0), fov=50, w=32, h=24, near=2.6, far=3.7)
    else:
        cam = ortho((0.1, -3, 0.05), (0, 0, 0), 2.6, w=32, h=24, near=2.6, far=3.7)
    M = trs((0, 0, 0), (1, 0, 1), 0.3, (1.0, 1.0, 0.9))
    scene = make_scene([ellipsoid((1, 1, 1), M, 1.5)], cam)
    chord, s0, s1 = ellipsoid_chord(cam, M, (1, 1, 1))
    full = np.where(np.isfinite(s0), s1 - s0, 0)
    assert np.any(chord < full - 0.3)                 # the planes really cut
    res = render(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-1.5 * chord))).max() <= 1e-3


@pytest.mark.parametrize("kind", ["perspective", "orthographic"])
def test_object_behind_the_camera_is_invisible(kind):
    """A dense sphere entirely behind the eye plane (camera looks away from it).  Truth: nothing
    is visible -- alpha exactly 0, RGB exactly the background, depth exactly 1e10."""
    if kind == "perspective":
        cam = persp((0, -3, 0), (0, -10, 0), fov=150, w=24, h=16)
    else:
        cam = ortho((0, -3, 0), (0, -10, 0), 10.0, w=24, h=16, near=0.0)
    scene = make_scene([ellipsoid((1, 1.5, 1), None, 50.0)], cam, background=[0.2, 0.3, 0.4])
    res = render(scene)
    assert np.all(res.rgba[..., 3] == 0)
    assert np.allclose(res.rgba[..., :3], [0.2, 0.3, 0.4], atol=1e-7, rtol=0)
    assert np.all(res.depth == np.float32(1e10))


@pytest.mark.parametrize("kind", ["perspective", "orthographic"])
@pytest.mark.parametrize("mode", ["exact", "soft-nojitter", "soft"])
def test_camera_inside_the_object(kind, mode):
    """The eye (or the whole orthographic image plane) is inside a rotated ellipsoid (near 1e-3,
    0 for orthographic).  Truth: analytic chord from the near distance to the exit (exact); for
    the soft edge (edge 0.3) a brute-force midpoint march with 6000 steps over the same range.
    Bound: max |alpha error| <= 1e-3 (exact); relative RMSE <= 1e-3, the default tolerance (soft,
    with jitter off and with the default jitter on)."""
    M = trs((0.1, 0.0, 0.05), (0, 1, 1), 0.5, (2.0, 1.5, 1.2))
    if kind == "perspective":
        cam = persp((0.3, -0.2, 0.1), (1, 2, 0.5), fov=90, w=32, h=24, near=1e-3)
    else:
        cam = ortho((0.3, -0.2, 0.1), (1, 2, 0.5), 0.6, w=32, h=24, near=0.0)
    sigma = 1.2
    obj = ellipsoid((1, 1, 1), M, sigma, **({} if mode == "exact" else {"edge": 0.3}))
    scene = make_scene([obj], cam, render={"jitter": mode != "soft-nojitter"})
    o, d, _ = pixel_rays(cam)
    lo, hi = ht.clip_range(cam)
    chord, s0, s1 = ellipsoid_chord(cam, M, (1, 1, 1))
    assert np.all(s0 < 0) and np.all(s1 > 0)          # the eye / image plane is inside
    res = render(scene)
    if mode == "exact":
        assert np.abs(alpha_of(res) - (-np.expm1(-sigma * chord))).max() <= 1e-3
    else:
        a_ref = ht.march(scene["objects"][0], o, d, lo, np.minimum(s1, hi), 6000)
        e = rel_rmse(res, rgba_from_alpha(a_ref))
        assert e <= 1e-3, e


@pytest.mark.parametrize("look", ["tangent", "inward"])
def test_camera_exactly_on_F_zero(look):
    """The eye sits exactly on F = 0 (the -y pole (0, -1.5, 0) of an ellipsoid with radii
    2, 1.5, 1), looking along the tangent plane (half the rays enter, half leave at once) or
    obliquely inwards; near 1e-4.  Truth: analytic chord clipped to the near distance.
    Bound: max |alpha error| <= 1e-3."""
    at = (1.0, -1.5, 0.0) if look == "tangent" else (0.5, 0, 0.2)
    cam = persp((0, -1.5, 0), at, fov=90, w=32, h=24, near=1e-4)
    scene = make_scene([ellipsoid((2, 1.5, 1), None, 1.4)], cam)
    chord, _, _ = ellipsoid_chord(cam, np.eye(4), (2, 1.5, 1))
    assert (chord > 0.5).sum() > 50
    if look == "tangent":
        assert (chord == 0).sum() > 50
    res = render(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-1.4 * chord))).max() <= 1e-3


# =============================================================================================
# cameras: orthographic, very wide and very narrow fields of view
# =============================================================================================
def test_orthographic_with_shift_and_roll():
    """An orthographic camera with lens shift (0.2, -0.1) and a rolled up vector, viewing two
    rotated ellipsoids.  Truth: analytic chords of the parallel rays through pixel centres
    (doc's formula including shift).  Bound: max |alpha error| <= 1e-3."""
    cam = ortho((3, -8, 2), (0.5, 0, 0), 5.0, w=40, h=30, near=0.01, up=(0.3, 0, 1),
                shift=[0.2, -0.1])
    M1 = trs((0.3, 0, 0.2), (1, 2, 0.5), 0.7, (1.3, 0.8, 1.1))
    M2 = trs((2.2, 0.5, -0.6), (0, 0, 1), 1.0, (0.5, 0.3, 0.4))
    scene = make_scene([ellipsoid((1, 1, 1), M1, 1.1), ellipsoid((1, 1, 1), M2, 3.0)], cam)
    c1, _, _ = ellipsoid_chord(cam, M1, (1, 1, 1))
    c2, _, _ = ellipsoid_chord(cam, M2, (1, 1, 1))
    assert (c1 > 0).sum() > 50 and (c2 > 0).sum() > 10
    res = render(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-(1.1 * c1 + 3.0 * c2)))).max() <= 1e-3


@pytest.mark.parametrize("fov", [170.0, 0.5])
def test_extreme_field_of_view(fov):
    """fov_y 170 degrees (fov_x ~173 degrees, corner rays at ~88 degrees to the axis) and 0.5
    degrees.  170: the eye 1.6 from a unit sphere plus a small ellipsoid far off to the side at the
    image's edge; 0.5: a unit sphere 200 away (its limb is just inside the frame).  Truth:
    analytic chords per pixel ray.  Bound: max |alpha error| <= 1e-3."""
    if fov > 90:
        cam = persp((0, -1.6, 0), (0, 0, 0), fov=fov, w=48, h=32, near=1e-3)
        Ms = [np.eye(4), trs((4.0, -1.45, 0.3), (0, 0, 1), 0.3, (0.5, 0.3, 0.4))]
    else:
        cam = persp((0.05, -200, 0.03), (0, 0, 0), fov=fov, w=48, h=32, near=1.0)
        Ms = [np.eye(4)]
    sig = [1.3, 2.0]
    scene = make_scene([ellipsoid((1, 1, 1), M, s) for M, s in zip(Ms, sig)], cam)
    tau = 0
    for M, s in zip(Ms, sig):
        c, _, _ = ellipsoid_chord(cam, M, (1, 1, 1))
        assert (c > 0).sum() >= 4
        tau = tau + s * c
    truth = -np.expm1(-tau)
    assert (truth == 0).sum() >= 4
    res = render(scene)
    assert np.abs(alpha_of(res) - truth).max() <= 1e-3


# =============================================================================================
# precision: a scene far from the origin, scaled quadric coefficients, huge amplitudes
# =============================================================================================
FAR_OFFSET = np.array([1e5, -1e5, 1e5])


@pytest.mark.parametrize("mode", ["exact", "soft", "perturbed-soft"])
def test_scene_far_from_origin_equals_untranslated(mode):
    """Object and camera both translated by (1e5, -1e5, 1e5) (1.7e5 from the origin).  Truth: the
    untranslated render (same rays relative to the object) -- rgba and transmittance within 1e-4,
    depth within 1e-4 relative; for the exact mode also the analytic chord within 1e-3."""
    M = trs((0.2, -0.1, 0.3), (1, 2, 0.5), 0.7, (1.3, 0.8, 1.1))
    mat = {} if mode == "exact" else {"edge": 0.3}
    obj = ellipsoid((1, 1, 1), M, 2.0, **mat)
    if mode == "perturbed-soft":
        obj["perturbations"] = [{"center": [0.4, 0, 0.5], "radii": [0.5, 0.5, 0.5], "amplitude": -1.5},
                                {"center": [-0.3, -0.5, 0], "radii": [0.4, 0.4, 0.4], "amplitude": 2.0}]
    cam = persp((0.5, -8, 1.5), (0, 0, 0), fov=30, w=32, h=24)
    scene = make_scene([obj], cam)
    far_obj = dict(obj, matrix_world=ht.translate(obj["matrix_world"], FAR_OFFSET))
    far_cam = dict(cam, matrix_world=ht.translate(cam["matrix_world"], FAR_OFFSET))
    far_scene = make_scene([far_obj], far_cam)
    a, b = render(scene), render(far_scene)
    assert np.abs(a.rgba - b.rgba).max() <= 1e-4
    assert np.abs(a.transmittance - b.transmittance).max() <= 1e-4
    hit = a.depth < 1e9
    assert np.array_equal(hit, b.depth < 1e9)
    assert np.all(np.abs(a.depth[hit] - b.depth[hit]) <= 1e-4 * a.depth[hit])
    if mode == "exact":
        chord, _, _ = ellipsoid_chord(far_cam, far_obj["matrix_world"], (1, 1, 1))
        assert np.abs(alpha_of(b) - (-np.expm1(-2.0 * chord))).max() <= 1e-3


def general_ellipsoid(M, scale):
    """Coefficients of Q(x) = scale ((Minv x)^T (Minv x) - 1): the ellipsoid M(unit ball) as a
    `general` primitive, times scale (the set Q <= 0 does not depend on scale)."""
    Minv = np.linalg.inv(M)
    A = Minv[:3, :3].T @ Minv[:3, :3]
    t = Minv[:3, 3]
    b = 2 * Minv[:3, :3].T @ t
    c = t @ t - 1
    co = {"xx": A[0, 0], "yy": A[1, 1], "zz": A[2, 2], "xy": 2 * A[0, 1], "xz": 2 * A[0, 2],
          "yz": 2 * A[1, 2], "x": b[0], "y": b[1], "z": b[2], "c": c}
    return {k: float(v * scale) for k, v in co.items()}


@pytest.mark.parametrize("scale", [1e-8, 1e8])
def test_general_quadric_scaled_coefficients(scale):
    """A `general` primitive for a rotated, offset ellipsoid, its ten coefficients multiplied by
    1e-8 or 1e8: the set F <= 0 is unchanged, so for a hard-edged homogeneous medium the image is
    that of the unscaled coefficients.  Truth: the analytic chord (max |alpha error| <= 1e-3) and
    the unscaled render (rgba within 1e-4)."""
    M = trs((0.3, -0.2, 0.1), (1, 2, 0.5), 0.7, (1.6, 0.9, 1.1))
    cam = persp((0.5, -8, 1.5), (0, 0, 0), fov=35, w=32, h=24)

    def scene_for(s):
        obj = {"name": "g", "primitive": {"type": "general", "coefficients": general_ellipsoid(M, s)},
               "material": ht.volume(1.7)}
        return make_scene([obj], cam)

    ref = render(scene_for(1.0))
    got = render(scene_for(scale))
    chord, _, _ = ellipsoid_chord(cam, M, (1, 1, 1))
    truth = -np.expm1(-1.7 * chord)
    assert (chord > 0).sum() > 50
    assert np.abs(alpha_of(ref) - truth).max() <= 1e-3
    assert np.abs(alpha_of(got) - truth).max() <= 1e-3
    assert np.abs(got.rgba - ref.rgba).max() <= 1e-4


AMP_CAM = ortho((0.01, -5, 0.35), (0.01, 0, 0.35), 2.0, w=24, h=24, near=0.01)


def _amp_object(sign, **mat):
    obj = ellipsoid((1, 1, 1), None, 2.0, **mat)
    if sign == "carve":
        obj["perturbations"] = [{"center": [0.1, 0, 0.75], "radii": [0.45] * 3, "amplitude": 1e6}]
    else:
        obj["perturbations"] = [{"center": [0.2, 0, 1.05], "radii": [0.35] * 3, "amplitude": -1e6}]
    return obj


@functools.lru_cache(maxsize=None)
def amp_chord(sign):
    obj = make_scene([_amp_object(sign)], AMP_CAM)["objects"][0]
    o, d, _ = pixel_rays(AMP_CAM)
    chord = chord_by_roots(obj, o, d, 3.0, 7.0, n=20000)
    plain, _, _ = ellipsoid_chord(AMP_CAM, np.eye(4), (1, 1, 1))
    assert np.abs(chord - plain).max() > 0.3         # the perturbation really changed the image
    return chord


@pytest.mark.parametrize("tol", tol_params())
@pytest.mark.parametrize("sign", ["carve", "bulge"])
def test_perturbation_amplitude_1e6_exact(sign, tol):
    """A perturbation of amplitude +1e6 (carving a ball of radius 0.45 at (0.1, 0, 0.75) out of the
    unit sphere) or -1e6 (a bulge of radius 0.35 at (0.2, 0, 1.05)): inside its support the form
    goes to where Q + f R^3 = 0, i.e. almost to the support's surface.  Truth: chord of F <= 0 per
    pixel ray of an orthographic view by 20000-point sampling of F over s in [3, 7] and bisection
    of each sign change; sigma 2.  Bound (check_level): relative RMSE <= tolerance,
    non-increasing, max |alpha error| <= 1e-3 at tolerance <= 1e-3."""
    scene = make_scene([_amp_object(sign)], AMP_CAM)
    check_level(scene, -np.expm1(-2.0 * amp_chord(sign)), tol, mode="exact")


@pytest.mark.parametrize("tol", tol_params())
@pytest.mark.parametrize("sign", ["carve", "bulge"])
def test_perturbation_amplitude_1e6_marched(gdir, sign, tol):
    """test_perturbation_amplitude_1e6_exact with an all-ones grid texture (marched Z-scan); same
    truth and bound."""
    scene = make_scene([_amp_object(sign, texture=ONES)], AMP_CAM, base_dir=gdir)
    check_level(scene, -np.expm1(-2.0 * amp_chord(sign)), tol, gdir, mode="marched")


# =============================================================================================
# overlapping objects, extreme densities
# =============================================================================================
@pytest.mark.parametrize("mode", ["exact", "soft-nojitter", "soft"])
def test_coincident_boundaries_equal_summed_density(mode):
    """Two identical rotated ellipsoids (sigma 0.7, albedo (1, .3, .1) and sigma 1.9, albedo
    (.2, .5, 1)) whose boundaries coincide everywhere.  Truth: one object with sigma 2.6 and the
    sigma-weighted albedo: exact -- analytic alpha = 1 - exp(-2.6 chord), RGB = albedo_mix alpha
    (max error 1e-3); soft (edge 0.25) -- the single-object render (rgba within 1e-3) and a
    brute-force march with 4000 steps between the analytic entry and exit (relative RMSE of alpha
    <= 1e-3, the default tolerance), with jitter off and on."""
    M = trs((0.1, 0.2, -0.1), (1, 2, 0.5), 0.7, (2.0, 1.5, 1.0))
    mat = {} if mode == "exact" else {"edge": 0.25}
    a1, a2 = np.array([1, 0.3, 0.1]), np.array([0.2, 0.5, 1.0])
    cam = persp((0.5, -8, 1.5), (0, 0, 0), fov=40, w=32, h=24)
    rd = {"jitter": mode != "soft-nojitter"}
    pair = make_scene([ellipsoid((1, 1, 1), M, 0.7, albedo=a1.tolist(), **mat),
                       ellipsoid((1, 1, 1), M, 1.9, albedo=a2.tolist(), **mat)], cam, render=rd)
    mix = (0.7 * a1 + 1.9 * a2) / 2.6
    single = make_scene([ellipsoid((1, 1, 1), M, 2.6, albedo=mix.tolist(), **mat)], cam, render=rd)
    rp, rs = render(pair), render(single)
    if mode == "exact":
        chord, _, _ = ellipsoid_chord(cam, M, (1, 1, 1))
        alpha = -np.expm1(-2.6 * chord)
        assert np.abs(alpha_of(rp) - alpha).max() <= 1e-3
        assert np.abs(rp.rgba[..., :3].reshape(-1, 3) - alpha[:, None] * mix).max() <= 1e-3
    else:
        o, d, _ = pixel_rays(cam)
        s0, s1 = ellipsoid_interval(o, d, M, (1, 1, 1))
        m = np.isfinite(s0)
        a_ref = np.zeros(len(o))
        a_ref[m] = ht.march(single["objects"][0], o[m], d[m], s0[m], s1[m], 4000)
        e = np.sqrt(np.mean((alpha_of(rp) - a_ref) ** 2)) / a_ref.mean()
        assert e <= 1e-3, e
    assert np.abs(rp.rgba - rs.rgba).max() <= 1e-3


@pytest.mark.parametrize("sigma", [1e-6, 1e-3, 1.0, 1e2, 1e4])
@pytest.mark.parametrize("mode", ["exact", "marched"])
def test_density_range(gdir, sigma, mode):
    """sigma from 1e-6 to 1e4 on a rotated ellipsoid (exact Z-scan, and marched through an
    all-ones grid texture).  Truth: alpha = 1 - exp(-sigma chord), analytic chord.  Bounds:
    exact -- max |alpha error| <= 1e-3 and, on pixels the object covers, relative alpha error
    <= 1e-3 (float32 output); marched -- relative RMSE <= 1e-3 (default tolerance); always
    0 <= T <= 1 and nothing non-finite."""
    M = trs((0.1, 0, 0), (0, 0, 1), 0.3, (2.0, 1.5, 1.0))
    mat = {} if mode == "exact" else {"texture": ONES}
    cam = persp((0.5, -8, 1.5), (0, 0, 0), fov=40, w=32, h=24)
    scene = make_scene([ellipsoid((1, 1, 1), M, sigma, **mat)], cam, base_dir=gdir)
    chord, _, _ = ellipsoid_chord(cam, M, (1, 1, 1))
    truth = -np.expm1(-sigma * chord)
    res = render(scene, gdir)
    assert res.stats["mode"] == mode
    got = alpha_of(res)
    if mode == "exact":
        assert np.abs(got - truth).max() <= 1e-3
        inside = truth > 0
        assert np.all(np.abs(got[inside] - truth[inside]) <= 1e-3 * truth[inside] + 1e-7)
    else:
        assert rel_rmse(res, rgba_from_alpha(truth)) <= 1e-3


# =============================================================================================
# fog with start == end
# =============================================================================================
@pytest.mark.parametrize("D", [0.0, 7.6, 50.0, 1e4])
@pytest.mark.parametrize("mode", ["exact", "marched"])
def test_linear_fog_start_equals_end(gdir, D, mode):
    """Linear fog with start = end = D is a sharp step: f(d) = 1 for d < D, 0 beyond (distance d
    along the ray, docs/scene-format.md).  Cloud: an ellipsoid (sigma 1.5, albedo 1, ambient 1)
    spanning distances ~6.5 .. 9.5, background B, fog colour C, far 100.  Truth per pixel:
    RGB = (1 - T(D)) + T(D) C where T(D) = exp(-sigma chord_{d<D}) (if the ray's far distance
    exceeds D, else the plain render with the background); alpha = the objects' own
    1 - exp(-sigma chord) whatever the fog.  D = 0: the whole image is C.  Bound: exact -- max
    error of RGB and alpha 1e-3; marched (all-ones grid texture) -- relative RMSE of RGBA <= 1e-3
    (the default tolerance) and max alpha error 1e-3."""
    mat = {} if mode == "exact" else {"texture": ONES}
    M = trs((0, 0, 0), (1, 0, 1), 0.4, (1.5, 1.5, 1.0))
    B, C = np.array([0.1, 0.2, 0.3]), np.array([0.9, 0.6, 0.3])
    cam = persp((0.5, -8, 1.5), (0, 0, 0), fov=40, w=32, h=24, far=100.0)
    fog = {"type": "linear", "color": C.tolist(), "start": D, "end": D}
    scene = make_scene([ellipsoid((1, 1, 1), M, 1.5, **mat)], cam, base_dir=gdir,
                       background=B.tolist(), atmosphere={"fog": fog})
    o, d, dpl = pixel_rays(cam)
    far_dist = cam["far"] / dpl
    s0, s1 = ellipsoid_interval(o, d, M, (1, 1, 1))
    full = np.where(np.isfinite(s0), s1 - s0, 0.0)
    before = np.where(np.isfinite(s0), np.clip(np.minimum(s1, D) - s0, 0, None), 0.0)
    T_all, T_D = np.exp(-1.5 * full), np.exp(-1.5 * before)
    fogged = far_dist > D
    want = np.where(fogged[:, None], (1 - T_D)[:, None] + T_D[:, None] * C,
                    (1 - T_all)[:, None] + T_all[:, None] * B)
    if D == 7.6:
        assert np.any((before > 0.1) & (before < full - 0.1))      # the step cuts the cloud
    res = render(scene, gdir)
    assert np.abs(alpha_of(res) - (1 - T_all)).max() <= 1e-3
    if mode == "exact":
        assert np.abs(res.rgba[..., :3].reshape(-1, 3) - want).max() <= 1e-3
    else:
        e = rel_rmse(res, np.concatenate([want, (1 - T_all)[:, None]], 1))
        assert e <= 1e-3, e


# =============================================================================================
# textures with extreme values
# =============================================================================================
GRID_M = trs((0.05, 0, 0.02), (1, 2, 0.5), 0.4, (1.2, 1.0, 0.9))
GRID_CAM = ortho((0.3, -6, 0.4), (0, 0, 0), 2.8, w=28, h=28, near=0.01)
GRID_SIZE = [0.6, 0.6, 0.6]


def _grid_scene(gdir, pattern, mode_, sigma=2.5):
    tex = {"type": "grid", "file": f"{pattern}.npy", "size": GRID_SIZE}
    obj = ellipsoid((1, 1, 1), GRID_M, sigma, texture=tex, texture_mode=mode_)
    return make_scene([obj], GRID_CAM, base_dir=gdir, render={"jitter": False})


@functools.lru_cache(maxsize=None)
def grid_truth(gdir, pattern, mode_, sigma=2.5):
    o, d, _ = pixel_rays(GRID_CAM)
    s0, s1 = ellipsoid_interval(o, d, GRID_M, (1, 1, 1))
    m = np.isfinite(s0)
    if pattern == "checker":
        grid = np.load(gdir / "checker.npy")
        obj = _grid_scene(gdir, pattern, mode_, sigma)["objects"][0]
        truth = np.zeros(len(o))
        look = lambda p: ht.grid_lookup(grid, GRID_SIZE, p)
        truth[m] = ht.march(obj, o[m], d[m], s0[m], s1[m], 3000, texture=look)
        return truth
    k = 1.0 if (pattern == "ones") == (mode_ == "proportional") else 0.0
    return -np.expm1(-sigma * k * np.where(m, s1 - s0, 0.0))


def test_max_step_far_below_the_object_takes_at_most_1e5_steps_across_it(gdir):
    """render.max_step 1e-9 on a unit sphere (marched: an all-ones grid texture): the steps
    stop at 1e-5 of its smallest extent (a 12 x 7 image of steps of 1e-6 of it, the floor
    before, did not finish in 30 s).  Truth: the analytic chord, alpha within 1e-3; the
    samples at most 1.2e5 a ray (2 / 2e-5 steps across its diameter, and the soft edge's
    refinement)."""
    cam = ortho((0.1, -5, 0.05), (0.1, 0, 0.05), 2.4, w=4, h=3)
    obj = ellipsoid((1, 1, 1), None, 1.5, texture=ONES)
    res = render(make_scene([obj], cam, base_dir=gdir, render={"max_step": 1e-9}), gdir)
    chord, _, _ = ellipsoid_chord(cam, np.eye(4), (1, 1, 1))
    assert chord.max() > 1.5
    assert np.abs(alpha_of(res) - (-np.expm1(-1.5 * chord))).max() <= 1e-3
    assert res.stats["samples"] <= 1.2e5 * res.stats["rays"]


@pytest.mark.parametrize("kind", ["checker", "noise"])
@pytest.mark.parametrize("mode_", ["proportional", "inverse"])
def test_a_texture_finer_than_the_steps_is_its_mean(gdir, kind, mode_):
    """A repeating texture whose period is far below the steps (the checkerboard grid 1e-7
    across, a noise of frequency 1e8): every step spans many periods, so the rays integrate
    its mean (renderer._average_fine_texture; a noise frequency of 2.2e8 had set steps of
    1e-10 and a 12 x 7 image did not finish in 30 s).  Truth: analytic chord times sigma times
    the texture grid's mean (0.5 for the checkerboard), alpha within 1e-4."""
    from fclouds.textures import make_texture
    if kind == "checker":
        tex = {"type": "grid", "file": "checker.npy", "size": [1e-7] * 3}
        mean = float(np.load(gdir / "checker.npy").mean())
    else:
        tex = {"type": "noise", "seed": 5, "frequency": 1e8, "octaves": 3}
        mean = float(np.mean(make_texture(dict(tex, resolution=64)).grid, dtype=np.float64))
    obj = ellipsoid((1, 1, 1), GRID_M, 2.5, texture=tex, texture_mode=mode_)
    res = render(make_scene([obj], GRID_CAM, base_dir=gdir), gdir)
    k = mean if mode_ == "proportional" else 1.0 - mean
    assert 0.2 < k < 0.8
    o, d, _ = pixel_rays(GRID_CAM)
    s0, s1 = ellipsoid_interval(o, d, GRID_M, (1, 1, 1))
    truth = -np.expm1(-2.5 * k * np.where(np.isfinite(s0), s1 - s0, 0.0))
    assert truth.max() > 0.5
    assert np.abs(alpha_of(res) - truth).max() <= 1e-4


def test_grid_texture_all_zero_is_empty(gdir):
    """A grid texture of all 0 (proportional) on a dense ellipsoid.  Truth: sigma = 0 everywhere,
    so rgba is exactly 0, T exactly 1, depth exactly 1e10."""
    res = render(_grid_scene(gdir, "zeros", "proportional", sigma=1e3), gdir)
    assert np.all(res.rgba == 0) and np.all(res.transmittance == 1)
    assert np.all(res.depth == np.float32(1e10))


@pytest.mark.parametrize("tol", tol_params())
@pytest.mark.parametrize("pattern,mode_", [("ones", "proportional"), ("zeros", "inverse")])
def test_grid_texture_constant_one(gdir, pattern, mode_, tol):
    """Grid texture of all 1 (proportional) or all 0 (inverse): tau = 1 everywhere.  Truth:
    analytic chord, alpha = 1 - exp(-2.5 chord).  Bound (check_level): relative RMSE <= tolerance,
    non-increasing, max |alpha error| <= 1e-3 at tolerance <= 1e-3."""
    check_level(_grid_scene(gdir, pattern, mode_), grid_truth(gdir, pattern, mode_), tol, gdir,
                mode="marched")


@pytest.mark.parametrize("tol", tol_params())
@pytest.mark.parametrize("mode_", ["proportional", "inverse"])
def test_grid_texture_checkerboard(gdir, mode_, tol):
    """Alternating 0/1 checkerboard grid 4x4x4 over size 0.6 (repeat, trilinear between cell
    centres), proportional and inverse, sigma 2.5, jitter off.  Truth: brute-force midpoint march
    (3000 steps between the analytic entry and exit, where the integrand is continuous; converged
    to 3e-10) with an independent trilinear lookup written from the doc (agrees with the
    renderer's to 1.2e-7).  Bound (check_level): relative RMSE <= tolerance, non-increasing, max
    |alpha error| <= 1e-2 at tolerance <= 1e-3."""
    check_level(_grid_scene(gdir, "checker", mode_), grid_truth(gdir, "checker", mode_), tol,
                gdir, max_bound=1e-2, mode="marched")


# =============================================================================================
# image sizes and pixel-centre conventions
# =============================================================================================
@pytest.mark.parametrize("size", [(1, 1), (7, 3), (3, 7)])
@pytest.mark.parametrize("kind", ["perspective", "orthographic"])
@pytest.mark.parametrize("leaf", [1, 8])
def test_tiny_and_odd_image_sizes(size, kind, leaf):
    """1x1, 7x3 and 3x7 images with lens shift (0.05, -0.08), leaf tiles 1 and 8.  Pixel (i, j)'s
    ray goes through (i + 1/2 - W/2) s + sx L s, (H/2 - (j + 1/2)) s + sy L s (row 0 = top,
    L = max(W, H)).  Truth: analytic chord of a small off-centre ellipsoid along those rays (the
    image is asymmetric, so a flipped or half-pixel-shifted convention fails).  Bound: max |alpha
    error| <= 1e-3."""
    W, H = size
    if kind == "perspective":
        cam = persp((0, -6, 0), (0, 0, 0), fov=20, w=W, h=H, shift=[0.05, -0.08])
    else:
        cam = ortho((0, -6, 0), (0, 0, 0), 2.0, w=W, h=H, shift=[0.05, -0.08])
    M = trs((0.55, 0, -0.3), (0, 1, 0), 0.5, (0.8, 0.5, 0.6))
    scene = make_scene([ellipsoid((1, 1, 1), M, 3.0)], cam, render={"leaf_tile": leaf})
    chord, _, _ = ellipsoid_chord(cam, M, (1, 1, 1))
    if W * H > 1:
        assert (chord > 0).any() and (chord == 0).any()
        # asymmetric: flipping rows or columns changes the truth
        img = chord.reshape(H, W)
        assert not np.allclose(img, img[::-1]) or not np.allclose(img, img[:, ::-1])
    else:
        assert chord[0] > 0.1
    res = render(scene)
    assert res.rgba.shape == (H, W, 4)
    assert np.abs(alpha_of(res) - (-np.expm1(-3.0 * chord))).max() <= 1e-3


# =============================================================================================
# soft-edged and noise-textured clouds against brute force, convergence with the tolerance
# =============================================================================================
def _soft_cloud(noise=False):
    M = trs((0.1, 0, 0), (1, 2, 0.5), 0.4, (2.0, 1.5, 1.0))
    mat = {"edge": 0.35}
    if noise:
        mat["texture"] = {"type": "noise", "seed": 5, "frequency": 1.0, "octaves": 3,
                          "resolution": 32}
    obj = ellipsoid((1, 1, 1), M, 3.0, **mat)
    obj["perturbations"] = [{"center": [0.4, 0, 0.5], "radii": [0.6, 0.6, 0.5], "amplitude": -1.5},
                            {"center": [-0.5, 0.2, 0.3], "radii": [0.5, 0.5, 0.4], "amplitude": 1.0}]
    return obj, M


@functools.lru_cache(maxsize=None)
def soft_truth(noise):
    obj, M = _soft_cloud(noise)
    tex = None
    if noise:
        from fclouds.textures import make_texture
        tex = make_texture(make_scene([obj], SOFT_CAM)["objects"][0]["material"]["texture"]).sample
    truth = march_truth(obj, SOFT_CAM, (0.1, 0, 0), 3.0, 5000, texture=tex)
    assert truth.max() > 0.5
    return truth


SOFT_CAM = persp((0.5, -8, 1.5), (0, 0, 0), fov=40, w=32, h=24)


@pytest.mark.parametrize("tol", tol_params())
@pytest.mark.parametrize("jitter", [False, True],
                         ids=["nojitter", "jitter"])
@pytest.mark.parametrize("noise", [False, True], ids=["soft-edge", "noise"])
def test_soft_and_noise_clouds_converge_to_brute_force(noise, jitter, tol):
    """A perturbed cloud with a soft edge (w = 0.35, sigma 3), without and with a noise texture
    (seed 5, 3 octaves, resolution 32), jitter off and on (the default).  Truth: brute-force
    midpoint march with 5000 steps per ray over the ray's span of a sphere of radius 3 around the
    object's centre (enclosing the bulged form; 2500 vs 10000 steps agree to 3e-9); the noise is
    looked up with the renderer's own baked grid (fclouds.textures.make_texture(spec).sample --
    the only shared code).  Bound (check_level): relative RMSE <= tolerance, non-increasing, max
    |alpha error| <= 1e-2 at tolerance <= 1e-3."""
    obj, _ = _soft_cloud(noise)
    scene = make_scene([obj], SOFT_CAM, render={"jitter": jitter})
    check_level(scene, soft_truth(noise), tol, max_bound=1e-2, mode="marched")


# =============================================================================================
# a cloud of many small bulges: cells fit it loosely, empty spans of rays are skipped
# =============================================================================================
def _bulge_cloud():
    rng = np.random.default_rng(7)
    core = np.array([0.9, 0.8, 0.6])
    obj = ellipsoid(tuple(core), None, 3.0, edge=0.3)
    perts = []
    for _ in range(80):
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        c = v * rng.uniform(0.6, 1.1) * core / core.max()
        r = float(rng.uniform(0.15, 0.3))
        perts.append({"center": c.tolist(), "radii": [r, r, r], "amplitude": -3.0})
    obj["perturbations"] = perts
    return obj


BULGE_CAM = persp((0.3, -6, 1), (0, 0, 0), fov=35, w=32, h=24)


@functools.lru_cache(maxsize=None)
def bulge_truth():
    truth = march_truth(_bulge_cloud(), BULGE_CAM, (0, 0, 0), 1.7, 5000)
    assert truth.max() > 0.5 and (truth > 0.01).mean() > 0.1
    return truth


@pytest.mark.parametrize("tol", tol_params())
def test_many_small_bulges_converge_to_brute_force(tol):
    """80 small bulges (radius 0.15-0.3, amplitude -3) on a soft core (edge 0.3, sigma 3).
    Truth: brute-force midpoint march, 5000 steps per ray over a sphere of radius 1.7 enclosing
    every bulge (20000 steps agree to 3e-6).  Bound (check_level): relative RMSE <= tolerance,
    non-increasing, max |alpha error| <= 1e-2 at tolerance <= 1e-3.  Bands thinner than a step
    whose neighbouring samples both miss them: the soft factor integrated over each step from F
    at its ends (softedge.pass_mean) and the misfit of that fit driving the sub-steps met every
    level (the midpoint samples before it stayed 1.2-1.7x above 1e-3 and 1e-4)."""
    scene = make_scene([_bulge_cloud()], BULGE_CAM)
    check_level(scene, bulge_truth(), tol, max_bound=1e-2, mode="marched")


def test_skipping_empty_spans_changes_nothing_but_the_work(monkeypatch):
    """The same cloud with empty-span skipping on for every ray (renderer.SKIP_MIN_PERTURBATIONS
    = 1; by default it starts at 32 live perturbations per ray) and off: stretches of rays where
    F's float32 lower bound is positive are skipped without sampling, so they must hold no
    medium -- the error against the brute force may not grow by more than a tenth of the
    tolerance (1e-3), and spans must have been skipped."""
    from fclouds import renderer as rmod
    ref = rgba_from_alpha(bulge_truth())
    errs, skipped = [], []
    for thr in (1, 10 ** 9):
        monkeypatch.setattr(rmod, "SKIP_MIN_PERTURBATIONS", thr)
        res = render_scene(sc.validate(ht.with_render(make_scene([_bulge_cloud()], BULGE_CAM),
                                                   tolerance=1e-3)))
        errs.append(rel_rmse(res, ref))
        skipped.append(res.stats["spans_skipped"])
    assert skipped[0] > 0 and skipped[1] == 0
    assert errs[0] <= errs[1] + 1e-4
