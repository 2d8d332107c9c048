"""Issue 3 end to end through ``render_scene``: fog, layered atmosphere, fog + cloud, sun and point
lights, shadows, albedo ramps -- each against a truth computed here from the formulas of
docs/scene-format.md and docs/lighting.md (analytic ray geometry, closed forms, brute-force
integration), never against the renderer's own modules."""

import functools
import math

import numpy as np
import pytest

from fclouds import render_scene
from fclouds import scene as sc
from fclouds.textures import make_texture

from reference import look_at, pixel_rays


def make(camera, objects, lights=(), **extra):
    data = {"format": "functional-clouds", "version": 1, "camera": camera, "objects": list(objects),
            "lights": list(lights), "render": {"transmittance_epsilon": 0.0}}
    for k, v in extra.items():
        if k == "render":
            data["render"].update(v)
        else:
            data[k] = v
    return data


def validate(data, base_dir=None):
    return sc.validate(data, base_dir=base_dir)


def rgb_of(res):
    return res.rgba[..., :3].astype(np.float64).reshape(-1, 3)


def translate(c):
    return [[1, 0, 0, c[0]], [0, 1, 0, c[1]], [0, 0, 1, c[2]], [0, 0, 0, 1]]


def hg(cos, g):
    """Henyey-Greenstein phase (docs/lighting.md), cos = dot(light travel dir, -ray dir)."""
    return (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * cos) ** 1.5)


def ellipsoid_span(o, d, radii, centre=(0, 0, 0)):
    """Entry/exit parameters (t0, t1) of lines o + t d through an axis-aligned ellipsoid;
    t0 = t1 = 0 where they miss."""
    R = np.asarray(radii, float)
    oo = (o - np.asarray(centre, float)) / R
    dd = d / R
    a = (dd * dd).sum(1)
    b = 2 * (oo * dd).sum(1)
    c = (oo * oo).sum(1) - 1
    disc = b * b - 4 * a * c
    q = np.sqrt(np.maximum(disc, 0))
    hit = disc > 0
    return np.where(hit, (-b - q) / (2 * a), 0.0), np.where(hit, (-b + q) / (2 * a), 0.0)


def flat(color):
    return {"type": "surface", "color": list(color), "shading": "flat"}


def ground_plane(material, z_top=0.5, half=100.0):
    """z <= 0 half-space clipped by a box: its surface is the plane z = 0."""
    return {"name": "ground", "primitive": {"type": "plane", "normal": [0, 0, 1], "offset": 0},
            "bounds": {"min": [-half, -half, -1], "max": [half, half, z_top]}, "material": material}


# -------------------------------------------------------------------------------------------------
# 1. fog over a flat surface and over the background

FOG_COLOR = [0.6, 0.7, 0.8]
FOGS = {
    "linear": {"type": "linear", "color": FOG_COLOR, "start": 5.0, "end": 20.0},
    "linear-step": {"type": "linear", "color": FOG_COLOR, "start": 10.3, "end": 10.3},
    "exp": {"type": "exp", "color": FOG_COLOR, "start": 3.0, "density": 0.1},
    "exp2": {"type": "exp2", "color": FOG_COLOR, "start": 2.0, "density": 0.08},
}


def fog_transmittance(fog, d):
    """f(d) of docs/lighting.md: the fraction of the object's colour that survives."""
    a, b = fog["start"], fog["end"]
    if fog["type"] == "linear":
        if a == b:
            return np.where(d < a, 1.0, 0.0)
        return np.clip((b - d) / (b - a), 0, 1)
    x = fog["density"] * np.maximum(d - a, 0)
    return np.exp(-x) if fog["type"] == "exp" else np.exp(-x * x)


def fog_blend(fog, d, colour):
    f = fog_transmittance(fog, d)[:, None]
    return f * colour + (1 - f) * np.asarray(fog["color"])


@pytest.mark.parametrize("fogname", sorted(FOGS))
def test_fog_in_front_of_a_tilted_plane_orthographic(fogname):
    """Orthographic camera straight down from z = 10 onto the plane z = -(0.3 x + 0.2 y): the
    distance along each pixel ray is d = 10 + 0.3 x + 0.2 y (7.6 ... 12.4, so the linear step at
    10.3 cuts through the image)."""
    fog = dict(FOGS[fogname])
    cam = {"type": "orthographic", "ortho_height": 8.0, "width": 32, "height": 24,
           "matrix_world": look_at((0, 0, 10), (0, 0, 0), (0, 1, 0)), "near": 0.0, "far": 100.0}
    plane = {"primitive": {"type": "plane", "normal": [0.3, 0.2, 1.0], "offset": 0.0},
             "bounds": {"min": [-50, -50, -20], "max": [50, 50, 5]}, "material": flat([0.2, 0.5, 0.1])}
    scene = validate(make(cam, [plane], background=[1, 0, 1], atmosphere={"fog": fog}))
    fog = scene["atmosphere"]["fog"]
    o, d, _ = pixel_rays(scene["camera"])
    dist = 10 + 0.3 * o[:, 0] + 0.2 * o[:, 1]
    want = fog_blend(fog, dist, np.array([0.2, 0.5, 0.1]))
    res = render_scene(scene)
    assert np.abs(rgb_of(res) - want).max() <= 1e-5
    if fogname == "linear-step":
        f = fog_transmittance(fog, dist)
        assert 0 < f.sum() < len(f)                     # the step is really in view


@pytest.mark.parametrize("fogname", sorted(FOGS))
def test_fog_perspective_ground_and_sky(fogname):
    """Perspective view of the ground plane z = 0 (d varies per pixel); rays that miss it within
    the far clip see the background through fog at D = far / (depth per unit length)."""
    fog = dict(FOGS[fogname])
    far = 30.0
    cam = {"type": "perspective", "fov_y_deg": 50.0, "width": 32, "height": 24,
           "matrix_world": look_at((0, -10, 3), (0, 0, 0.5)), "near": 0.01, "far": far}
    ground, bg = [0.2, 0.5, 0.1], [0.1, 0.2, 0.9]
    scene = validate(make(cam, [ground_plane(flat(ground))], background=bg,
                          atmosphere={"fog": fog}))
    fog = scene["atmosphere"]["fog"]
    o, d, dpl = pixel_rays(scene["camera"])
    t = np.where(d[:, 2] < 0, -o[:, 2] / np.minimum(d[:, 2], -1e-12), np.inf)
    hit = t * dpl <= far
    D = np.where(hit, t, far / dpl)
    want = fog_blend(fog, D, np.where(hit[:, None], ground, bg))
    res = render_scene(scene)
    band = np.abs(t * dpl - far) < 0.3                  # rays grazing the far clip on the ground
    assert hit.sum() > 100 and (~hit).sum() > 100
    assert np.abs(rgb_of(res) - want)[~band].max() <= 1e-5


@pytest.mark.parametrize("fogname", sorted(FOGS))
def test_fog_over_the_background_without_objects(fogname):
    fog = dict(FOGS[fogname])
    far = 14.0
    cam = {"type": "perspective", "fov_y_deg": 60.0, "width": 24, "height": 16,
           "matrix_world": look_at((0, 0, 0), (1, 2, 0.5)), "near": 0.01, "far": far}
    bg = np.array([0.1, 0.2, 0.9])
    scene = validate(make(cam, [], background=bg.tolist(), atmosphere={"fog": fog}))
    fog = scene["atmosphere"]["fog"]
    _, _, dpl = pixel_rays(scene["camera"])
    D = far / dpl                       # 14 ... 18.6 along the rays: the linear step is beyond
    want = fog_blend(fog, D, bg)
    res = render_scene(scene)
    assert np.abs(rgb_of(res) - want).max() <= 1e-5


# -------------------------------------------------------------------------------------------------
# 2. layered atmosphere

LAYERS = {
    # (altitude, colour, attenuation); the ground is at z = 0, the eye near z = 8
    "two-layers": [(0.5, [0.9, 0.3, 0.2], 0.05), (2.5, [0.3, 0.8, 0.4], 0.3), (5.0, [0.2, 0.3, 0.9], 0.1)],
    "three-layers": [(0.5, [0.9, 0.3, 0.2], 0.05), (2.0, [0.3, 0.8, 0.4], 0.3),
                     (4.0, [0.2, 0.3, 0.9], 0.1), (6.0, [1.0, 1.0, 1.0], 0.2)],
    "sharp-step": [(0.5, [0.9, 0.3, 0.2], 0.05), (3.0, [0.3, 0.8, 0.4], 0.3),
                   (3.0, [0.2, 0.3, 0.9], 0.02), (6.0, [1.0, 1.0, 1.0], 0.2)],
}


def layer_ac(z, layers):
    """a(z), c(z) of docs/lighting.md: linear between entries, a = 0 outside the list."""
    a = np.zeros(len(z))
    c = np.zeros((len(z), 3))
    for (z0, c0, a0), (z1, c1, a1) in zip(layers[:-1], layers[1:]):
        if z1 <= z0:
            continue                                  # equal altitudes: a sharp step
        m = (z >= z0) & (z < z1)
        w = (z[m] - z0) / (z1 - z0)
        a[m] = a0 + (a1 - a0) * w
        c[m] = np.asarray(c0) + (np.asarray(c1) - np.asarray(c0)) * w[:, None]
    return a, c


def layers_ode(o, d, t_end, L_end, layers, n=10000):
    """dL/ds = -a(z(s)) (L - c(z(s))) from the surface (s = t_end) back to the eye (s = 0), each
    step with a, c frozen at its midpoint (exact exponential update)."""
    L = np.array(L_end, dtype=float)
    ds = t_end / n
    for k in range(n):
        s = t_end - (k + 0.5) * ds
        a, c = layer_ac(o[:, 2] + s * d[:, 2], layers)
        L = c + (L - c) * np.exp(-a * ds)[:, None]
    return L


LAYER_CAMERAS = {
    "orthographic-oblique": {"type": "orthographic", "ortho_height": 6.0, "width": 24, "height": 18,
                             "matrix_world": look_at((0, -10, 8), (0, 0, 0)), "near": 0.0, "far": 100.0},
    "perspective": {"type": "perspective", "fov_y_deg": 40.0, "width": 24, "height": 18,
                    "matrix_world": look_at((1, -9, 8), (0, 0, 0)), "near": 0.01, "far": 100.0},
}


@pytest.mark.parametrize("camname", sorted(LAYER_CAMERAS))
@pytest.mark.parametrize("layername", sorted(LAYERS))
def test_layered_atmosphere_matches_ode(layername, camname):
    layers = LAYERS[layername]
    ground = np.array([0.2, 0.5, 0.1])
    atm = {"layers": [{"altitude": z, "color": c, "attenuation": a} for z, c, a in layers]}
    scene = validate(make(LAYER_CAMERAS[camname], [ground_plane(flat(ground))], atmosphere=atm))
    o, d, _ = pixel_rays(scene["camera"])
    t = -o[:, 2] / d[:, 2]
    want = layers_ode(o, d, t, np.tile(ground, (len(o), 1)), layers)
    res = render_scene(scene)
    got = rgb_of(res)
    assert np.abs(got - ground).max() > 0.1                  # the layers do something
    # the ODE's own error (midpoint a, c; ~ a ds |dc| at the sharp step) is below 2e-5
    assert np.abs(got - want).max() <= 1e-4


def test_no_atmosphere_outside_the_layer_list():
    """Layers entirely above the eye, or entirely below the ground: no effect at all."""
    ground = np.array([0.2, 0.5, 0.1])
    cam = LAYER_CAMERAS["orthographic-oblique"]
    for alts in ((20.0, 30.0), (-6.0, -1.0)):
        atm = {"layers": [{"altitude": alts[0], "color": [1, 1, 1], "attenuation": 0.5},
                          {"altitude": alts[1], "color": [1, 0, 0], "attenuation": 0.8}]}
        res = render_scene(validate(make(cam, [ground_plane(flat(ground))], atmosphere=atm)))
        assert np.abs(rgb_of(res) - ground).max() <= 1e-6


# -------------------------------------------------------------------------------------------------
# 3. fog + cloud

@pytest.mark.parametrize("path", ["exact", "marched"])
def test_cloud_in_exp_fog_in_front_of_a_wall(path):
    """Homogeneous hard-edged ellipsoid (albedo, emission, ambient light) inside exp fog, a flat
    wall y = 3 behind.  Brute force: L = Int f T j ds + Int -f' c_fog T ds + f(D) T(D) wall,
    midpoint rule with 20000 steps.  ``marched``: a sun of irradiance 0 makes the light vary in
    space, which switches the renderer to its marched Z-scan (same radiance)."""
    R = np.array([1.5, 1.0, 1.0])
    sigma, alb, em = 1.2, np.array([0.9, 0.8, 0.6]), np.array([0.0, 0.1, 0.3])
    amb, wall_c = np.array([0.8, 0.9, 1.0]), np.array([0.9, 0.4, 0.1])
    fog = {"type": "exp", "color": [0.6, 0.7, 0.8], "start": 2.0, "density": 0.08}
    cam = {"type": "perspective", "fov_y_deg": 40.0, "width": 32, "height": 24,
           "matrix_world": look_at((0.5, -8, 1), (0, 0, 0)), "near": 0.01, "far": 100.0}
    wall = {"primitive": {"type": "plane", "normal": [0, -1, 0], "offset": -3.0},     # y >= 3
            "bounds": {"min": [-100, 0, -100], "max": [100, 10, 100]}, "material": flat(wall_c)}
    cloud = {"primitive": {"type": "ellipsoid", "radii": R.tolist()},
             "material": {"type": "volume", "density": sigma, "albedo": alb.tolist(),
                          "emission": em.tolist()}}
    lights = [{"type": "ambient", "color": amb.tolist()}]
    if path == "marched":
        lights.append({"type": "sun", "direction": [0, 0, -1], "irradiance": 0.0})
    scene = validate(make(cam, [wall, cloud], lights, atmosphere={"fog": fog}))
    res = render_scene(scene)
    assert res.stats["mode"] == path
    o, d, _ = pixel_rays(scene["camera"])
    D = (3 - o[:, 1]) / d[:, 1]
    n = 20000
    ds = D / n
    T = np.ones(len(o))
    L = np.zeros((len(o), 3))
    j = em + alb * sigma * amb
    for k in range(n):
        s = (k + 0.5) * ds
        inside = (((o + s[:, None] * d) / R) ** 2).sum(1) <= 1
        f = np.exp(-fog["density"] * np.maximum(s - fog["start"], 0))
        minus_df = np.where(s > fog["start"], fog["density"] * f, 0.0)
        dtau = sigma * inside * ds
        Tm = T * np.exp(-0.5 * dtau)
        L += (ds * Tm)[:, None] * (f[:, None] * inside[:, None] * j + minus_df[:, None] * fog["color"])
        T *= np.exp(-dtau)
    L += (fog_transmittance(scene["atmosphere"]["fog"], D) * T)[:, None] * wall_c
    t0, t1 = ellipsoid_span(o, d, R)
    assert (t1 > t0).sum() > 50                             # the cloud is in view
    # brute-force error: a hard edge inside a step of <= 5e-4 times sigma j ~ 1e-3 at most
    assert np.abs(rgb_of(res) - L).max() <= 1e-3


# -------------------------------------------------------------------------------------------------
# 4. sun-lit homogeneous slab: single scattering in closed form

SLAB_H, SLAB_SIGMA, SLAB_ALBEDO, SLAB_G, SLAB_E = 0.6, 2.0, 0.9, 0.5, 3.0


def _slab_render(sigma, sun_zenith_deg, render):
    """The slab of the closed form below rendered with `render` settings; returns (res, ray
    origins, ray directions, sun travel direction, mu_s, closed-form radiance per pixel)."""
    alpha = math.radians(20.0)
    vdir = np.array([0.0, math.sin(alpha), -math.cos(alpha)])
    cam = {"type": "orthographic", "ortho_height": 3.0, "width": 32, "height": 24,
           "matrix_world": look_at(tuple(-6 * vdir), (0, 0, 0)), "near": 0.0, "far": 100.0}
    slab = {"primitive": {"type": "plane", "normal": [0, 0, 1], "offset": SLAB_H / 2},
            "bounds": {"min": [-2, -2, -SLAB_H / 2], "max": [2, 2, SLAB_H]},
            "material": {"type": "volume", "density": sigma, "albedo": [SLAB_ALBEDO] * 3,
                         "phase_g": SLAB_G}}
    ts = math.radians(sun_zenith_deg)
    sun = np.array([0.8 * math.sin(ts), 0.6 * math.sin(ts), -math.cos(ts)])
    scene = validate(make(cam, [slab], [{"type": "sun", "direction": sun.tolist(),
                                         "irradiance": SLAB_E}], render=render))
    res = render_scene(scene)
    o, d, _ = pixel_rays(scene["camera"])
    mu_v, mu_s = -d[:, 2], math.cos(ts)
    k = sigma * (1 / mu_s + 1 / mu_v)
    want = SLAB_ALBEDO * sigma * hg(-(d @ sun), SLAB_G) * SLAB_E / mu_v * (-np.expm1(-k * SLAB_H)) / k
    return res, o, d, sun, mu_s, want


@pytest.mark.parametrize("jitter", [
    False,
    True,
])
@pytest.mark.parametrize("sun_zenith_deg", [30.0, 55.0])
def test_sunlit_slab_single_scattering_closed_form(sun_zenith_deg, jitter):
    """Slab 4 x 4 x H (plane z <= H/2 clipped by a box, bottom face z = -H/2), sun with zenith
    angle theta_s (mu_s = cos theta_s), orthographic camera with view cosine mu_v.

    At depth u below the top face a point is reached by sunlight through a path u / mu_s (for
    pixels far enough from the sides), and is seen through u / mu_v; along the camera ray
    ds = du / mu_v, so single scattering gives

        L = Int_0^H albedo sigma p(theta) E exp(-sigma u (1/mu_s + 1/mu_v)) du / mu_v
          = albedo sigma p(theta) E / mu_v * (1 - exp(-k H)) / k,   k = sigma (1/mu_s + 1/mu_v),

    p the HG phase at cos theta = dot(sun travel dir, -view dir); black background.

    Tolerance: docs/lighting.md's shadow-grid error for a hard edge (the top face, crossed by
    every sun ray) is at most sigma0 h_along / 4 in optical depth, h_along = 1.5 h with h the
    light-grid spacing the render reports (stats["light_grid_spacing"]); the pixel is linear in
    the light's transmittance, so its relative error is at most that (~1 %), plus 0.5 % for the
    along-ray quadrature at the render tolerance 1e-3 (a few samples' worth of its target RMSE).
    The mean over pixels (bias) must be within 0.3 %."""
    res, o, d, sun, mu_s, want = _slab_render(SLAB_SIGMA, sun_zenith_deg, {"jitter": jitter})
    top = o + ((SLAB_H / 2 - o[:, 2]) / d[:, 2])[:, None] * d
    bottom = o + ((-SLAB_H / 2 - o[:, 2]) / d[:, 2])[:, None] * d
    sun_entry = bottom - (SLAB_H / mu_s) * sun      # where the sun ray to the bottom point enters
    lim = 2 - 0.05
    ok = np.ones(len(o), dtype=bool)
    for p in (top, bottom, sun_entry):
        ok &= np.all(np.abs(p[:, :2]) < lim, axis=1)
    got = rgb_of(res)
    assert ok.sum() > 300
    rel = got[ok] / want[ok, None] - 1
    h_along = 1.5 * res.stats["light_grid_spacing"]
    bound = SLAB_SIGMA * h_along / 4 + 0.005
    assert abs(rel.mean()) <= 0.003
    assert np.abs(rel).max() <= bound


@pytest.mark.parametrize("sigma", [20.0, 200.0, 2000.0])
def test_dense_sunlit_slab_within_the_tolerance(sigma):
    """The slab's closed form at densities where the sun's optical depth changes by several
    units within a light-grid cell and within a camera step (the light entering at the top face,
    the camera seeing only the first 1/sigma of it): every pixel must be within the render
    tolerance (0.01) of it.  Before the light grid's entry tables and the along-step decay of the
    source, sigma 200 rendered 73 % too dark on average."""
    res, o, d, _sun, _mu_s, want = _slab_render(sigma, 55.0, {"tolerance": 0.01})
    top = o + ((SLAB_H / 2 - o[:, 2]) / d[:, 2])[:, None] * d
    ok = np.all(np.abs(top[:, :2]) < 1.9, axis=1)
    rel = rgb_of(res)[ok] / want[ok, None] - 1
    assert ok.sum() > 300
    assert np.abs(rel).max() <= 0.01


def _sphere_chord(o, d):
    """Where rays o + t d (d unit) are inside the unit sphere: (t_in, t_out), inf/-inf if never."""
    b = np.einsum("ij,ij->i", o, d)
    c = np.einsum("ij,ij->i", o, o) - 1.0
    disc = b * b - c
    s = np.sqrt(np.maximum(disc, 0.0))
    return np.where(disc > 0, -b - s, np.inf), np.where(disc > 0, -b + s, -np.inf)


_SIDE_SUN = np.array([0.94, 0.34, 0.0]) / np.linalg.norm([0.94, 0.34, 0.0])
_SIDE = dict(edge=0.3, amb=0.2, E=3.0, albedo=0.9)
_SIDE_LAMP = dict(position=(4.0, 1.5, 0.5), power=400.0)     # a point light to the side
# an opaque ball between the sun and the upper part of the sphere's lit side, outside the view
# and outside the sphere's box
_SIDE_BALL = dict(centre=(-2.25, -0.81, 0.55), radius=0.55)


# a noise texture on the sphere's density: cells of 1/8 (its 32^3 tile over 4 units), finer than
# the light grid's (0.1 across at the coarsest) and optically thick at sigma 20 and up
_SIDE_TEX = {"type": "noise", "seed": 3, "frequency": 4.0, "octaves": 3, "resolution": 32}


def _side_lit_sphere(sigma, tol, light="sun", ball=None, amb=_SIDE["amb"], textured=False,
                     edge=_SIDE["edge"], far=None, **extra):
    """ball: the radius of _SIDE_BALL (None: no ball); amb: the sky's (ambient) radiance;
    textured: the density times _SIDE_TEX; edge: the soft edge (0: a hard one); far: (x, y, z,
    sigma) a second sphere of that density (unit radius, the same soft edge) there; extra:
    top-level keys (background, film_transparent)."""
    cam = {"type": "perspective", "fov_y_deg": 30.0, "width": 32, "height": 32,
           "matrix_world": look_at((0, -5, 0), (0, 0, 0)), "near": 0.1, "far": 100.0}
    sph = {"primitive": {"type": "ellipsoid", "radii": [1.0, 1.0, 1.0]},
           "material": {"type": "volume", "density": sigma, "edge": edge,
                        "albedo": [_SIDE["albedo"]] * 3, "phase_g": 0.0}}
    if textured:
        sph["material"]["texture"] = dict(_SIDE_TEX)
    lamp = ({"type": "sun", "direction": _SIDE_SUN.tolist(), "irradiance": _SIDE["E"]}
            if light == "sun" else
            {"type": "point", "position": list(_SIDE_LAMP["position"]), "power": _SIDE_LAMP["power"]})
    lights = [lamp] + ([{"type": "ambient", "color": [amb] * 3}] if amb else [])
    objs = [sph]
    if far:
        objs.append({"primitive": {"type": "ellipsoid", "radii": [1.0, 1.0, 1.0]},
                     "matrix_world": translate(far[:3]),
                     "material": dict(sph["material"], density=far[3])})
    if ball:
        objs.append({"primitive": {"type": "ellipsoid", "radii": [ball] * 3},
                     "matrix_world": translate(_SIDE_BALL["centre"]), "material": flat([1, 1, 1])})
    return validate(make(cam, objs, lights,
                         render={"tolerance": tol, "transmittance_epsilon": 1e-3}, **extra))


@functools.lru_cache(maxsize=None)
def _side_lit_sphere_truth(sigma, light="sun", ball=None, amb=_SIDE["amb"]):
    """Brute-force single scattering of _side_lit_sphere: midpoint steps of 0.002 along each
    camera ray and along a shadow ray from every sample to the sun (to where it leaves the
    sphere) or to the point light (to where it leaves the sphere or reaches the light:
    irradiance P / (4 pi d^2)), no light where the shadow ray meets the ball (of radius ball); steps
    of 0.001 agree to 1e-4 at sigma 200, with either light.  Per pixel radiance (grey)."""
    return _side_lit_sphere_truth_alpha(sigma, light, ball, amb)[0]


@functools.lru_cache(maxsize=None)
def _side_lit_sphere_truth_alpha(sigma, light="sun", ball=None, amb=_SIDE["amb"], textured=False,
                                 h=0.002, edge=_SIDE["edge"], far=None):
    """(radiance, opacity) per pixel of _side_lit_sphere by the brute force of
    _side_lit_sphere_truth (opacity 1 - exp(-tau) along the camera ray: its optical depth by the
    same steps, to 14 at most); textured: the density times the texture (sampled as the
    renderer defines it, fclouds.textures), steps of h; edge 0: the hard-edged sphere.  Untextured
    and hard-edged, a shadow ray's optical depth is sigma times its chord (the midpoint steps'
    last one, counted whole or not at all, erred by up to sigma h / 2: 0.2 at sigma 200) and the
    camera ray's first 16 steps are cut in 8 each (below a lit surface the light falls as the
    square root of the depth where the sun grazes it: whole steps there left this truth 3 %
    from its value at h / 8 at sigma 200; so cut, h and h / 2 agree to 0.1 %).  Textured and
    hard-edged, the camera steps are cut so too and a shadow ray's last step ends at the
    surface, sampled at its own middle."""
    E, albedo = (_SIDE[k] for k in ("E", "albedo"))
    lamp = np.array(_SIDE_LAMP["position"])
    intensity = _SIDE_LAMP["power"] / (4.0 * math.pi)
    tex = make_texture(_SIDE_TEX).sample if textured else None

    def sig(p):
        r2 = np.einsum("...j,...j->...", p, p)
        s = sigma * ((r2 <= 1.0) if edge == 0 else np.clip((1.0 - r2) / edge, 0.0, 1.0))
        return s if tex is None else s * tex(p.reshape(-1, 3)).reshape(p.shape[:-1])

    o, d, _ = pixel_rays(_side_lit_sphere(sigma, 0.01, light)["camera"])
    t0, t1 = _sphere_chord(o, d)
    rad, tau = np.zeros(len(o)), np.zeros(len(o))
    n = int(np.ceil(np.max(np.where(np.isfinite(t0), t1 - t0, 0.0)) / h))
    exact_light = edge == 0 and not textured
    if edge == 0:
        # (start, length) of each camera step below the surface: the first 16 cut in 8
        steps = [(i * h / 8, h / 8) for i in range(128)] + [(k * h, h) for k in range(16, n)]
    else:
        steps = [(k * h, h) for k in range(n)]
    for a, hk in steps:
        t = t0 + a + 0.5 * hk
        live = np.nonzero((t < t1) & (tau < 14.0))[0]
        if len(live) == 0:
            break
        p = o[live] + t[live, None] * d[live]
        sg = sig(p)
        keep = sg > 0
        live, p, sg = live[keep], p[keep], sg[keep]
        if light == "sun":
            toward = -np.broadcast_to(_SIDE_SUN, p.shape)
            _, t_exit = _sphere_chord(p, toward)
            irradiance = E
        else:
            dist = np.linalg.norm(lamp - p, axis=1)
            toward = (lamp - p) / dist[:, None]
            t_exit = np.minimum(_sphere_chord(p, toward)[1], dist)
            irradiance = intensity / dist ** 2
        if exact_light:
            tau_light = sigma * np.maximum(t_exit, 0.0)
        elif edge == 0:
            # the last step cut at the surface, sampled at its own middle
            k = np.arange(int(np.ceil(t_exit.max() / h)))
            w = np.clip(t_exit[:, None] - k[None, :] * h, 0.0, h)
            ss = k[None, :] * h + 0.5 * w
            q = p[:, None, :] + ss[:, :, None] * toward[:, None, :]
            tau_light = (sig(q) * w).sum(axis=1)
        else:
            ss = (np.arange(int(np.ceil(t_exit.max() / h))) + 0.5) * h
            q = p[:, None, :] + ss[None, :, None] * toward[:, None, :]
            tau_light = (sig(q) * (ss[None, :] < t_exit[:, None])).sum(axis=1) * h
        T = np.exp(-tau_light)
        if far:
            # a soft sphere wholly toward the sun: its optical depth along the shadow ray in
            # closed form, from the ray's distance b to its centre (the density sigma inside
            # r^2 <= 1 - edge, ramping to 0 at r = 1: the chord's integral of
            # clip((1 - b^2 - s^2) / edge, 0, 1) ds)
            c = np.asarray(far[:3], dtype=float) - p
            along = c @ toward[0] if light == "sun" else np.einsum("ij,ij->i", c, toward)
            assert np.all(along > 2.0)
            b2 = np.einsum("ij,ij->i", c, c) - along ** 2
            r1 = np.sqrt(np.maximum(1.0 - b2, 0.0))
            r0 = np.sqrt(np.maximum(1.0 - edge - b2, 0.0))
            chord = 2.0 * (r0 + (r1 * r1 * (r1 - r0) - (r1 ** 3 - r0 ** 3) / 3.0) / edge)
            T *= np.exp(-far[3] * chord)
        if ball:
            bc = np.array(_SIDE_BALL["centre"])
            t_in, t_out = _sphere_chord((p - bc) / ball, toward)     # in the ball's units
            reach = np.inf if light == "sun" else dist / ball
            T[np.isfinite(t_in) & (t_out > 0) & (t_in < reach)] = 0.0
        S = irradiance / (4.0 * math.pi) * T + amb
        rad[live] += np.exp(-tau[live]) * -np.expm1(-sg * hk) * albedo * S
        tau[live] += sg * hk
    return rad, -np.expm1(-tau)


def _side_lit_error(sigma, tol, light, ball=None, skip=None, textured=False, h=0.002,
                    edge=_SIDE["edge"], far=None, exact_rays=True):
    """The render's RGB error (RMSE over the mean, the pixels of mask skip left out) against
    _side_lit_sphere_truth (textured: of the textured sphere, edge: of that edge, far: with
    that second sphere; the truth in steps of h); exact_rays: the render must have taken
    exact shadow rays."""
    res = render_scene(_side_lit_sphere(sigma, tol, light, ball, textured=textured, edge=edge,
                                        far=far))
    assert res.stats["exact_shadow_rays"] > 0 or not exact_rays
    truth = _side_lit_sphere_truth_alpha(sigma, light, ball, textured=textured, h=h,
                                         edge=edge, far=far)[0]
    got = rgb_of(res)
    assert truth.max() > 0.1 and (truth > 0).sum() > 300
    keep = np.ones(len(truth), dtype=bool) if skip is None else ~skip
    return np.sqrt(np.mean((got[keep] - truth[keep, None]) ** 2)) / truth.mean()


@pytest.mark.parametrize("sigma,tol", [(200.0, 0.1), (200.0, 0.01), (20.0, 0.01), (20.0, 0.003),
                                       (20.0, 0.0015)])
def test_dense_side_lit_sphere_within_the_tolerance(sigma, tol):
    """A dense soft-edged sphere (edge 0.3 in F: a band 0.15 deep) lit from the side by a sun
    and a sky (ambient 0.2), seen across its terminator.  Truth: brute-force single scattering
    (_side_lit_sphere_truth).  The image (RGB, RMSE over the mean) must be within the render
    tolerance.  It erred, at (sigma, tolerance) (200, 0.1) / (200, 0.01) / (20, 0.01) / (20,
    0.003): 12.7 / 5.6 / 1.7 / 0.64 %, from three causes: the light grid cannot follow the
    light across the terminator (the lookups it crosses now take the exact optical depth along
    their shadow rays, LightRig.exact), the extinction ramping up across a step of the band
    weights the light toward the step's far end (zscan.decay_factor_ramp), and a step holding an
    optical depth of 4 (tolerance 0.1) lets the light decay faster than one exponential follows
    (at most 2 now).  At (20, 0.0015) it erred 0.55 %, more than at 0.003: the finer grid of the
    finer tolerance had turned the exact rays off (a medium now counts as dense at the grid's
    coarsest spacing)."""
    assert _side_lit_error(sigma, tol, "sun") <= tol


# a second sphere 150 units toward the sun, 0.7 up: its shadow's soft edge across the upper
# half of the side-lit sphere (out of the camera's view, behind it)
_FAR = tuple((-150.0 * _SIDE_SUN + np.array([0.0, 0.0, 0.7])).tolist()) + (1.0,)


@pytest.mark.parametrize("sigma,tol", [(4.0, 0.01), (20.0, 0.01)])
def test_a_cloud_far_toward_the_sun_shadows_the_side_lit_sphere(sigma, tol, monkeypatch):
    """Clouds far apart get light grids of their own (lighting.volume_clusters), each spaced
    for its box, their optical depths summed at every lookup.  The side-lit sphere half in the
    shadow of a second one 150 units toward the sun (optical depth 1.7 through its middle):
    within the tolerance of brute force with that sphere's optical depth in closed form (0.40x,
    0.47x).  One grid over the box of both (as before) spread its nodes over the air between
    them: 3.54x and 1.64x the tolerance (asserted: the truth tells them apart; 40 units apart
    0.74x and 0.68x)."""
    from fclouds import lighting
    assert lighting.volume_clusters([([-1.0] * 3, [1.0] * 3),
                                     (np.array(_FAR[:3]) - 1.0, np.array(_FAR[:3]) + 1.0)])
    assert _side_lit_error(sigma, tol, "sun", far=_FAR, exact_rays=sigma > 4) <= tol
    monkeypatch.setattr(lighting, "MAX_CLUSTERS", 1)
    assert _side_lit_error(sigma, tol, "sun", far=_FAR, exact_rays=sigma > 4) > 1.5 * tol


@pytest.mark.parametrize("distance", [6.0, 150.0])
def test_a_dense_cloud_shadow_edge_across_the_side_lit_sphere(distance):
    """A dense sphere (sigma 50) toward the sun, 6 units away (one light grid for both) or 150
    (a grid each), its shadow's edge across the side-lit sphere of sigma 20: within the
    tolerance (0.01) of brute force with that sphere's optical depth in closed form.  The
    camera steps either side of the edge take their light at 16 points across each
    (renderer._shadow_edges), as at an opaque object's shadow, where the other volume's optical
    depth toward the light differs by more than ln 2 between two samples: without, 1.37x /
    1.34x the tolerance (the exact shadow rays at the edge's lookups changed nothing: the
    midpoint sample stood for a step the edge crosses); now 0.44x / 0.43x."""
    far = tuple((-distance * _SIDE_SUN + np.array([0.0, 0.0, 0.7])).tolist()) + (50.0,)
    assert _side_lit_error(20.0, 0.01, "sun", far=far, exact_rays=False) <= 0.01


@pytest.mark.parametrize("sigma,tol", [(4.0, 3e-4), (20.0, 3e-4), (200.0, 1e-3), (200.0, 3e-4)])
def test_a_side_lit_sphere_at_a_fine_tolerance_is_within_it(sigma, tol):
    """Below render tolerance 1e-3 the light grids refine no further (light tolerance 0.01, 6e6
    nodes), so at finer tolerances their interpolation is the error's floor: the side-lit
    sphere of sigma 4 (not dense: no exact shadow rays of its own) erred 1.86x its tolerance of
    3e-4 on the grid alone.  There, lookups whose columns' transmittances spread by more than
    the tolerance take exact shadow rays (renderer.FINE_EXACT_TOL, FINE_EXACT_SPREAD; 10x in a
    thin textured medium): with 10x 0.75x; the dense sphere of sigma 20 2.19x with 30x, 0.91x
    with 10x, 0.82x with 1x; sigma 200 at 1e-3 1.13x with 10x, 0.87x with 3x, 0.47x with 1x; at
    3e-4 2.61x / 1.18x / 0.81x.  Truth: the brute force of _side_lit_sphere_truth (at steps h and h / 2 it
    agrees to 2e-6 / 9e-6 at sigma 4 and 20; steps of h / 2 agree to 1e-4 at sigma 200)."""
    assert _side_lit_error(sigma, tol, "sun") <= tol


@pytest.mark.parametrize("sigma", [200.0, 20.0])
def test_lit_early_termination_leaves_out_at_most_epsilon(sigma):
    """The dense side-lit sphere with the rays stopped once their transmittance is below epsilon
    against the same render never stopping them (epsilon 0): what is left out lies behind an
    opacity of 1 - epsilon, so no pixel's colour moves by more than epsilon times the brightest
    source (albedo times the sun's isotropic in-scatter plus the sky) and its alpha by no more
    than epsilon (the background is black)."""
    def render(eps):
        d = _side_lit_sphere(sigma, 0.01)
        d["render"] = dict(d["render"], transmittance_epsilon=eps)
        return render_scene(validate(d))

    never = render(0.0)
    brightest = _SIDE["albedo"] * (_SIDE["E"] / (4.0 * math.pi) + _SIDE["amb"])
    for eps in (0.01, 0.05):
        early = render(eps)
        assert early.stats["terminated_rays"] > 300
        assert np.abs(early.rgba[..., :3] - never.rgba[..., :3]).max() <= eps * brightest
        assert np.abs(early.rgba[..., 3] - never.rgba[..., 3]).max() <= eps


@pytest.mark.parametrize("sigma,tol,h", [(200.0, 0.01, 0.002), (200.0, 0.003, 0.002),
                                         (20.0, 0.003, 0.004)])
def test_dense_textured_side_lit_sphere_within_the_tolerance(sigma, tol, h):
    """The dense side-lit sphere of the test above with a noise texture on its density (cells
    of 1/8, optically thick at their own scale).  No line integral holds through a texture, so
    the lookups the light's silhouette crosses march their shadow rays near the point and read
    the grid beyond (lighting.marched_optical_depth).  Truth: the brute force, the texture
    sampled as the renderer defines it, steps of h (halving them changes it by < 0.01 %).  With
    the grid alone it erred 1.73 / 0.80 / 0.66 % at (sigma, tolerance) (200, 0.01) / (200,
    0.003) / (20, 0.003)."""
    assert _side_lit_error(sigma, tol, "sun", textured=True, h=h) <= tol


@pytest.mark.parametrize("sigma,tol", [(4.0, 1e-3), (4.0, 3e-4), (20.0, 3e-4)])
def test_a_textured_side_lit_sphere_at_a_fine_tolerance_is_within_it(sigma, tol):
    """The textured side-lit sphere at tolerances where the light grid (refining no further
    below render tolerance 1e-3) cannot follow the texture's shadows between its columns: on
    the grid alone the sphere of sigma 4 (not dense: no exact shadow rays of its own) erred
    1.04x its tolerance of 1e-3 and 3.35x that of 3e-4.  Below renderer.FINE_EXACT_TOL_TEXTURED
    the lookups whose columns spread take marched shadow rays, in steps shrinking with the
    tolerance below EXACT_MARCH_TOL: 0.36x / 0.48x, and the sphere of sigma 20 at 3e-4 0.70x
    (0.95x with the marched steps of coarser tolerances).  Truth: the brute force of
    _side_lit_sphere_truth_alpha with the texture (steps of 0.002; 0.001 changes the errors by
    < 1 % of the tolerance)."""
    assert _side_lit_error(sigma, tol, "sun", textured=True) <= tol


_BUMPY = dict(sun=(0.8, 0.35, -0.5), E=3.0, amb=0.2, albedo=0.9)


def _bumpy_cloud(tol, n=60, radii=(0.18, 0.3), lift=None, px=32):
    """A small core (0.5 x 0.4 x 0.3) and n bulges of radius radii[0]-radii[1] through
    2 x 1.6 x 1.2 (sigma 4, soft edge 0.25), lit from the side by a sun and a sky, px x px
    pixels over black.  The bulges' amplitude: -2 (those near the core bend its surface, the
    others are faint), or with lift -(q_c + lift), q_c the core's quadric at the bulge's centre
    where it is outside the core (each bulge lifts F there to -lift: a puff of its own where it
    stands apart, as in the benchmark's cloud of 1000 bulges)."""
    rng = np.random.default_rng(11)
    c = rng.uniform(-1, 1, (4 * n, 3))
    c = c[np.sum(c * c, axis=1) <= 1.0][:n] * np.array([1.0, 0.8, 0.6])
    r = rng.uniform(radii[0], radii[1], n)
    amp = np.full(n, 2.0) if lift is None else \
        np.maximum(np.sum((c / np.array([0.5, 0.4, 0.3])) ** 2, axis=1) - 1.0, 0.0) + lift
    cam = {"type": "perspective", "fov_y_deg": 36.0, "width": px, "height": px,
           "matrix_world": look_at((0.6, -4.0, 0.8), (0, 0, 0)), "near": 0.1, "far": 100.0}
    obj = {"primitive": {"type": "ellipsoid", "radii": [0.5, 0.4, 0.3]},
           "perturbations": [{"center": c[i].tolist(), "radii": [float(r[i])] * 3,
                              "amplitude": -float(amp[i])} for i in range(n)],
           "material": {"type": "volume", "density": 4.0, "edge": 0.25,
                        "albedo": [_BUMPY["albedo"]] * 3, "phase_g": 0.0}}
    sun = np.array(_BUMPY["sun"]) / np.linalg.norm(_BUMPY["sun"])
    lights = [{"type": "sun", "direction": sun.tolist(), "irradiance": _BUMPY["E"]},
              {"type": "ambient", "color": [_BUMPY["amb"]] * 3}]
    return validate(make(cam, [obj], lights,
                         render={"tolerance": tol, "transmittance_epsilon": 1e-4}))


@functools.lru_cache(maxsize=None)
def _bumpy_cloud_truth(h=0.001, **cloud):
    """Radiance per pixel of _bumpy_cloud(**cloud): midpoint steps h along each camera ray
    through the object's box, the density from the test's own F (reference.sigma_world), each
    sample's sun by the optical depth of its shadow ray in 64 steps (zscan.line_optical_depth,
    itself held to brute force by tests/test_zscan.py; 2.7e-6 rms in transmittance on a cloud of
    1000 such bulges), Richardson-extrapolated from 2h and h (h = 0.001: those two differ by
    9e-5 of the mean, the extrapolation from them by 3e-5 from h = 0.001; for the puffs of
    radius 0.25-0.4 by 1.0e-4 and 3.3e-5)."""
    from reference import sigma_world
    from fclouds import zscan
    from fclouds.objects import compile_scene
    from fclouds.quadrics import box_span
    scene = _bumpy_cloud(1e-3, **cloud)
    obj = compile_scene(scene).objects[0]
    sun = np.array(_BUMPY["sun"]) / np.linalg.norm(_BUMPY["sun"])
    o, d, _ = pixel_rays(scene["camera"])
    t0, t1 = box_span(o, d, *obj.world_box())

    def radiance(h):
        rad, tau = np.zeros(len(o)), np.zeros(len(o))
        for k in range(int(np.ceil(np.max(np.where(t1 > t0, t1 - t0, 0.0)) / h))):
            t = t0 + (k + 0.5) * h
            live = np.nonzero((t < t1) & (tau < 12.0))[0]
            p = o[live] + t[live, None] * d[live]
            sg = sigma_world(scene, p)
            live, p, sg = live[sg > 0], p[sg > 0], sg[sg > 0]
            ts = zscan.line_optical_depth(obj, p, np.broadcast_to(-sun, p.shape).copy(),
                                          np.full(len(p), np.inf), steps=64)
            S = _BUMPY["amb"] + _BUMPY["E"] / (4.0 * math.pi) * np.exp(-ts)
            rad[live] += np.exp(-tau[live]) * -np.expm1(-sg * h) * _BUMPY["albedo"] * S
            tau[live] += sg * h
        return rad
    return (4.0 * radiance(h) - radiance(2.0 * h)) / 3.0


def _bumpy_cloud_error(tol, h=0.001, stats=None, **cloud):
    """The render of _bumpy_cloud(tol, **cloud) against _bumpy_cloud_truth (its step h): RGB,
    RMSE over the mean (the truth checked to hold a cloud first); stats (a dict): the render's."""
    res = render_scene(_bumpy_cloud(tol, **cloud))
    truth = _bumpy_cloud_truth(h, **cloud)
    assert truth.max() > 0.2 and (truth > 0).sum() > 0.15 * truth.size
    if stats is not None:
        stats.update(res.stats)
    return np.sqrt(np.mean((rgb_of(res) - truth[:, None]) ** 2)) / truth.mean()


@pytest.mark.parametrize("tol", [1e-3, 3e-4, 1e-4])
def test_a_cloud_of_small_bulges_at_a_fine_tolerance_is_within_it(tol):
    """Where the light enters the cloud its lookups read the entry tables, which interpolate
    the entry surface between their columns (second differences included): over a surface that
    bends within a cell, 60 bulges of radius 0.18-0.3, that interpolation is off by more than
    the columns' spread shows.  The image (RGB, RMSE over the mean, against _bumpy_cloud_truth)
    erred 2.34x / 7.3x / 22x its tolerances of 1e-3 / 3e-4 / 1e-4, stuck at 2.2e-3: those
    lookups' spread said 0, so no tolerance sent them along their shadow rays.  Their spread
    now includes what the entry's curvature correction moves tau by (lighting._Grid.
    _fine_lookup): 0.78x / 0.76x / 0.84x."""
    assert _bumpy_cloud_error(tol) <= tol


_PUFFS = dict(radii=(0.25, 0.4), lift=1.5)


@pytest.mark.parametrize("tol", [0.1, 0.03, 0.01, 3e-3, 1e-3, 3e-4])
def test_a_cloud_of_separate_puffs_is_within_the_tolerance(tol):
    """60 bulges of radius 0.25-0.4 each lifting F to -1.5 at its centre: where they stand apart
    (about half of them, objects.puff_fraction) each is a puff of about a third of its radius,
    its surface far sharper than a light-grid cell, and the puffs shadow one another.  The image
    (RGB, RMSE over the mean, against _bumpy_cloud_truth) erred 1.40x / 1.40x / 1.99x / 1.47x /
    1.45x / 1.03x its tolerances of 0.1 / 0.03 / 0.01 / 3e-3 / 1e-3 / 3e-4: the grid blurs the
    puffs' shadows' edges across a cell (no exact shadow rays above renderer.FINE_EXACT_TOL for
    a medium neither dense nor hard-edged), and the camera's steps were sized by the bulges'
    supports.  Now a cloud of puffs takes exact shadow rays where the lookups' columns spread
    (renderer._puffy) and steps sized by the puffs' radius (objects.
    perturbation_size), and where a step holds a band sharper than itself its light is taken
    within the medium's part (_Renderer._sharp_crossings): 0.43x / 0.60x / 0.54x / 0.37x /
    0.47x / 0.72x."""
    assert _bumpy_cloud_error(tol, **_PUFFS) <= tol


_LUMPS = dict(radii=(0.4, 0.6), lift=1.5)


@pytest.mark.parametrize("tol", [3e-3, 1e-3])
def test_a_cloud_of_sharp_lumps_at_a_fine_tolerance_is_within_it(tol):
    """60 bulges of radius 0.4-0.6 lifting F to -1.5 at their centres merge into lumps (few of
    them puffs of their own) whose surfaces are far sharper than a step: F falls by ~1.5 within
    a tenth of the radius, the soft edge's band (0.25) is crossed in a fraction of a step.  The
    step's light, taken at its midpoint, came from the air before the lump or deep inside it:
    1.66x / 2.05x its tolerances of 3e-3 / 1e-3 (exact shadow rays on).  Now such a step's light
    is taken within the medium's part, and at depths through it where the medium is entered
    (_Renderer._sharp_crossings, _entry_light): 0.63x / 0.87x (0.78x / 1.00x without the
    depths)."""
    assert _bumpy_cloud_error(tol, **_LUMPS) <= tol


@pytest.mark.parametrize("tol", [0.03, 0.01])
def test_a_cloud_of_sharp_lumps_at_coarse_and_default_tolerances_is_within_it(tol):
    """The lumps above at tolerances 0.03 and 0.01: where one lump's shadow falls on another's
    lit face the light grid reads light or shadow a cell off, a few pixels far too dark or
    bright (a tenth of the pixels held 96 % of the squared error): 1.48x / 2.33x on the grid
    alone.  A medium whose soft band is thinner than a grid cell, its shadow rays carrying few
    perturbations (renderer._sharp_shadows), now takes exact shadow rays where its lookups'
    columns spread: 0.73x / 0.70x."""
    assert _bumpy_cloud_error(tol, **_LUMPS) <= tol


_MANY_LUMPS = dict(n=400, radii=(0.25, 0.4), lift=1.5, px=24)


@pytest.mark.parametrize("tol", [0.03, 0.01])
def test_a_dim_image_of_many_sharp_lumps_is_within_the_tolerance(tol):
    """400 bulges of radius 0.25-0.4 merge into lumps of sharp surface (their band 0.004 across
    against light-grid cells of 0.058) whose shadow rays would carry 36 perturbations each, more
    than renderer.SHARP_EXACT_PERTS: over a sky they keep the grid (as the benchmark's cloud of
    1000 bulges does, within its tolerance there).  Over black (Q 2.6: the tolerance held at
    0.0212 / 0.00707) the grid's error weighs Q times more against the image's mean: 1.02x /
    1.39x the tolerances on the grid alone.  A dim image's sharp media now take exact shadow
    rays where their lookups spread, whatever they cost: 0.48x / 0.66x.  Truth:
    _bumpy_cloud_truth from h = 0.002 (from 0.001 it differs by 2.8e-4 of the mean)."""
    st = {}
    assert _bumpy_cloud_error(tol, 0.002, stats=st, **_MANY_LUMPS) <= tol
    assert st["brightness_q"] > 2.0 and st["exact_shadow_rays"] > 0
    # over a sky (an image bright enough for its tolerance) the cloud keeps the grid
    bright = _bumpy_cloud(tol, **_MANY_LUMPS)
    bright["background"] = [0.5, 0.6, 0.8]
    res = render_scene(bright)
    assert res.stats["tolerance_used"] == tol and res.stats.get("exact_shadow_rays", 0) == 0


def _compiled_sphere(R, perts, scale=1.0, edge=0.25):
    """objects.CompiledObject of a sphere of radius R (density 1, soft edge edge) with the
    perturbations perts, scaled by scale in the world."""
    from fclouds.objects import compile_scene
    cam = {"type": "perspective", "fov_y_deg": 40.0, "width": 4, "height": 4,
           "matrix_world": look_at((0, -6, 0), (0, 0, 0))}
    o = {"primitive": {"type": "ellipsoid", "radii": [R] * 3}, "perturbations": perts,
         "matrix_world": np.diag([scale, scale, scale, 1.0]).tolist(),
         "material": {"type": "volume", "density": 1.0, "edge": edge}}
    return compile_scene(validate(make(cam, [o], []))).objects[0]


def test_a_band_and_the_perturbations_a_shadow_ray_meets_are_measured():
    """objects.band_thickness and perturbations_per_chord against values worked out by hand.  A
    sphere of radius R, F = |x|^2 / R^2 - 1, edge w: in the band (R sqrt(1 - w) < |x| < R)
    edge / |grad F| = w R^2 / (2 |x|), whose median over the band's volume is at rho with rho^3
    = R^3 (1 + (1 - w)^(3/2)) / 2; scaled by 2 in the world, twice that.  Bulges of radius 0.5
    centred on the x axis 1.5 apart, the core's sphere the middle one's: a line along x that
    meets any of them meets all (their supports are the same cylinder's cross-section), a
    line along y one; five bulges about one centre: all five."""
    obj = _compiled_sphere

    for R, w, scale in [(1.0, 0.25, 1.0), (0.6, 0.1, 2.0)]:
        rho = R * ((1.0 + (1.0 - w) ** 1.5) / 2.0) ** (1.0 / 3.0)
        assert obj(R, [], scale, w).band_thickness() == pytest.approx(
            scale * w * R * R / (2.0 * rho), rel=0.01)
    assert obj(1.0, [], edge=0.0).band_thickness() == math.inf
    row = [{"center": [1.5 * k, 0.0, 0.0], "radii": [0.5] * 3, "amplitude": -2.0}
           for k in (-2, -1, 0, 1, 2)]
    o = obj(0.5, row)
    assert o.perturbations_per_chord((1.0, 0.0, 0.0)) == pytest.approx(5.0)
    assert o.perturbations_per_chord((0.0, -1.0, 0.0)) == pytest.approx(1.0)
    same = [{"center": [0.0, 0.0, 0.0], "radii": [0.5] * 3, "amplitude": -a} for a in (1, 2, 3, 4, 5)]
    assert obj(0.5, same).perturbations_per_chord((0.3, -0.5, 0.8)) == pytest.approx(5.0)


def test_puffs_are_told_from_bulges_in_the_medium_and_faint_ones():
    """objects.puff_fraction and perturbation_size against puffs' radii worked out by hand: a
    bulge of amplitude -a (support radius r, Q = 1 - |x - c|^2 / r^2) standing in air where the
    core's quadric is q makes medium where q - a (1 - d^2 / r^2)^3 <= 0, i.e. within d = r
    sqrt(1 - (q / a)^(1/3)) of its centre; a bulge too faint to reach medium (a < q) and one
    inside the core's medium are no puffs, their size their support's."""
    def obj(perts):
        return _compiled_sphere(1.0, perts, edge=0.1)

    def bulge(c, r, a):
        return {"center": list(c), "radii": [r] * 3, "amplitude": -a}
    # the unit sphere's quadric |x|^2 - 1 is 3 two units from its centre
    apart = [bulge((2, 0, 0), 0.5, 4.0), bulge((0, 2, 0), 0.5, 6.0), bulge((0, 0, 2), 0.4, 4.0)]
    radius = [0.5 * math.sqrt(1 - (3 / 4) ** (1 / 3)), 0.5 * math.sqrt(1 - (3 / 6) ** (1 / 3)),
              0.4 * math.sqrt(1 - (3 / 4) ** (1 / 3))]
    o = obj(apart)
    assert o.puff_fraction() == 1.0
    assert o.perturbation_size() == pytest.approx(np.median(radius), rel=1e-7)
    inner, faint = bulge((0, 0, 0), 0.3, 4.0), bulge((-2, 0, 0), 0.6, 2.0)
    o = obj([inner, faint] + apart)
    assert o.puff_fraction() == pytest.approx(0.6)
    assert o.perturbation_size(puffs=True) == pytest.approx(np.median(radius), rel=1e-7)
    assert o.perturbation_size() == pytest.approx(np.median(radius + [0.3, 0.6]), rel=1e-7)
    o = obj([inner, faint])
    assert o.puff_fraction() == 0.0 and o.perturbation_size() == pytest.approx(0.45)


def test_hard_edged_side_lit_sphere_within_the_tolerance():
    """The side-lit sphere (sigma 4, sun and sky) with a hard edge: its surface puts a kink in
    the light grid's optical depth along every column that crosses it, which trilinear
    interpolation follows only to first order in the grid's spacing: it erred 1.42 % at
    tolerance 0.01 (0.36 % with a 16x finer light tolerance, steps 4x shorter changed nothing).
    Now a hard-edged medium's lookups the surface crosses (their columns' transmittances
    spread) take exact shadow rays, as a dense one's do (0.80 % against the truth below), and
    the light of the step the surface is entered in is taken at several depths
    (_Renderer._entry_light: 0.39 %).  Truth: the brute force (steps of 0.002, the shadow rays'
    optical depth exact; 0.001 changes it by < 0.01 %)."""
    assert _side_lit_error(4.0, 0.01, "sun", edge=0.0) <= 0.01


@pytest.mark.parametrize("sigma,tol,light", [(20.0, 0.01, "sun"), (20.0, 0.003, "sun"),
                                             (200.0, 0.01, "sun"), (200.0, 0.003, "sun"),
                                             (200.0, 0.01, "point")])
def test_dense_hard_edged_side_lit_sphere_within_the_tolerance(sigma, tol, light):
    """The side-lit hard-edged sphere, dense.  Below the lit surface the light falls fastest
    right under it -- as the square root of the depth where the sun grazes it, near the
    terminator -- and the camera sees only a few 1 / sigma into it: the step's midpoint and
    an exponential fit between neighbouring samples left the image up to 10 % too dark there;
    now the step the surface is entered in (and the next, where that holds little) takes the
    light at 4 depths of equal opacity shares (_Renderer._entry_light).  The light grid's entry
    tables interpolate the surface's entry between columns, wrong by more than a cell near it
    where the light grazes it; such lookups now take exact shadow rays too (the grids'
    entry_exact_cells, for hard-edged media).  It erred 3.77 / 1.73 / 6.25 / 3.99 % at (sigma,
    tolerance) (20, 0.01) / (20, 0.003) / (200, 0.01) / (200, 0.003) with the sun; with the
    entry light alone 1.1 % at (20, 0.01).  Truth: the brute force (steps of 0.002, the
    first 16 cut in 8, the shadow rays' optical depth exact: test below)."""
    assert _side_lit_error(sigma, tol, light, edge=0.0) <= tol


@pytest.mark.parametrize("sigma,tol,h", [(20.0, 0.01, 0.004), (200.0, 0.01, 0.002),
                                         (200.0, 0.003, 0.002), (20.0, 0.001, 0.004)])
def test_dense_textured_hard_edged_side_lit_sphere_within_the_tolerance(sigma, tol, h):
    """The hard-edged side-lit sphere with the noise texture on its density: the entry step's
    light at 4 depths and the untrusted entry-table lookups on (marched) shadow rays hold it
    too.  It erred 1.21 / 2.33 / 1.01 % at (sigma, tolerance) (20, 0.01) / (200, 0.01) /
    (200, 0.003) before; at (20, 0.001) 0.13 % until textured media took marched shadow rays
    at fine tolerances (renderer.FINE_EXACT_TOL_TEXTURED): 0.090 %.  Truth: the brute force,
    its camera steps cut near the surface and each shadow ray's last step ending at it
    (halving h changes it by 0.019 % at sigma 20, 0.037 % at sigma 200; the error at (20,
    0.001) by 0.4 % of itself)."""
    assert _side_lit_error(sigma, tol, "sun", textured=True, h=h, edge=0.0) <= tol


def test_hard_edged_sphere_truth_converges():
    """The brute force the hard-edged tests are held to: at sigma 200 (the hardest: the light's
    fall under the surface is steepest) halving its steps changes it by less than 0.1 % (RMSE
    over the mean), while the tests' tolerances go down to 0.3 %."""
    a = _side_lit_sphere_truth_alpha(200.0, "sun", None, h=0.002, edge=0.0)[0]
    b = _side_lit_sphere_truth_alpha(200.0, "sun", None, h=0.001, edge=0.0)[0]
    assert a.max() > 0.1
    assert np.sqrt(np.mean((a - b) ** 2)) / b.mean() < 1e-3


@pytest.mark.parametrize("tol", [0.01, 0.003])
def test_dim_image_within_the_tolerance(tol):
    """A thin (sigma 4) soft-edged sphere lit from the side by a sun alone over black: a dim
    image, its mean 0.15 of the radiance a fully lit sample scatters (what the renderer's
    budgets are set in), where the benchmark's scenes over their sky are at 0.6.  The image's
    error relative to its mean grows as it dims (brightness.py: with Q = R rms(alpha) / mean,
    3.9 here); it erred 1.7 % / 0.63 % at tolerance 0.01 / 0.003 (0.88 % / 0.26 % now) before
    the renderer measured Q in a pre-pass and rendered at tolerance x 2 / Q.  Truth: brute-force
    single scattering
    (_side_lit_sphere_truth).  Within the tolerance, the pre-pass's Q within 10 % of the
    truth's, and the tolerance used finer than the one asked for."""
    from fclouds import brightness
    res = render_scene(_side_lit_sphere(4.0, tol, amb=0.0))
    truth, alpha = _side_lit_sphere_truth_alpha(4.0, amb=0.0)
    assert truth.max() > 0.1 and (alpha > 0.5).sum() > 300
    q_truth = (_SIDE["albedo"] * _SIDE["E"] / (4.0 * math.pi)) * np.sqrt(np.mean(alpha ** 2)) \
        / truth.mean()
    assert q_truth > 1.5 * brightness.Q_MAX
    assert abs(res.stats["brightness_q"] / q_truth - 1.0) < 0.1
    assert res.stats["tolerance"] == tol and res.stats["tolerance_used"] < tol
    got = rgb_of(res)
    err = np.sqrt(np.mean((got - truth[:, None]) ** 2)) / truth.mean()
    assert err <= tol


def test_bright_background_keeps_the_tolerance():
    """The same sphere with its sky over a bright background, opaque and as a transparent film
    (measured as composited over the background: what it is seen as): a ray grid of the
    background alone bounds the image's brightness (brightness.background_estimate), so there
    is no pre-pass and the tolerance stands; and the transparent image composited over the
    background is the opaque one (to float round-off)."""
    bg = [0.5, 0.6, 0.8]
    out = []
    for transparent in (False, True):
        res = render_scene(_side_lit_sphere(4.0, 0.01, background=bg, film_transparent=transparent))
        assert res.stats["brightness_q"] is None and res.stats["prepass_seconds"] == 0.0
        assert res.stats["tolerance_used"] == 0.01
        out.append(res.rgba.astype(np.float64))
    over = out[1][..., :3] + (1.0 - out[1][..., 3:]) * np.array(bg)
    assert np.abs(over - out[0][..., :3]).max() < 1e-5


@pytest.mark.parametrize("sigma,tol", [(200.0, 0.01), (200.0, 0.003), (20.0, 0.003)])
def test_dense_sphere_lit_by_a_point_light_within_the_tolerance(sigma, tol):
    """The same sphere lit from the side by a point light (4 units from its centre, power 400)
    and the sky: within the render tolerance of brute force.  Before its shadow lookups took
    exact optical depths where the light's silhouette crosses their cells (as the sun's do) it
    erred 2.5 / 0.77 / 0.34 % at (200, 0.01) / (200, 0.003) / (20, 0.003)."""
    assert _side_lit_error(sigma, tol, "point") <= tol


def test_point_light_inside_a_dense_medium():
    """A point light at the centre of the dense sphere (sigma 200: at least 170 optical depths
    to its surface, exp(-170) of its light escapes): the render completes (the light grids'
    entry tables used to fail with an IndexError when no column enters the medium from outside)
    and is what the sky alone gives, albedo * ambient * (1 - T) per pixel with T the camera
    ray's transmittance (midpoint rule, steps of 1e-4), within the tolerance; and a light just
    inside the sphere's soft band lights it: finite, brighter than that."""
    tol = 0.01
    scene = _side_lit_sphere(200.0, tol, "point")
    scene["lights"][0]["position"] = [0.0, 0.0, 0.0]
    got = rgb_of(render_scene(validate(scene)))
    o, d, _ = pixel_rays(scene["camera"])
    t0, t1 = _sphere_chord(o, d)
    tau = np.zeros(len(o))
    h = 1e-4
    for i in np.nonzero(np.isfinite(t0))[0]:
        p = o[i] + (np.arange(t0[i], t1[i], h) + 0.5 * h)[:, None] * d[i]
        tau[i] = (200.0 * np.clip((1.0 - (p * p).sum(axis=1)) / _SIDE["edge"], 0.0, 1.0)).sum() * h
    want = _SIDE["albedo"] * _SIDE["amb"] * -np.expm1(-tau)
    assert want.max() > 0.1
    err = np.sqrt(np.mean((got - want[:, None]) ** 2)) / want.mean()
    assert err <= tol
    scene["lights"][0]["position"] = [0.0, -0.95, 0.0]
    near = rgb_of(render_scene(validate(scene)))
    assert np.all(np.isfinite(near)) and near.min() >= 0 and near.sum() > 2 * want.sum()


@pytest.mark.parametrize("sigma,tol", [(200.0, 0.01), (20.0, 0.01), (20.0, 0.003)])
def test_dense_sphere_shadowed_by_an_opaque_ball_within_the_tolerance(sigma, tol):
    """The sun-lit sphere with an opaque ball (radius 0.55, outside the view and outside the
    sphere's box) between the sun and the upper part of its lit side: within the tolerance of
    brute force (its shadow rays stop at the ball), the ball's shadow's edge included (the
    pixels where the truth with a ball 0.05 smaller and 0.05 larger differ).  Before, the light
    grids, which sample opaque objects inside the volumes' box only, left the ball's shadow out
    (25 / 24 % off away from the edge), and exact shadow rays were off in scenes with opaque
    objects; then the edge, a step function of the light along the camera rays inside a dense
    medium, erred 0.60 / 1.5 / 0.84 % at (sigma, tolerance) (200, 0.01) / (20, 0.01) / (20,
    0.003): a step's one light sample stood for all of it, lit or shadowed (now the steps either
    side of such an edge take the light at 4 points across them, _Renderer._shadow_edges)."""
    r = _SIDE_BALL["radius"]
    edge = np.abs(_side_lit_sphere_truth(sigma, "sun", r - 0.05)
                  - _side_lit_sphere_truth(sigma, "sun", r + 0.05)) > 1e-3
    assert 10 < edge.sum() < 100
    shade = _side_lit_sphere_truth(sigma, "sun", r) < 0.9 * _side_lit_sphere_truth(sigma, "sun")
    assert (shade & ~edge).sum() >= 20                   # the ball's shadow, away from its edge
    assert _side_lit_error(sigma, tol, "sun", r) <= tol


# -------------------------------------------------------------------------------------------------
# 5. point light

@pytest.mark.parametrize("radius", [0.0, 0.5])
def test_point_light_on_a_diffuse_surface(radius):
    """Diffuse-only phong ground under a point light, seen straight down: radiance
    diffuse colour I cos / (pi (d^2 + r^2)), I = P / (4 pi) (docs/lighting.md; r = 0 is I/d^2)."""
    col, kd, P, Lp = np.array([0.8, 0.6, 0.3]), 0.7, 500.0, np.array([0.4, -0.3, 1.5])
    cam = {"type": "orthographic", "ortho_height": 4.0, "width": 24, "height": 18,
           "matrix_world": look_at((0, 0, 10), (0, 0, 0), (0, 1, 0)), "near": 0.0, "far": 100.0}
    mat = {"type": "surface", "color": col.tolist(), "shading": "phong", "ambient": 0.0,
           "diffuse": kd, "specular": 0.0}
    scene = validate(make(cam, [ground_plane(mat, z_top=1.0, half=10.0)],
                          [{"type": "point", "position": Lp.tolist(), "power": P, "radius": radius}]))
    res = render_scene(scene)
    o, d, _ = pixel_rays(scene["camera"])
    X = o - (o[:, 2] / d[:, 2])[:, None] * d
    v = Lp - X
    dist = np.linalg.norm(v, axis=1)
    cos = v[:, 2] / dist
    want = kd * col * (P / (4 * math.pi) / (dist ** 2 + radius ** 2) * cos / math.pi)[:, None]
    assert np.abs(rgb_of(res) / want - 1).max() <= 1e-5


def test_point_lit_volume_matches_single_scattering_march():
    """A homogeneous ellipsoid (sigma 0.6, albedo 0.8, g 0.3) lit by a point light outside it.
    Brute force per pixel: 2000 midpoint steps over the analytic chord, at each the light's
    attenuation exp(-sigma * chord of the segment light -> point) computed exactly (line /
    ellipsoid intersection), I/d^2 with I = P/(4 pi), HG phase.

    Tolerance: docs/lighting.md's point-light grid (max |dT| 0.028, RMS 0.0012 at the light
    tolerance 0.01 render_scene uses) plus the marching error: RMSE <= 1.5 % of the mean, max
    error <= 3 % of the brightest pixel."""
    R, sigma, g, alb = np.array([1.5, 1.0, 0.8]), 0.6, 0.3, 0.8
    Lp, P = np.array([2.2, -1.0, 1.4]), 800.0
    cam = {"type": "perspective", "fov_y_deg": 25.0, "width": 32, "height": 24,
           "matrix_world": look_at((0.5, -7, 1.5), (0, 0, 0)), "near": 0.01, "far": 100.0}
    cloud = {"primitive": {"type": "ellipsoid", "radii": R.tolist()},
             "material": {"type": "volume", "density": sigma, "albedo": [alb] * 3, "phase_g": g}}
    scene = validate(make(cam, [cloud], [{"type": "point", "position": Lp.tolist(), "power": P}]))
    res = render_scene(scene)
    o, d, _ = pixel_rays(scene["camera"])
    t0, t1 = ellipsoid_span(o, d, R)
    n = 2000
    h = (t1 - t0) / n
    L = np.zeros(len(o))
    I = P / (4 * math.pi)
    for k in range(n):
        X = o + (t0 + (k + 0.5) * h)[:, None] * d
        v = X - Lp
        dist = np.linalg.norm(v, axis=1)
        u = v / dist[:, None]
        a0, a1 = ellipsoid_span(np.broadcast_to(Lp, X.shape), u, R)
        chord = np.clip(np.minimum(a1, dist) - np.maximum(a0, 0), 0, None)
        S = I / dist ** 2 * hg(-(d * u).sum(1), g) * np.exp(-sigma * chord)
        L += alb * sigma * S * np.exp(-sigma * (k + 0.5) * h) * h
    got = rgb_of(res)[:, 0]
    hit = t1 > t0
    assert hit.sum() > 200
    assert math.sqrt(((got - L)[hit] ** 2).mean()) <= 0.015 * L[hit].mean()
    assert np.abs(got - L).max() <= 0.03 * L.max()


# -------------------------------------------------------------------------------------------------
# 6. shadows

SH_COL, SH_KD, SH_KA, SH_AMB, SH_E = np.array([0.8, 0.6, 0.3]), 0.7, 0.5, np.array([0.2, 0.3, 0.4]), 2.0
SH_SUN = np.array([0.8, 0.3, -1.0]) / np.linalg.norm([0.8, 0.3, -1.0])
SH_CAM = {"type": "orthographic", "ortho_height": 4.0, "width": 32, "height": 24,
          "matrix_world": look_at((0, 0, 10), (0, 0, 0), (0, 1, 0)), "near": 0.0, "far": 100.0}


def shadow_lights():
    return [{"type": "ambient", "color": SH_AMB.tolist()},
            {"type": "sun", "direction": SH_SUN.tolist(), "irradiance": SH_E}]


def phong_ground():
    return ground_plane({"type": "surface", "color": SH_COL.tolist(), "shading": "phong",
                         "ambient": SH_KA, "diffuse": SH_KD, "specular": 0.0}, half=10.0)


def ground_points(scene):
    o, d, _ = pixel_rays(scene["camera"])
    return o, d, o - (o[:, 2] / d[:, 2])[:, None] * d


@pytest.mark.parametrize("volume", [
    "none",
    "faint-elsewhere",
    "faint-around-the-sphere",
])
def test_opaque_sphere_shadows_the_ground(volume):
    """A flat-shaded opaque sphere between the sun and a diffuse phong ground: inside the analytic
    shadow (ground points whose ray toward the sun passes within the radius of the centre) the
    radiance is the ambient term ambient colour A only, outside it ambient + diffuse colour E
    cos / pi; pixels within 0.1 of the shadow's edge and pixels that see the sphere are skipped.
    ``volume`` adds an (invisible, sigma 1e-6) volume to the scene: none, a tiny one far away, or
    one enclosing the sphere."""
    C, Rs = np.array([-0.8, -0.1, 1.2]), 0.5
    ball = {"primitive": {"type": "ellipsoid", "radii": [Rs] * 3}, "matrix_world": translate(C),
            "material": flat([1, 1, 1])}
    objs = [phong_ground(), ball]
    if volume != "none":
        vc, vr = ((3, 3, 3), 0.1) if volume == "faint-elsewhere" else (C, 1.0)
        objs.append({"primitive": {"type": "ellipsoid", "radii": [vr] * 3},
                     "matrix_world": translate(vc), "material": {"type": "volume", "density": 1e-6}})
    scene = validate(make(SH_CAM, objs, shadow_lights()))
    res = render_scene(scene)
    o, d, X = ground_points(scene)
    w = C - X
    miss = np.linalg.norm(w + (-(w @ SH_SUN))[:, None] * SH_SUN, axis=1)   # centre to sun ray
    sees_ball = np.linalg.norm(np.cross(C - o, d), axis=1) < Rs + 0.05
    if volume == "faint-elsewhere":
        sees_ball |= np.linalg.norm(np.cross(np.array([3, 3, 3]) - o, d), axis=1) < 0.15
    shadow = (miss < Rs - 0.1) & ~sees_ball
    lit = (miss > Rs + 0.1) & ~sees_ball
    base = SH_KA * SH_COL * SH_AMB
    full = base + SH_KD * SH_COL * SH_E * (-SH_SUN[2]) / math.pi
    got = rgb_of(res)
    assert shadow.sum() >= 10 and lit.sum() > 500
    assert np.abs(got[lit] - full).max() <= 1e-5
    assert np.abs(got[shadow] - base).max() <= 1e-3


def test_cloud_shadow_on_the_ground_is_its_transmittance():
    """A dense homogeneous ellipsoid (sigma 1.5) between the sun and a diffuse phong ground: the
    ground's direct term is scaled by T = exp(-sigma * chord along the sun direction), the chord
    computed analytically; pixels whose view ray crosses the cloud are skipped.

    Tolerance (docs/lighting.md): each of the two hard-edge crossings of a sun ray errs by at
    most sigma0 h_along / 4 in optical depth (h_along = 1.5 x the reported grid spacing), so
    |dT| <= 2 sigma0 h_along / 4 (+ 0.002) away from the shadow's rim; on the rim (chord < 0.2,
    where the grid's trilinear lookup blurs the edge across a cell) the documented max |dT| of the
    sharpest shadow edges, 0.03."""
    C, R, sigma = np.array([-0.7, -0.2, 1.5]), np.array([0.9, 0.7, 0.5]), 1.5
    cloud = {"primitive": {"type": "ellipsoid", "radii": R.tolist()}, "matrix_world": translate(C),
             "material": {"type": "volume", "density": sigma}}
    scene = validate(make(SH_CAM, [phong_ground(), cloud], shadow_lights()))
    res = render_scene(scene)
    o, d, X = ground_points(scene)
    v0, v1 = ellipsoid_span(o, d, R, C)
    a0, a1 = ellipsoid_span(X, np.broadcast_to(-SH_SUN, X.shape), R, C)
    chord = a1 - a0
    T = np.exp(-sigma * chord)
    ok = v1 == v0
    base = SH_KA * SH_COL * SH_AMB
    direct = SH_KD * SH_COL * SH_E * (-SH_SUN[2]) / math.pi
    T_got = ((rgb_of(res) - base) / direct).mean(1)
    assert (ok & (chord > 0.5)).sum() >= 20 and T[ok & (chord > 0)].min() < 0.3
    rim = (chord > 0) & (chord < 0.2)
    bound = 2 * sigma * 1.5 * res.stats["light_grid_spacing"] / 4 + 0.002
    assert np.abs(T_got - T)[ok & ~rim].max() <= bound
    assert np.abs(T_got - T)[ok].max() <= 0.03


_GS_C = np.array([0.0, 0.0, 2.0])            # a dense soft-edged ball of radius 1 above the ground
_GS_CAM = {"type": "orthographic", "ortho_height": 6.0, "width": 48, "height": 48,
           "matrix_world": look_at((1.6, 0.6, 10), (1.6, 0.6, 0), (0, 1, 0)), "near": 0.0,
           "far": 100.0}
# the sky's (ambient occlusion's) shadow lies straight below the ball: seen from the side
_GS_CAM_SIDE = dict(_GS_CAM, matrix_world=look_at((4.0, 1.2, 4.5), (0.0, 0.0, 0.0), (0, 0, 1)))


def _ground_shadow_scene(sigma, tol, light):
    ball = {"primitive": {"type": "ellipsoid", "radii": [1.0] * 3}, "matrix_world": translate(_GS_C),
            "material": {"type": "volume", "density": sigma, "edge": 0.3, "albedo": [0.9] * 3}}
    lights = shadow_lights() if light == "sun" else \
        [{"type": "ambient", "color": SH_AMB.tolist(), "occlusion": True}]
    cam = _GS_CAM if light == "sun" else _GS_CAM_SIDE
    return validate(make(cam, [phong_ground(), ball], lights, render={"tolerance": tol}))


@pytest.mark.parametrize("light,sigma,tol", [("sun", 200.0, 0.01), ("sun", 20.0, 0.003),
                                             ("sky", 200.0, 0.01)])
def test_dense_volume_shadows_the_ground_within_the_tolerance(light, sigma, tol):
    """A dense soft-edged ball (edge 0.3 in F) above a diffuse phong ground, lit by the sun and
    an ambient light, or by an occluded sky alone (ambient occlusion: the sky straight above):
    on the ground pixels that do not see the ball, the radiance is ambient + diffuse E cos / pi T
    (sun) or ambient T (sky), T the ball's transmittance along the ray to the sun or straight
    up, integrated by the midpoint rule (steps of 5e-4).  Within the render tolerance (RMSE over
    the mean).  Surfaces see volumes through light grids, whose interpolation blurs a dense
    volume's shadow's edge over a cell: it erred 5.7 / 0.78 % (sun) at (200, 0.01) / (20, 0.003)
    and 5.1 % (sky) before the lookups its shadow's edge crosses took exact shadow rays."""
    scene = _ground_shadow_scene(sigma, tol, light)
    res = render_scene(scene)
    o, d, X = ground_points(scene)
    sees_ball = (np.linalg.norm(np.cross(_GS_C - o, d), axis=1) < 1.05) | (d[:, 2] >= 0)
    up = -SH_SUN if light == "sun" else np.array([0.0, 0.0, 1.0])
    q = X - _GS_C
    t_in, t_out = _sphere_chord(q, np.broadcast_to(up, q.shape))
    tau = np.zeros(len(X))
    h = 5e-4
    for i in np.nonzero(np.isfinite(t_in) & (t_out > 0))[0]:
        p = q[i] + (np.arange(max(t_in[i], 0.0), t_out[i], h) + 0.5 * h)[:, None] * up
        tau[i] = (sigma * np.clip((1.0 - (p * p).sum(axis=1)) / 0.3, 0.0, 1.0)).sum() * h
    T = np.exp(-tau)[:, None]
    if light == "sun":
        want = (SH_KA * SH_COL * SH_AMB)[None, :] \
            + (SH_KD * SH_COL * SH_E * (-SH_SUN[2]) / math.pi)[None, :] * T
    else:
        want = (SH_KA * SH_COL * SH_AMB)[None, :] * T
    keep = ~sees_ball
    shadow = keep & (tau > 5.0)
    assert keep.sum() > 1000 and shadow.sum() > 100
    got = rgb_of(res)
    err = np.sqrt(np.mean((got[keep] - want[keep]) ** 2)) / want[keep].mean()
    assert err <= tol


# -------------------------------------------------------------------------------------------------
# 7. albedo ramp over a grid texture

@pytest.mark.parametrize("mode", ["proportional", "inverse"])
def test_albedo_ramp_takes_the_colour_at_the_texture_value(tmp_path, mode):
    """A grid texture of constant value t = 0.4: density sigma0 t (or sigma0 (1 - t)), albedo =
    ramp(t) = (0.2, 0.8, 0) (the ramp's parameter is t in both modes); under white ambient light the
    radiance is albedo (1 - T), T = exp(-density chord)."""
    t = 0.4
    np.save(tmp_path / "t.npy", np.full((4, 4, 4), t))
    ramp = {"ramp": [[0.0, [1, 0, 0]], [0.5, [0, 1, 0]], [1.0, [0, 0, 1]]]}
    R, sigma0 = np.array([1.5, 1.0, 0.8]), 2.0
    cloud = {"primitive": {"type": "ellipsoid", "radii": R.tolist()},
             "material": {"type": "volume", "density": sigma0, "albedo": ramp, "texture_mode": mode,
                          "texture": {"type": "grid", "file": "t.npy", "size": [1, 1, 1]}}}
    cam = {"type": "perspective", "fov_y_deg": 35.0, "width": 24, "height": 18,
           "matrix_world": look_at((0.5, -6, 1), (0, 0, 0)), "near": 0.01, "far": 100.0}
    scene = validate(make(cam, [cloud], [{"type": "ambient", "color": [1, 1, 1]}]), base_dir=tmp_path)
    res = render_scene(scene, base_dir=tmp_path)
    o, d, _ = pixel_rays(scene["camera"])
    t0, t1 = ellipsoid_span(o, d, R)
    k = t if mode == "proportional" else 1 - t
    a = -np.expm1(-sigma0 * k * (t1 - t0))
    want = a[:, None] * np.array([0.2, 0.8, 0.0])
    assert (t1 > t0).sum() > 60
    assert np.abs(rgb_of(res) - want).max() <= 2e-3
    assert np.abs(res.rgba[..., 3].ravel() - a).max() <= 2e-3
