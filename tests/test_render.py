"""The bundled renderer against independent truths: analytic chords of quadrics, brute-force
fine-step integration, and invariants a user relies on."""

import math

import numpy as np
import pytest

from fclouds import RenderCancelled, render_scene
from fclouds import scene as sc

from reference import look_at, march, pixel_rays, trs


def make_scene(objects, cam=None, **extra):
    cam = cam or {"type": "perspective", "fov_y_deg": 40.0,
                  "matrix_world": look_at((0.5, -8, 1.5), (0, 0, 0)),
                  "width": 40, "height": 30, "near": 0.01, "far": 100.0}
    data = {"format": "functional-clouds", "version": 1, "camera": cam, "objects": objects,
            "lights": [{"type": "ambient", "color": [1, 1, 1]}],
            "render": {"transmittance_epsilon": 0.0}}
    for k, v in extra.items():
        if k == "render":
            data["render"].update(v)
        else:
            data[k] = v
    return sc.validate(data)


def volume(density=1.0, **kw):
    m = {"type": "volume", "density": density, "albedo": [1, 1, 1]}
    m.update(kw)
    return m


def ellipsoid(radii, M=None, density=1.0, **kw):
    return {"name": "e", "matrix_world": (np.eye(4) if M is None else np.asarray(M)).tolist(),
            "primitive": {"type": "ellipsoid", "radii": list(radii)},
            "material": volume(density, **kw)}


def ellipsoid_chords(scene, obj_index=0):
    """Analytic world-length chord of every pixel ray through an ellipsoid object, clipped to
    the camera's [near, far] depth range."""
    cam = scene["camera"]
    obj = scene["objects"][obj_index]
    o, d, dpl = pixel_rays(cam)
    M = np.asarray(obj["matrix_world"])
    Minv = np.linalg.inv(M)
    r = np.asarray(obj["primitive"]["radii"])
    oo = (o @ Minv[:3, :3].T + Minv[:3, 3]) / r
    dd = (d @ Minv[:3, :3].T) / r
    a = (dd * dd).sum(1)
    b = 2 * (oo * dd).sum(1)
    c = (oo * oo).sum(1) - 1
    disc = b * b - 4 * a * c
    s0 = np.full(len(a), np.inf)
    s1 = np.full(len(a), -np.inf)
    m = disc > 0
    q = np.sqrt(disc[m])
    s0[m] = (-b[m] - q) / (2 * a[m])
    s1[m] = (-b[m] + q) / (2 * a[m])
    lo = cam["near"] / dpl
    hi = cam["far"] / dpl
    return np.clip(np.minimum(s1, hi) - np.maximum(s0, lo), 0, None), np.maximum(s0, lo)


def alpha_of(res):
    return res.rgba[..., 3].astype(np.float64).ravel()


CAMERAS = {
    "perspective-outside": {"type": "perspective", "fov_y_deg": 40.0,
                            "matrix_world": look_at((0.5, -8, 1.5), (0, 0, 0)),
                            "width": 40, "height": 30, "near": 0.01, "far": 100.0},
    "perspective-inside": {"type": "perspective", "fov_y_deg": 70.0,
                           "matrix_world": look_at((0.3, -0.4, 0.2), (2, 3, 0.5)),
                           "width": 40, "height": 30, "near": 0.01, "far": 100.0},
    "orthographic-outside": {"type": "orthographic", "ortho_height": 4.0,
                             "matrix_world": look_at((3, -8, 2), (0, 0, 0)),
                             "width": 40, "height": 30, "near": 0.01, "far": 100.0},
    "orthographic-inside": {"type": "orthographic", "ortho_height": 3.0,
                            "matrix_world": look_at((0.2, 0.1, 0.3), (1, 2, 3)),
                            "width": 40, "height": 30, "near": 0.0, "far": 100.0},
}


@pytest.mark.parametrize("camname", sorted(CAMERAS))
@pytest.mark.parametrize("transform", ["identity", "rotated-scaled"])
def test_homogeneous_ellipsoid_matches_analytic_chord(camname, transform):
    M = None if transform == "identity" else trs((0.2, -0.1, 0.3), (1, 2, 0.5), 0.7, (1.3, 0.8, 1.1))
    sigma = 1.7
    scene = make_scene([ellipsoid((2, 1.5, 1), M, sigma)], cam=CAMERAS[camname])
    chord, _ = ellipsoid_chords(scene)
    res = render_scene(scene)
    want = -np.expm1(-sigma * chord)
    assert np.abs(alpha_of(res) - want).max() <= 1e-3
    # ambient-lit albedo-1 medium: radiance = ambient (1 - T)
    assert np.abs(res.rgba[..., 0].ravel() - want).max() <= 1e-3
    assert (chord > 0).sum() > 50                       # the object is really in view


def test_depth_channel_is_where_opacity_reaches_half():
    sigma = 2.0
    scene = make_scene([ellipsoid((2, 1.5, 1), None, sigma)])
    chord, s_in = ellipsoid_chords(scene)
    _, _, dpl = pixel_rays(scene["camera"])
    res = render_scene(scene)
    z = res.depth.ravel().astype(np.float64)
    reach = sigma * chord > math.log(2) + 1e-3
    want = (s_in + math.log(2) / sigma) * dpl                 # camera depth of that point
    assert np.abs(z[reach] - want[reach]).max() <= 1e-3 * want[reach].max()
    never = sigma * chord < math.log(2) - 1e-3
    assert np.all(z[never] == np.float32(1e10))


def test_camera_exactly_on_the_surface():
    # the eye sits on F = 0 (on the ellipsoid's -y pole), looking inwards and sideways
    cam = {"type": "perspective", "fov_y_deg": 90.0, "matrix_world": look_at((0, -1.5, 0), (0.5, 0, 0.2)),
           "width": 30, "height": 20, "near": 1e-4, "far": 100.0}
    scene = make_scene([ellipsoid((2, 1.5, 1), None, 1.0)], cam=cam)
    chord, _ = ellipsoid_chords(scene)
    res = render_scene(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-chord))).max() <= 1e-3


def test_object_partly_behind_the_camera():
    # the ellipsoid straddles the eye plane: only the part in front of the near plane counts
    cam = {"type": "perspective", "fov_y_deg": 60.0, "matrix_world": look_at((0, 0.5, 0), (0, 5, 0)),
           "width": 30, "height": 20, "near": 0.05, "far": 100.0}
    scene = make_scene([ellipsoid((2, 1.5, 1), None, 1.3)], cam=cam)
    chord, _ = ellipsoid_chords(scene)
    res = render_scene(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-1.3 * chord))).max() <= 1e-3


@pytest.mark.parametrize("sigma", [1e4, 1e-6])
def test_extreme_densities_are_finite_and_exact(sigma):
    scene = make_scene([ellipsoid((2, 1.5, 1), trs(angle=0.3), sigma)])
    chord, _ = ellipsoid_chords(scene)
    res = render_scene(scene)
    assert np.all(np.isfinite(res.rgba)) and np.all(np.isfinite(res.depth))
    T = res.transmittance
    assert T.min() >= 0 and T.max() <= 1
    want = -np.expm1(-sigma * chord)
    if sigma > 1:
        assert np.abs(alpha_of(res) - want).max() <= 1e-3
    else:
        inside = chord > 0
        assert np.allclose(alpha_of(res)[inside], want[inside], rtol=1e-3, atol=0)


def test_grazing_rays_of_a_dense_object_are_exact():
    # an orthographic view zoomed on the silhouette: chords from 0 to ~0.1, sigma 1e3 makes
    # every sub-pixel error visible
    cam = {"type": "orthographic", "ortho_height": 0.02,
           "matrix_world": look_at((1.0 - 0.004, -5, 0), (1.0 - 0.004, 0, 0)),
           "width": 24, "height": 16, "near": 0.01, "far": 100.0}
    sigma = 1e3
    scene = make_scene([ellipsoid((1, 1, 1), None, sigma)], cam=cam)
    chord, _ = ellipsoid_chords(scene)
    assert (chord == 0).any() and (chord > 0).any()
    res = render_scene(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-sigma * chord))).max() <= 1e-3


def test_thin_object_smaller_than_a_step_and_a_pixel_is_not_missed():
    # a tiny dense ellipsoid (radius 2e-3, far below the step and a pixel's footprint) beside a
    # big one that sets the step
    cam = {"type": "orthographic", "ortho_height": 0.2, "matrix_world": look_at((0, -5, 0), (0, 0, 0)),
           "width": 21, "height": 21, "near": 0.01, "far": 100.0}
    tiny = ellipsoid((2e-3, 2e-3, 2e-3), trs((0.0012, 0.3, -0.0007)), 500.0)
    big = ellipsoid((1, 1, 1), trs((0, 3, 0)), 1e-3)
    scene = make_scene([tiny, big], cam=cam)
    chord, _ = ellipsoid_chords(scene, 0)
    chord_big, _ = ellipsoid_chords(scene, 1)
    res = render_scene(scene)
    want = -np.expm1(-(500.0 * chord + 1e-3 * chord_big))
    assert (chord > 0).sum() >= 1
    assert np.abs(alpha_of(res) - want).max() <= 1e-3


def test_thin_perturbation_bulge_is_found():
    # a narrow bulge (needle) sticking out of a sphere: F < 0 only in a sliver 0.01 wide
    base = ellipsoid((1, 1, 1), None, 50.0)
    base["perturbations"] = [{"center": [0, 0, 1.2], "radii": [0.03, 0.03, 0.5], "amplitude": -1e4}]
    cam = {"type": "orthographic", "ortho_height": 0.12, "matrix_world": look_at((0, -5, 1.3), (0, 0, 1.3)),
           "width": 24, "height": 24, "near": 0.01, "far": 100.0}
    scene = make_scene([base], cam=cam)
    res = render_scene(scene)
    a_ref, _ = march(scene, 4.0, 6.0, 40000)
    assert a_ref.max() > 0.3                     # the needle is really visible
    assert np.abs(alpha_of(res) - a_ref).max() <= 0.01


def test_perturbation_signs():
    """A negative amplitude bulges the form out, a positive one dents it (F = Q + f R)."""
    cam = {"type": "orthographic", "ortho_height": 0.01, "matrix_world": look_at((0, -5, 1.1), (0, 0, 1.1)),
           "width": 1, "height": 1, "near": 0.01, "far": 100.0}
    bump = ellipsoid((1, 1, 1), None, 1.0)
    # along the ray z = 1.1 (outside the unit sphere) through the bulge centred at (0,0,1.1)
    bump["perturbations"] = [{"center": [0, 0, 1.1], "radii": [0.5, 0.5, 0.5], "amplitude": -5.0}]
    res = render_scene(make_scene([bump], cam=cam))
    # chord where Q + f R <= 0 on the line (0, y, 1.1): solved by bisection on a fine grid
    y = np.linspace(-1, 1, 2000001)
    p = np.stack([0 * y, y, np.full_like(y, 1.1)], 1)
    Q = (p ** 2).sum(1) - 1
    R = np.maximum(1 - (((p - np.array([0, 0, 1.1])) / 0.5) ** 2).sum(1), 0) ** 3
    chord = (Q - 5.0 * R <= 0).sum() * (y[1] - y[0])
    assert chord > 0.1
    assert abs(float(res.rgba[0, 0, 3]) - (1 - math.exp(-chord))) <= 2e-3
    dent = ellipsoid((1, 1, 1), None, 1.0)
    dent["perturbations"] = [{"center": [0, 0, 0], "radii": [0.5, 0.5, 0.5], "amplitude": 50.0}]
    cam2 = dict(cam, matrix_world=look_at((0, -5, 0), (0, 0, 0)))
    res2 = render_scene(make_scene([dent], cam=cam2))
    p2 = np.stack([0 * y, 1.0 * y, 0 * y], 1)
    F2 = (p2 ** 2).sum(1) - 1 + 50.0 * np.maximum(1 - ((p2 / 0.5) ** 2).sum(1), 0) ** 3
    chord2 = (F2 <= 0).sum() * (y[1] - y[0])
    assert chord2 < 2.0 - 0.1                     # the dent removed a part of the chord
    assert abs(float(res2.rgba[0, 0, 3]) - (1 - math.exp(-chord2))) <= 2e-3


def test_perturbed_cloud_matches_brute_force():
    rng = np.random.default_rng(1)
    perts = [{"center": list(rng.uniform(-1.5, 1.5, 3) * [1, 0.8, 0.6]),
              "radii": list(rng.uniform(0.3, 0.8, 3)),
              "amplitude": float(rng.choice([-1, 1]) * rng.uniform(0.5, 3))} for _ in range(12)]
    obj = ellipsoid((2, 1.5, 1), None, 2.0)
    obj["perturbations"] = perts
    scene = make_scene([obj], cam=dict(CAMERAS["perspective-outside"], width=24, height=18))
    res = render_scene(scene)
    a_ref, _ = march(scene, 4.0, 12.0, 16000)
    # the reference's own error: midpoint steps of 5e-4 across hard edges, sigma 2
    assert np.abs(alpha_of(res) - a_ref).max() <= 2e-3


def test_half_passes_for_rays_leaving_the_cloud_change_nothing_but_the_work(monkeypatch):
    """Rays whose last interval ends within half a pass take half a pass (renderer.
    SHORT_PASS_ROWS: from 2048 such rays a pass; here from 1, against never): the steps left out
    had zero length.  Truth: the brute-force march of a soft-edged perturbed cloud (16000
    midpoint steps); both variants within the same bound of it, the half passes with fewer
    zero-length steps and no more samples."""
    from fclouds import renderer as rmod
    rng = np.random.default_rng(5)
    obj = ellipsoid((2, 1.5, 1), None, 2.0, edge=0.3)
    obj["perturbations"] = [{"center": list(rng.uniform(-1.5, 1.5, 3) * [1, 0.8, 0.6]),
                             "radii": list(rng.uniform(0.4, 0.8, 3)), "amplitude": -1.0}
                            for _ in range(6)]
    scene = make_scene([obj], cam=dict(CAMERAS["perspective-outside"], width=48, height=36),
                       render={"tolerance": 0.01})
    a_ref, _ = march(scene, 4.0, 12.0, 16000)
    got = {}
    for name, rows in (("half", 1), ("never", 10 ** 9)):
        monkeypatch.setattr(rmod, "SHORT_PASS_ROWS", rows)
        res = render_scene(scene)
        got[name] = (np.abs(alpha_of(res) - a_ref).max(), res.stats)
    assert got["half"][0] <= 1e-2 and got["never"][0] <= 1e-2, got
    assert got["half"][1]["pad_samples"] < 0.8 * got["never"][1]["pad_samples"]
    assert got["half"][1]["samples"] < got["never"][1]["samples"]


def test_overlapping_objects_composite_correctly():
    # two overlapping media with different albedo: order along the ray matters for radiance
    a = ellipsoid((1.2, 1.2, 1.2), trs((-0.5, 0, 0)), 1.5, albedo=[1, 0.2, 0.2])
    b = ellipsoid((1.0, 1.4, 0.9), trs((0.6, 0.3, 0.1)), 0.8, albedo=[0.2, 0.2, 1.0],
                  emission=[0.3, 0.0, 0.0])
    scene = make_scene([a, b], cam=dict(CAMERAS["perspective-outside"], width=30, height=22))
    ca, _ = ellipsoid_chords(scene, 0)
    cb, _ = ellipsoid_chords(scene, 1)
    res = render_scene(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-(1.5 * ca + 0.8 * cb)))).max() <= 1e-3
    # radiance against a brute-force march with per-object source terms
    o, d, _ = pixel_rays(scene["camera"])
    n = 12000
    s = 4.0 + (np.arange(n) + 0.5) * (8.0 / n)
    ds = 8.0 / n
    tau = np.zeros(len(o))
    rad = np.zeros((len(o), 3))
    for k in range(n):
        p = o + s[k] * d
        ina = (((p - [-0.5, 0, 0]) / 1.2) ** 2).sum(1) <= 1
        inb = (((p - [0.6, 0.3, 0.1]) / [1.0, 1.4, 0.9]) ** 2).sum(1) <= 1
        sig = 1.5 * ina + 0.8 * inb
        j = (1.5 * ina)[:, None] * [1, 0.2, 0.2] + (0.8 * inb)[:, None] * [0.2, 0.2, 1.0] \
            + inb[:, None] * [0.3, 0, 0]
        rad += (np.exp(-tau) * ds)[:, None] * j
        tau += sig * ds
    got = res.rgba[..., :3].reshape(-1, 3)
    assert np.abs(got - rad).max() <= 5e-3          # reference step error bound ~ sigma * ds


def test_emission_of_a_homogeneous_medium():
    # radiance = e (1 - exp(-sigma c)) / sigma for emission e per world unit, no light
    obj = ellipsoid((2, 1.5, 1), None, 0.7, albedo=[0, 0, 0], emission=[1.0, 0.5, 0.0])
    scene = make_scene([obj])
    scene["lights"] = []
    chord, _ = ellipsoid_chords(scene)
    res = render_scene(scene)
    want = -np.expm1(-0.7 * chord) / 0.7
    assert np.abs(res.rgba[..., 0].ravel() - want).max() <= 1e-3
    assert np.abs(res.rgba[..., 1].ravel() - 0.5 * want).max() <= 1e-3


def _grid_scene(tmp_path, value, mode):
    np.save(tmp_path / "g.npy", np.full((4, 4, 4), value))
    obj = ellipsoid((2, 1.5, 1), None, 2.0,
                    texture={"type": "grid", "file": "g.npy", "size": [1, 1, 1]}, texture_mode=mode)
    return obj


@pytest.mark.parametrize("mode", ["proportional", "inverse"])
def test_texture_modes_scale_density(tmp_path, mode):
    obj = _grid_scene(tmp_path, 0.3, mode)
    data = {"format": "functional-clouds", "version": 1, "camera": CAMERAS["perspective-outside"],
            "objects": [obj], "lights": [{"type": "ambient", "color": [1, 1, 1]}],
            "render": {"transmittance_epsilon": 0.0}}
    scene = sc.validate(data, base_dir=tmp_path)
    chord, _ = ellipsoid_chords(scene)
    res = render_scene(scene, base_dir=tmp_path)
    k = 0.3 if mode == "proportional" else 0.7
    assert np.abs(alpha_of(res) - (-np.expm1(-2.0 * k * chord))).max() <= 1e-3


def test_noise_textured_cloud_matches_brute_force():
    from fclouds.textures import make_texture
    tex = {"type": "noise", "seed": 5, "frequency": 1.0, "octaves": 3, "resolution": 32}
    obj = ellipsoid((2, 1.5, 1), None, 3.0, texture=tex, edge=0.2)
    scene = make_scene([obj], cam=dict(CAMERAS["perspective-outside"], width=20, height=15))
    T = make_texture(scene["objects"][0]["material"]["texture"])
    res = render_scene(scene)
    a_ref, r_ref = march(scene, 4.0, 12.0, 8000, textures={0: T.sample})
    # the renderer's tolerance (1e-3 by default) bounds its sampling error per pixel
    assert np.abs(alpha_of(res) - a_ref).max() <= 5e-3
    assert np.sqrt(np.mean((alpha_of(res) - a_ref) ** 2)) <= 1e-3


def test_clipped_plane_is_a_slab():
    # half-space z <= 0.25 clipped to the box [-1,1]^3: an axis-aligned box [-1,1]x[-1,1]x[-1,0.25]
    obj = {"name": "p", "primitive": {"type": "plane", "normal": [0, 0, 1], "offset": 0.25},
           "bounds": {"min": [-1, -1, -1], "max": [1, 1, 1]}, "material": volume(0.9)}
    cam = CAMERAS["perspective-outside"]
    scene = make_scene([obj], cam=cam)
    o, d, _ = pixel_rays(cam)
    chord = _box_chord(o, d, np.array([-1, -1, -1.0]), np.array([1, 1, 0.25]))
    res = render_scene(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-0.9 * chord))).max() <= 1e-3


def _box_chord(o, d, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    a = np.nanmax(np.minimum(t1, t2), axis=1)
    b = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.clip(b - np.maximum(a, 0), 0, None)


def test_clipped_cylinder():
    # x^2 + y^2 <= 1 clipped to |z| <= 0.5 (and the box's x, y extent): a disc of thickness 1
    obj = {"name": "c", "primitive": {"type": "cylinder", "radii": [1, 1]},
           "bounds": {"min": [-2, -2, -0.5], "max": [2, 2, 0.5]}, "material": volume(1.1)}
    cam = {"type": "orthographic", "ortho_height": 3.0, "matrix_world": look_at((0, 0, 5), (0, 0, 0), (0, 1, 0)),
           "width": 30, "height": 30, "near": 0.01, "far": 100.0}
    scene = make_scene([obj], cam=cam)
    o, d, _ = pixel_rays(cam)
    inside = (o[:, 0] ** 2 + o[:, 1] ** 2) <= 1
    chord = np.where(inside, 1.0, 0.0)
    res = render_scene(scene)
    assert np.abs(alpha_of(res) - (-np.expm1(-1.1 * chord))).max() <= 1e-3


def test_opaque_surface_stops_the_ray():
    surf = {"name": "s", "primitive": {"type": "ellipsoid", "radii": [1, 1, 1]},
            "matrix_world": trs((0, 1.5, 0)).tolist(),
            "material": {"type": "surface", "color": [0.2, 0.6, 0.9]}}
    fog = ellipsoid((2.5, 0.4, 2.5), trs((0, -0.5, 0)), 0.5)     # a medium in front of it
    scene = make_scene([surf, fog], background=[1, 1, 1])
    cs, s_hit = ellipsoid_chords(scene, 0)
    cf, _ = ellipsoid_chords(scene, 1)
    _, _, dpl = pixel_rays(scene["camera"])
    res = render_scene(scene)
    Tf = np.exp(-0.5 * cf)
    hit = cs > 0
    want_rgb = np.where(hit[:, None], Tf[:, None] * [0.2, 0.6, 0.9], Tf[:, None] * 1.0) \
        + (1 - Tf)[:, None] * 1.0
    got = res.rgba[..., :3].reshape(-1, 3)
    assert np.abs(got - want_rgb).max() <= 1e-3
    assert np.all(alpha_of(res)[hit] == 1.0)
    z = res.depth.ravel()
    front = hit & (Tf >= 0.5)
    assert np.abs(z[front] - s_hit[front] * dpl[front]).max() <= 1e-4


def test_film_transparent_leaves_out_the_background():
    scene = make_scene([ellipsoid((2, 1.5, 1), None, 1.0)], background=[0.3, 0.4, 0.5],
                       film_transparent=True)
    chord, _ = ellipsoid_chords(scene)
    res = render_scene(scene)
    a = -np.expm1(-chord)
    assert np.abs(res.rgba[..., 2].ravel() - a).max() <= 1e-3     # premultiplied, no background
    scene2 = make_scene([ellipsoid((2, 1.5, 1), None, 1.0)], background=[0.3, 0.4, 0.5])
    res2 = render_scene(scene2)
    assert np.abs(res2.rgba[..., 2].ravel() - (a + (1 - a) * 0.5)).max() <= 1e-3


def test_early_termination_error_is_bounded_by_epsilon():
    # (at a tolerance above epsilon: below, the tolerance stops the rays, the test after this)
    obj = ellipsoid((2, 1.5, 1), None, 6.0, albedo=[0.5, 0.7, 1.0])
    obj["perturbations"] = [{"center": [0.5, 0, 0.5], "radii": [0.8, 0.8, 0.8], "amplitude": -2}]
    exact = render_scene(make_scene([obj], background=[1, 1, 1], render={"tolerance": 0.1}))
    for eps in (0.01, 0.05):
        early = render_scene(make_scene([obj], background=[1, 1, 1],
                                        render={"transmittance_epsilon": eps, "tolerance": 0.1}))
        # what is left out is at most eps times the brightest source behind (ambient 1, bg 1)
        assert np.abs(early.rgba - exact.rgba).max() <= eps + 1e-6
        assert early.stats["terminated_rays"] > 0


def test_a_tolerance_below_epsilon_stops_the_rays_at_the_tolerance():
    """A ray stops below min(transmittance_epsilon, tolerance): a sun-lit soft-edged cloud at
    tolerance 1e-4 with epsilon 0.05, against the same render never stopping its rays: what
    they leave out is at most the tolerance times what lies behind (the background 1, the
    cloud's own light below it); it was epsilon's (4.9e-2 here; the target cloud at tolerance
    1e-4 erred 1.41x it with epsilon 1e-3)."""
    obj = ellipsoid((2, 1.5, 1), None, 6.0, albedo=[0.5, 0.7, 1.0], edge=0.2)
    lights = [{"type": "ambient", "color": [0.3, 0.3, 0.3]},
              {"type": "sun", "direction": [-0.3, 0.5, -1.0], "irradiance": 2.0}]
    render = {"tolerance": 1e-4}
    exact = render_scene(make_scene([obj], background=[1, 1, 1], render=render, lights=lights))
    early = render_scene(make_scene([obj], background=[1, 1, 1], lights=lights,
                                    render=dict(render, transmittance_epsilon=0.05)))
    assert early.stats["terminated_rays"] > 0 and early.stats["mode"] == "marched"
    assert np.abs(early.rgba - exact.rgba).max() <= 1e-4


def test_samples_per_pixel_average_subpixel_rays():
    obj = ellipsoid((2, 1.5, 1), None, 1.0)
    one = render_scene(make_scene([obj]))
    many = render_scene(make_scene([obj], render={"samples_per_pixel": 16}))
    # the average over the pixel differs from the centre ray only along edges, and is bounded
    diff = np.abs(many.rgba - one.rgba)
    assert diff.max() < 0.5 and np.median(diff) < 1e-3


def test_output_is_deterministic():
    tex = {"type": "noise", "seed": 2, "frequency": 1.0, "octaves": 3, "resolution": 32}
    obj = ellipsoid((2, 1.5, 1), None, 3.0, texture=tex, edge=0.2)
    a = render_scene(make_scene([obj]))
    b = render_scene(make_scene([obj]))
    assert np.array_equal(a.rgba, b.rgba) and np.array_equal(a.depth, b.depth)


@pytest.mark.parametrize("extra", [{}, {"film_transparent": True},
                                   {"atmosphere": {"fog": {"type": "exp", "color": [0.5, 0.6, 0.7],
                                                           "start": 1.0, "end": 50.0,
                                                           "density": 0.05}}}],
                         ids=["background", "transparent", "fog"])
def test_image_does_not_depend_on_threads_or_batches(monkeypatch, extra):
    """Rays are split into batches of tiles (equal estimated work per render thread; tiles
    without cells are left to the background unless an atmosphere lies along them) and run in
    threads: how they are split and scheduled may change the order of work, never the image.
    Truth: the same scene in one thread and one batch per 16384 rays, against two threads and
    batches of 256 rays (a small lit cloud in a corner of the frame, so most tiles are empty)."""
    from fclouds import renderer as rmod
    obj = ellipsoid((1.0, 0.8, 0.6), trs((2.0, 0, 1.0)), 4.0, edge=0.2)
    obj["perturbations"] = [{"center": [0.3, 0, 0.3], "radii": [0.3, 0.3, 0.3], "amplitude": -1.5}]
    sun = {"type": "sun", "direction": [0.3, 0.2, -1.0], "irradiance": 3.0}
    cam = dict(CAMERAS["perspective-outside"], width=64, height=48)
    scene = make_scene([obj], cam=cam, lights=[sun, {"type": "ambient", "color": [0.2, 0.2, 0.3]}],
                       background=[0.3, 0.4, 0.5], render={"tolerance": 0.01}, **extra)
    results = []
    for threads, per_batch in ((1, 16384), (2, 256), (2, 16384)):
        monkeypatch.setattr(rmod, "RAYS_PER_BATCH", per_batch)
        scene["render"]["threads"] = threads
        results.append(render_scene(scene))
    ref = results[0]
    covered = (ref.rgba[..., 3] > 0.01).mean()
    assert 0.02 < covered < 0.5           # the cloud is there and most tiles are empty
    for res in results[1:]:
        for name in ("rgba", "depth", "transmittance"):
            assert np.abs(getattr(res, name) - getattr(ref, name)).max() <= 1e-6, name


def test_dense_cloud_image_does_not_depend_on_threads_or_batches(monkeypatch):
    """The untextured cumulus at sigma0 1000: the few rays still marching after several passes
    (grazing its fringe, deep in its skin) take longer passes by their own count of passes, so
    which rays a batch or a worker holds may not change them.  Truth: one thread, one batch;
    against two threads with batches of 256 rays and two worker processes.  (At sigma0 200, since
    its steps may hold TAU_STEP_GROWTH times the optical depth, no ray needs that many passes.)"""
    import os
    from fclouds import renderer as rmod
    from reference import untextured_cumulus
    base = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")
    d = untextured_cumulus(edge=0.25, density=1000.0)
    d["camera"]["width"], d["camera"]["height"] = 96, 54
    results = []
    for threads, per_batch, parallel in ((1, 16384, "threads"), (2, 256, "threads"),
                                         (2, 16384, "processes")):
        monkeypatch.setattr(rmod, "RAYS_PER_BATCH", per_batch)
        d["render"].update(tolerance=0.05, threads=threads, parallel=parallel)
        results.append(render_scene(sc.validate(d, base_dir=base), base_dir=base))
    ref = results[0]
    assert ref.stats["long_passes"] > 0 and ref.rgba[..., 3].max() > 0.99
    assert results[2].stats["parallel"] == "processes"
    for res in results[1:]:
        assert res.stats["long_passes"] == ref.stats["long_passes"]
        for name in ("rgba", "depth", "transmittance"):
            assert np.abs(getattr(res, name) - getattr(ref, name)).max() <= 1e-6, name


def test_demo_image_does_not_depend_on_the_thread_count():
    """The textured demo cumulus (18 bulges) in 1, 2 and 3 threads: its batches differ, so do
    which of their rays take half passes (when enough of a batch's rays end early) and which
    bulges a batch holds; neither may change a ray's result (they moved a few pixels by up to
    3e-3 before: the refinement's error estimate at a ray's last step, and a bulge live only
    in another tile of the batch widening a ray's hull).  Truth: the one-thread image."""
    import os
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    base = os.path.join(root, "examples")
    data = sc.load(os.path.join(base, "cumulus.json"))
    data["camera"]["width"], data["camera"]["height"] = 320, 180
    images = []
    for threads in (1, 2, 3):
        data["render"].update(tolerance=0.05, threads=threads, parallel="threads")
        images.append(render_scene(sc.validate(data, base_dir=base), base_dir=base).rgba)
    assert images[0][..., 3].max() > 0.5
    for img in images[1:]:
        assert np.abs(img - images[0]).max() <= 1e-6


def test_a_dense_cloud_takes_no_more_samples_than_a_thin_one():
    """The untextured sun-lit cumulus (12 bulges, soft edge) at density 4 and 200: the dense
    one's rays stop within its skin, so it must not need more samples than the thin one (a
    demanding user's expectation, issue 5).  Where a cell's extinction bound caps the step, the
    ray used to creep through the air in front of the medium in passes of steps sized for the
    medium: 1.54x the thin cloud's samples, a fifth of them in air.  Allowed: 1.15x."""
    import os
    from reference import untextured_cumulus
    base = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")
    stats = {}
    for density in (4.0, 200.0):
        d = untextured_cumulus(edge=0.25, density=density)
        d["camera"]["width"], d["camera"]["height"] = 96, 54
        d["render"].update(tolerance=0.01, multiple_scattering=None)
        stats[density] = render_scene(sc.validate(d, base_dir=base), base_dir=base).stats
    assert stats[200.0]["terminated_rays"] > 2 * stats[4.0]["terminated_rays"]
    assert stats[200.0]["samples"] <= 1.15 * stats[4.0]["samples"]
    assert stats[200.0]["zero_samples"] <= 0.1 * stats[200.0]["samples"]


def test_batches_hold_every_busy_tile_once_with_equal_work():
    """The batch split (renderer._batches): each tile with cells in exactly one batch, batches
    of consecutive tiles, at most the cap of tiles each, at least as many batches as parts, and
    the work of each of those parts within one tile's work of an equal share."""
    from fclouds.renderer import _batches
    rng = np.random.default_rng(4)
    ntiles = 500
    ltile = np.sort(rng.choice(np.arange(100, 400), 900))
    work = rng.exponential(50.0, len(ltile)) * (1 + (ltile > 250) * 20)   # a heavy region
    for parts, cap, every in ((2, 1000, False), (2, 40, False), (4, 1000, True), (1, 64, False)):
        tiles, batch_of, cuts = _batches(ntiles, ltile, work, 256, cap, parts, every)
        expect = np.arange(ntiles) if every else np.unique(ltile)
        assert np.array_equal(tiles, expect)
        assert cuts[0] == 0 and cuts[-1] == len(tiles) and np.all(np.diff(cuts) > 0)
        assert np.all(np.diff(cuts) <= cap)
        assert np.array_equal(batch_of, np.repeat(np.arange(len(cuts) - 1), np.diff(cuts)))
        assert len(cuts) - 1 >= parts
        if cap >= ntiles:                  # only the equal-work cuts: exactly `parts` batches
            w = np.bincount(ltile, weights=work, minlength=ntiles)[tiles] + 4.0 * 256
            per = np.add.reduceat(w, cuts[:-1])
            assert len(per) == parts
            assert np.all(np.abs(per - w.sum() / parts) <= w.max())


def test_cancel_stops_the_render():
    obj = ellipsoid((2, 1.5, 1), None, 3.0, edge=0.3)
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 2

    seen = []
    with pytest.raises(RenderCancelled):
        render_scene(make_scene([obj], cam=dict(CAMERAS["perspective-outside"], width=200, height=150)),
                     cancel=cancel, progress=seen.append)
    assert not seen or max(seen) < 1.0


def test_cancel_while_the_light_grids_are_built():
    """The light grids are built in a worker thread while the cells are subdivided: cancelling
    then stops the render, and cancel() is still only called from the calling thread."""
    import threading
    obj = ellipsoid((2, 1.5, 1), None, 3.0, edge=0.3)
    sun = {"type": "sun", "direction": [0.3, 0.2, -1.0], "irradiance": 3.0}
    scene = make_scene([obj], lights=[sun], render={"tolerance": 1e-3})
    me = threading.get_ident()
    callers = []

    def cancel():
        callers.append(threading.get_ident())
        return len(callers) > 1

    seen = []
    with pytest.raises(RenderCancelled):
        render_scene(scene, cancel=cancel, progress=seen.append)
    assert set(callers) == {me}
    assert not seen
    # and without cancelling, the same scene renders (the grids were there for its samples)
    res = render_scene(scene)
    assert res.stats["light_grid_nodes"] > 0 and res.rgba[..., 3].max() > 0.5


@pytest.mark.parametrize("threads", [1, 2])
def test_a_failure_building_the_light_grids_reaches_the_caller(monkeypatch, threads):
    """The rays start before the light grids are done (they wait where they first need
    light): an error while building the grids is raised by render_scene, not lost in the
    worker thread (no hang, no image lit by nothing)."""
    from fclouds import lighting

    def broken(self, *a, **k):
        raise MemoryError("light grid too large")
    monkeypatch.setattr(lighting.LightRig, "__init__", broken)
    obj = ellipsoid((2, 1.5, 1), None, 3.0, edge=0.3)
    sun = {"type": "sun", "direction": [0.3, 0.2, -1.0], "irradiance": 3.0}
    scene = make_scene([obj], lights=[sun], render={"threads": threads})
    with pytest.raises(MemoryError, match="light grid too large"):
        render_scene(scene)


def test_empty_scene_is_background():
    scene = make_scene([], background=[0.1, 0.2, 0.3])
    res = render_scene(scene)
    assert np.allclose(res.rgba[..., :3], [0.1, 0.2, 0.3]) and np.all(res.rgba[..., 3] == 0)
    assert np.all(res.depth == np.float32(1e10))


def test_subdivision_culls_empty_space_and_prunes_perturbations():
    obj = ellipsoid((2, 1.5, 1), None, 1.0)
    rng = np.random.default_rng(3)
    obj["perturbations"] = [{"center": list(rng.uniform(-2, 2, 3)), "radii": [0.3, 0.3, 0.3],
                             "amplitude": -1.0} for _ in range(40)]
    res = render_scene(make_scene([obj], cam=dict(CAMERAS["perspective-outside"], width=64, height=48)))
    assert res.stats["cells_culled"] > 0
    assert res.stats["perturbations_pruned"] > 0
