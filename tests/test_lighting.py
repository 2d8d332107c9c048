"""Phase functions, light transmittance grids, single scattering and surface shading."""

import math

import numpy as np
import pytest

from fclouds.lighting import LightRig, hg, phase, ramp_color

SUN = {"type": "sun", "direction": [0.0, 0.0, -1.0], "color": [1.0, 1.0, 1.0], "irradiance": 1.0, "angle": 0.0}


def _sphere_quad(fun, n=200001):
    mu = np.linspace(-1, 1, n)
    w = np.full(n, 2.0 / (n - 1))
    w[0] = w[-1] = 1.0 / (n - 1)
    return 2 * math.pi * np.sum(w * fun(mu))


@pytest.mark.parametrize("g", [-0.9, -0.3, 0.0, 0.2, 0.6, 0.85])
def test_hg_normalized_and_mean_cosine(g):
    assert _sphere_quad(lambda mu: hg(mu, g)) == pytest.approx(1.0, rel=1e-5)
    assert _sphere_quad(lambda mu: mu * hg(mu, g)) == pytest.approx(g, abs=1e-5)


def test_dual_lobe_phase():
    p = lambda mu: phase(mu, 0.8, -0.4, 0.3)  # noqa: E731
    assert _sphere_quad(p) == pytest.approx(1.0, rel=1e-5)
    assert _sphere_quad(lambda mu: mu * p(mu)) == pytest.approx(0.7 * 0.8 + 0.3 * -0.4, abs=1e-5)
    assert hg(1.0, 0.0) == pytest.approx(1 / (4 * math.pi))


def test_forward_scattering_convention():
    """g > 0: looking toward the sun (ray against the light's travel) is brighter."""
    rig = LightRig([SUN], None, None, {})
    up = np.array([[0.0, 0.0, 1.0]])      # camera ray travels up, toward the sun: forward scattering
    down = np.array([[0.0, 0.0, -1.0]])
    x = np.zeros((1, 3))
    assert rig.inscatter(x, up, 0.7)[0, 0] > 10 * rig.inscatter(x, down, 0.7)[0, 0]
    assert rig.inscatter(x, up, 0.7)[0, 0] == pytest.approx(hg(1.0, 0.7))


# ------------------------------------------------------------------ slab, closed form
@pytest.mark.parametrize("sun_zenith_deg,view_zenith_deg,g", [(0, 0, 0.0), (30, 20, 0.5), (50, 0, -0.3)])
def test_single_scattering_slab(sun_zenith_deg, view_zenith_deg, g):
    sigma, H, albedo, E = 1.5, 1.0, 0.9, 2.0
    half = 2.5

    def dens(p):
        inside = (np.abs(p[:, 0]) <= half) & (np.abs(p[:, 1]) <= half) & (p[:, 2] >= 0) & (p[:, 2] <= H)
        return np.where(inside, sigma, 0.0)

    ts, tv = math.radians(sun_zenith_deg), math.radians(view_zenith_deg)
    sun_dir = np.array([math.sin(ts), 0.0, -math.cos(ts)])
    ray = np.array([0.0, math.sin(tv), -math.cos(tv)])          # camera looks down into the slab
    light = dict(SUN, direction=sun_dir.tolist(), irradiance=E)
    rig = LightRig([light], dens, (np.array([-half, -half, 0.0]), np.array([half, half, H])),
                   {"tolerance": 0.01, "light_grid_nodes": 8e6})
    # 1-D quadrature along the camera ray from the top of the slab (entry at the origin, z = H)
    mu_v, mu_s = math.cos(tv), math.cos(ts)
    L_ray = H / mu_v
    m = 4000
    s = (np.arange(m) + 0.5) * (L_ray / m)
    pts = np.array([0.0, 0.0, H]) + s[:, None] * ray
    S = rig.inscatter(pts, np.broadcast_to(ray, (m, 3)), g)[:, 0]
    L_num = np.sum(albedo * sigma * S * np.exp(-sigma * s)) * (L_ray / m)
    cos = float(-(ray @ sun_dir))
    k = mu_v / mu_s + 1.0
    L_exact = albedo * hg(cos, g) * E * (1 - math.exp(-sigma * L_ray * k)) / k
    # grid error at the slab's sharp top: |d tau| <= sigma * h_along / 4 (2 sub-steps, documented)
    bound = sigma * rig.h_along / 4 / mu_s + 0.003
    assert L_num == pytest.approx(L_exact, rel=bound)
    assert bound < 0.02


# ------------------------------------------------------- grid vs exact shadow marching
def soft_ellipsoid(radii=(2.0, 1.5, 1.0), sigma0=2.0, edge=0.3):
    R = np.asarray(radii)

    def dens(p):
        F = ((p / R) ** 2).sum(1) - 1
        return sigma0 * np.clip(-F / edge, 0, 1)
    return dens, (-R, R)


def exact_transmittance(dens, pts, travel, length=8.0, steps=8000):
    s = (np.arange(steps) + 0.5) * (length / steps)
    tau = np.zeros(len(pts))
    for sk in s:
        tau += dens(pts - sk * travel)
    return np.exp(-tau * (length / steps))


def test_sun_grid_against_exact_marching():
    dens, b = soft_ellipsoid()
    d = np.array([0.3, -0.2, -1.0])
    d /= np.linalg.norm(d)
    rig = LightRig([dict(SUN, direction=d.tolist())], dens, b, {"tolerance": 0.01})
    pts = np.random.default_rng(1).uniform(-1, 1, (400, 3)) * b[1]
    T = rig.transmittance_to_lights(pts)[0]
    Te = exact_transmittance(dens, pts, d)
    err = np.abs(T - Te)
    assert err.max() < 0.01 and np.sqrt(np.mean(err ** 2)) < 0.002


def test_grid_built_in_threads_and_within_a_span_is_the_same_grid():
    """Column groups in two threads, and sampling only inside a span holding the medium, must
    give the one-thread, whole-box grid (the same samples, summed per column in order)."""
    dens, b = soft_ellipsoid()
    d = [0.3, -0.2, -1.0]
    one = LightRig([dict(SUN, direction=d)], dens, b, {"tolerance": 0.01})
    two = LightRig([dict(SUN, direction=d)], dens, b, {"tolerance": 0.01, "threads": 2})

    def span(o, u):
        # the chord of the ellipsoid (F <= 0) holding soft_ellipsoid's medium
        s = np.array([2.0, 1.5, 1.0])
        oo, uu = o / s, u / s
        a, bb, c = (uu * uu).sum(1), 2 * (oo * uu).sum(1), (oo * oo).sum(1) - 1.0
        disc = bb * bb - 4 * a * c
        r = np.sqrt(np.maximum(disc, 0.0))
        return (np.where(disc > 0, (-bb - r) / (2 * a), np.inf),
                np.where(disc > 0, (-bb + r) / (2 * a), -np.inf))

    spanned = LightRig([dict(SUN, direction=d)], dens, b, {"tolerance": 0.01}, span=span)
    g1, g2, g3 = (r.entries[0]["grids"][0][1] for r in (one, two, spanned))
    np.testing.assert_array_equal(g2.tau, g1.tau)
    np.testing.assert_allclose(g3.tau, g1.tau, rtol=1e-6, atol=1e-6)
    assert g3.evaluated < 0.8 * g1.evaluated


def test_grids_built_in_parts_by_workers_are_the_whole_grids():
    """Worker processes each build their part of every light grid's columns and trade them
    (LightRig(share=(k, n, exchange)), parallel.py): here n workers in threads, exchange a
    barrier.  A sun, a soft sun (7 grids), a point light (a frustum) and an occluded sky: each
    worker ends with the grids one build makes alone, node for node (entry tables included),
    the same counts, and evaluated at most 60 % of the densities (2 workers) / 40 % (3)."""
    import threading
    dens, b = soft_ellipsoid(sigma0=40.0)             # dense: entry tables too
    lights = [dict(SUN, direction=[0.3, -0.2, -1.0]),
              dict(SUN, direction=[-0.5, 0.1, -0.8], angle=0.05),
              {"type": "point", "position": [3.0, -4.0, 2.0], "power": 500.0},
              {"type": "ambient", "color": [0.2, 0.2, 0.2], "occlusion": True}]
    q = {"tolerance": 0.01}
    whole = LightRig(lights, dens, b, q)

    def grids(rig):
        out = [g for e in rig.entries if e["kind"] == "sun" for _, g in e["grids"]]
        out += [g for e in rig.entries if e["kind"] == "point" for g in e["shadow"].grids]
        return out + [rig._ao_grid]

    for n, most in ((2, 0.6), (3, 0.4)):
        rigs, counts, rounds = [None] * n, [0] * n, {}
        barrier = threading.Barrier(n)
        local = threading.local()

        def counted(p):
            counts[local.k] += len(p)
            return dens(p)

        def worker(k):
            local.k = k
            seq = [0]

            def exchange(part):
                s = seq[0]
                seq[0] += 1
                rounds.setdefault(s, {})[k] = part
                barrier.wait(30)
                return [rounds[s][j] for j in range(n)]
            rigs[k] = LightRig(lights, counted, b, q, share=(k, n, exchange))
        ts = [threading.Thread(target=worker, args=(k,)) for k in range(n)]
        for t in ts:
            t.start()
        for t in ts:
            t.join(120)
        assert all(r is not None for r in rigs)
        for r in rigs:
            assert len(grids(r)) == len(grids(whole)) == 10
            for g, w in zip(grids(r), grids(whole)):
                np.testing.assert_array_equal(g.tau, w.tau)
                assert g.evaluated == w.evaluated
                for key in w.fine:
                    np.testing.assert_array_equal(g.fine[key], w.fine[key])
            assert r.stats["light_grid_density_evaluations"] == \
                whole.stats["light_grid_density_evaluations"]
        assert max(counts) <= most * whole.stats["light_grid_density_evaluations"]


def test_soft_sun_blurs_but_keeps_energy():
    dens, b = soft_ellipsoid()
    sharp = LightRig([SUN], dens, b, {"tolerance": 0.02})
    soft = LightRig([dict(SUN, angle=math.radians(10))], dens, b, {"tolerance": 0.02})
    assert len(soft.entries[0]["grids"]) == 7 and len(sharp.entries[0]["grids"]) == 1
    pts = np.array([[0.0, 0.0, -0.9], [0.0, 0.0, 0.5]])
    Ts, Tf = sharp.transmittance_to_lights(pts)[0], soft.transmittance_to_lights(pts)[0]
    np.testing.assert_allclose(Ts, Tf, atol=0.05)
    # the light is not dimmed outside the cloud
    out = np.array([[0.0, 0.0, 3.0]])
    assert soft.inscatter(out, np.array([[1.0, 0, 0]]))[0, 0] == pytest.approx(1 / (4 * math.pi))


def _dense_sphere_case(sigma, light, tol, n=3000, seed=3):
    """A homogeneous hard-edged unit sphere of extinction sigma lit by `light`; points within the
    first optical depths under its lit surface (where the light enters, cos > 0.3 to it).
    Returns (grid T, exact T = exp(-sigma x chord from the point to the sphere toward the light))."""
    dens = lambda p: np.where((p ** 2).sum(1) <= 1.0, sigma, 0.0)   # noqa: E731
    b = (-np.ones(3), np.ones(3))
    rig = LightRig([light], dens, b, {"tolerance": tol})
    if light["type"] == "sun":
        d = np.asarray(light["direction"], float)
        d /= np.linalg.norm(d)
        towards = lambda p: np.broadcast_to(-d, p.shape)            # noqa: E731
    else:
        L = np.asarray(light["position"], float)
        towards = lambda p: (L - p) / np.linalg.norm(L - p, axis=1, keepdims=True)  # noqa: E731
    rng = np.random.default_rng(seed)
    nrm = rng.normal(size=(4 * n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = nrm[np.einsum("ij,ij->i", nrm, towards(nrm)) > 0.3][:n]
    p = nrm * (1.0 - np.minimum(rng.exponential(1.5 / sigma, len(nrm)), 0.5))[:, None]
    u = towards(p)
    pu = np.einsum("ij,ij->i", p, u)
    chord = -pu + np.sqrt(pu ** 2 - (p ** 2).sum(1) + 1.0)
    return rig.transmittance_to_lights(p)[0], np.exp(-sigma * chord)


DENSE_LIGHTS = [{"type": "sun", "direction": [0.3, -0.4, -0.8], "irradiance": 1.0},
                {"type": "point", "position": [2.0, 1.5, 3.0], "power": 100.0}]


@pytest.mark.parametrize("light", DENSE_LIGHTS, ids=["sun", "point"])
@pytest.mark.parametrize("sigma", [20.0, 200.0])
def test_light_grid_where_the_light_enters_a_dense_medium(light, sigma):
    """Under a dense medium's lit surface the optical depth toward the light rises by sigma h
    within one grid cell (6 for sigma 200 at this tolerance): trilinear interpolation errs by up
    to half of that (T off by 0.3 and more; 2.8 % RMS for sigma 200 before the entry tables).
    With the tables T must hold to the light tolerance: RMS <= 0.005, max <= 0.05."""
    T, Te = _dense_sphere_case(sigma, light, 0.01)
    err = np.abs(T - Te)
    assert 0.2 < Te.mean() < 0.5             # the points do sample the lit layer
    assert np.sqrt(np.mean(err ** 2)) <= 0.005 and err.max() <= 0.05


def test_light_grid_at_a_very_dense_boundary_converges():
    """sigma 2000: what is left is the curvature of the entry surface between columns (third
    order in the spacing); it must fall as the tolerance does and stay within 1 % RMS."""
    light = DENSE_LIGHTS[0]
    rms = []
    for tol in (0.01, 0.003):
        T, Te = _dense_sphere_case(2000.0, light, tol)
        rms.append(float(np.sqrt(np.mean((T - Te) ** 2))))
    assert rms[1] <= 0.5 * rms[0] and rms[1] <= 0.01


# ------------------------------------------------------------------- point lights
def test_point_light_inverse_square():
    P = 1000.0
    rig = LightRig([{"type": "point", "position": [1.0, 2.0, 3.0], "color": [1, 1, 1], "power": P, "radius": 0.0}],
                   None, None, {})
    for dist in (0.5, 1.0, 4.0, 30.0):
        x = np.array([[1.0 + dist, 2.0, 3.0]])
        S = rig.inscatter(x, np.array([[0.0, 1.0, 0.0]]), 0.0)[0, 0]
        assert S == pytest.approx(P / (4 * math.pi) / dist ** 2 / (4 * math.pi), rel=1e-12)


def test_point_light_radius_is_a_disk_like_cycles():
    P, r, d = 1000.0, 0.5, 2.0
    rig = LightRig([{"type": "point", "position": [0, 0, d], "color": [1, 1, 1], "power": P, "radius": r}],
                   None, None, {})
    mat = {"shading": "phong", "color": [1, 1, 1], "ambient": 0, "diffuse": 1, "specular": 0, "shininess": 1}
    L = rig.shade_surface(np.zeros((1, 3)), np.array([[0, 0, 1.0]]), np.array([[0, 0, -1.0]]), mat)[0, 0]
    # measured with Cycles 4.2 (docs/lighting.md): a white diffuse plane 2 m below a 1000 W, r = 0.5 light
    assert L == pytest.approx(P / (4 * math.pi) / (d * d + r * r) / math.pi, rel=1e-12)
    assert L * 0.9975 == pytest.approx(5.9459, rel=1e-3)  # 0.9975: cos^3 over the measured patch


@pytest.mark.parametrize("light_pos", [[0.0, 0.0, 6.0], [0.3, 0.2, 0.1]])  # outside (frustum), inside (cube map)
def test_point_light_shadow_grid(light_pos):
    dens, b = soft_ellipsoid()
    Lp = np.array(light_pos)
    rig = LightRig([{"type": "point", "position": light_pos, "color": [1, 1, 1], "power": 100.0, "radius": 0.0}],
                   dens, b, {"tolerance": 0.01})
    pts = np.random.default_rng(2).uniform(-1, 1, (300, 3)) * b[1]
    T = rig.transmittance_to_lights(pts)[0]
    v = Lp - pts
    dist = np.linalg.norm(v, axis=1)
    steps = 4000
    tau = np.zeros(len(pts))
    for k in range(steps):
        tau += dens(pts + ((k + 0.5) / steps) * v)
    Te = np.exp(-tau * dist / steps)
    err = np.abs(T - Te)
    assert err.max() < 0.02 and np.sqrt(np.mean(err ** 2)) < 0.004


# ---------------------------------------------------------------------- ambient
def test_ambient_and_occlusion():
    dens, b = soft_ellipsoid()
    amb = {"type": "ambient", "color": [0.2, 0.3, 0.4], "occlusion": False}
    rig = LightRig([amb], dens, b, {})
    np.testing.assert_allclose(rig.inscatter(np.zeros((1, 3)), np.array([[1.0, 0, 0]])), [[0.2, 0.3, 0.4]])
    occ = LightRig([dict(amb, occlusion=True)], dens, b, {"tolerance": 0.02})
    top, bottom = occ.inscatter(np.array([[0, 0, 1.5], [0, 0, -0.95]]), np.array([[1.0, 0, 0]] * 2))
    np.testing.assert_allclose(top, [0.2, 0.3, 0.4])
    T = exact_transmittance(dens, np.array([[0, 0, -0.95]]), np.array([0, 0, -1.0]))[0]
    np.testing.assert_allclose(bottom, T * np.array([0.2, 0.3, 0.4]), rtol=0.02)


def test_multiple_scattering_octaves():
    dens, b = soft_ellipsoid()
    x = np.array([[0.0, 0.0, 0.0]])
    ray = np.array([[1.0, 0.0, 0.0]])
    one = LightRig([SUN], dens, b, {"tolerance": 0.02})
    off = LightRig([SUN], dens, b, {"tolerance": 0.02, "multiple_scattering": {"octaves": 1}})
    ms = LightRig([SUN], dens, b, {"tolerance": 0.02,
                                   "multiple_scattering": {"octaves": 3, "a": 0.5, "b": 0.6, "c": 0.4}})
    s1 = one.inscatter(x, ray, 0.5)[0, 0]
    assert off.inscatter(x, ray, 0.5)[0, 0] == s1
    T = one.transmittance_to_lights(x)[0][0]
    want = sum(0.6 ** k * hg(0.0, 0.5 * 0.4 ** k) * T ** (0.5 ** k) for k in range(3))
    assert ms.inscatter(x, ray, 0.5)[0, 0] == pytest.approx(want, rel=1e-6)


# ----------------------------------------------------------------------- surfaces
def test_phong_hand_computed():
    l_travel = np.array([0.0, -0.6, -0.8])
    rig = LightRig([{"type": "ambient", "color": [0.1, 0.1, 0.1], "occlusion": False},
                    dict(SUN, direction=l_travel.tolist(), irradiance=math.pi, color=[1.0, 0.5, 0.25])],
                   None, None, {})
    mat = {"type": "surface", "shading": "phong", "color": [0.8, 0.6, 0.4],
           "ambient": 0.5, "diffuse": 0.7, "specular": 0.3, "shininess": 10.0}
    n = np.array([[0.0, 0.0, 1.0]])
    view = np.array([[0.0, -0.6, -0.8]])     # camera ray travels with the light: we see the mirror lobe's back
    got = rig.shade_surface(np.zeros((1, 3)), n, view, mat)[0]
    l = np.array([0.0, 0.6, 0.8])            # toward the light
    ndl = 0.8
    r = 2 * ndl * n[0] - l                   # (0, -0.6, 0.8)
    v = np.array([0.0, 0.6, 0.8])
    rv = max(r @ v, 0.0)                     # 0.28
    col = np.array([0.8, 0.6, 0.4])
    E = np.array([1.0, 0.5, 0.25]) * math.pi
    want = 0.5 * col * 0.1 + E / math.pi * (0.7 * col * ndl + 0.3 * rv ** 10)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # mirror direction: view along r reversed
    got2 = rig.shade_surface(np.zeros((1, 3)), n, np.array([[0.0, 0.6, -0.8]]), mat)[0]
    want2 = 0.5 * col * 0.1 + E / math.pi * (0.7 * col * ndl + 0.3 * 1.0)
    np.testing.assert_allclose(got2, want2, rtol=1e-12)
    # back-facing normal is flipped toward the eye; a light behind the surface adds nothing
    got3 = rig.shade_surface(np.zeros((1, 3)), -n, view, mat)[0]
    np.testing.assert_allclose(got3, want, rtol=1e-12)
    flat = rig.shade_surface(np.zeros((1, 3)), n, view, dict(mat, shading="flat"))[0]
    np.testing.assert_allclose(flat, col)


def test_surface_in_cloud_shadow():
    dens, b = soft_ellipsoid()
    rig = LightRig([SUN], dens, b, {"tolerance": 0.02})
    mat = {"shading": "phong", "color": [1, 1, 1], "ambient": 0, "diffuse": 1, "specular": 0, "shininess": 1}
    pts = np.array([[0.0, 0.0, -1.5], [3.0, 0.0, -1.5]])
    L = rig.shade_surface(pts, np.array([[0, 0, 1.0]] * 2), np.array([[0, 0, -1.0]] * 2), mat)[:, 0]
    T = exact_transmittance(dens, pts[:1], np.array([0, 0, -1.0]))[0]
    assert L[1] == pytest.approx(1 / math.pi)
    assert L[0] == pytest.approx(T / math.pi, rel=0.01)


def test_ramp_color():
    spec = {"ramp": [[0.0, [0, 0, 0]], [0.5, [1, 0, 0]], [1.0, [1, 1, 1]]]}
    np.testing.assert_allclose(ramp_color(spec, np.array([0.25, 0.75, 2.0])),
                               [[0.5, 0, 0], [1, 0.5, 0.5], [1, 1, 1]])
    np.testing.assert_allclose(ramp_color([0.1, 0.2, 0.3], np.zeros(2)), [[0.1, 0.2, 0.3]] * 2)


def _ball_tau(p, d, dist, sigma0):
    """Int sigma0 (1 - |x|^2)^2 over x = p + t d, t in [0, dist] inside the unit ball (d unit):
    the polynomial integrated exactly."""
    out = np.zeros(len(p))
    for i in range(len(p)):
        b, c = float(p[i] @ d[i]), float(p[i] @ p[i])
        disc = b * b - c + 1.0
        if disc <= 0:
            continue
        t0, t1 = max(-b - math.sqrt(disc), 0.0), min(-b + math.sqrt(disc), dist[i])
        if t1 <= t0:
            continue
        one_minus_q = np.polynomial.Polynomial([1.0 - c, -2.0 * b, -1.0])
        F = (one_minus_q ** 2).integ()
        out[i] = sigma0 * (F(t1) - F(t0))
    return out


def test_marched_optical_depth_is_the_integral_and_hands_over_to_the_grid():
    """Textured media's exact shadow rays (lighting.marched_optical_depth), here with the
    midpoint rule for each step's optical depth, on a smooth ball, sigma = sigma0 (1 - r^2)^2,
    against its exact line integral: the midpoint rule with steps h errs by at most
    L h^2 max|sigma''| / 24 <= h^2 sigma0 (L <= 2, |sigma''| <= 12 sigma0) - for segments of
    either end (suns: dist inf), marching to the end of the box or to dist.  A ray that has
    gathered the cap (16: no light) may stop there.  With rest (the light's grid) trusted at
    the first chunk's end, the ray marches 8 steps and adds what rest gives: here the exact
    remainder, so the sum is still the integral and at most 8 steps a ray were integrated;
    rest never trusted: the plain march."""
    from fclouds.lighting import marched_optical_depth
    rng = np.random.default_rng(3)
    sigma0, h = 6.0, 0.01
    box = (np.full(3, -1.0), np.full(3, 1.0))
    p = rng.uniform(-1, 1, (300, 3))
    p = p[np.einsum("ij,ij->i", p, p) < 1.0][:150]
    d = rng.normal(size=p.shape)
    d /= np.linalg.norm(d, axis=1)[:, None]
    dist = rng.uniform(0.05, 2.5, len(p))
    dist[::3] = np.inf
    calls = []

    def dens(x):
        r2 = np.einsum("ij,ij->i", x, x)
        return sigma0 * np.maximum(1.0 - r2, 0.0) ** 2

    def midpoint(P, D, scale=1.0):
        """steps_tau by the midpoint rule along rays P + t D."""
        def steps_tau(i, edges):
            L = edges[:, 1:] - edges[:, :-1]
            mid = 0.5 * (edges[:, 1:] + edges[:, :-1])
            calls.append(int((L > 0).sum()))
            x = P[i][:, None, :] + mid[..., None] * D[i][:, None, :]
            return scale * dens(x.reshape(-1, 3)).reshape(L.shape) * L
        return steps_tau

    want = _ball_tau(p, d, dist, sigma0)
    assert (want > 1.0).sum() > 30 and (want < 0.1).sum() > 5
    got = marched_optical_depth(midpoint(p, d), p, d, dist, h, box)
    assert np.all(np.abs(got - want) <= h * h * sigma0 + 1e-12)

    # a sun (one direction) whose grid is trusted from the first chunk's end on: 8 steps
    # marched, the rest read (here the exact remainder)
    from fclouds.quadrics import box_span
    sun = np.broadcast_to(d[0], p.shape)
    inf = np.full(len(p), np.inf)

    def rest(x):
        return _ball_tau(x, np.broadcast_to(d[0], x.shape), np.full(len(x), np.inf), sigma0), \
            np.ones(len(x), dtype=bool)
    on = box_span(p, sun, *box)[1] > 8 * h        # rays still in the box after their first chunk
    calls.clear()
    got2 = marched_optical_depth(midpoint(p[on], sun[on]), p[on], sun[on], inf[on], h, box,
                                 rest=rest)
    assert sum(calls) <= 8 * on.sum()
    want2 = _ball_tau(p[on], sun[on], inf[on], sigma0)
    assert on.sum() > 50 and np.all(np.abs(got2 - want2) <= h * h * sigma0 + 1e-9)

    got3 = marched_optical_depth(midpoint(p, d), p, d, dist, h, box,
                                 rest=lambda x: (np.full(len(x), 1e9), np.zeros(len(x), dtype=bool)))
    assert np.array_equal(got3, got)

    # dense: a march may stop once it holds the cap
    dense = marched_optical_depth(midpoint(p, d, 10.0), p, d, dist, h, box)
    deep = 10.0 * want > 17.0
    assert deep.sum() > 10
    assert np.all(dense[deep] >= 16.0)
    ok = 10.0 * want < 15.0
    assert np.all(np.abs(dense[ok] - 10.0 * want[ok]) <= 10.0 * h * h * sigma0 + 1e-9)


def test_entry_exact_cells_reaches_every_grid():
    """Quality "entry_exact_cells" (the renderer's, for hard-edged media) is set on every grid
    the rig looks up: a sun's, a point light's cube map faces (a light inside the volumes' box)
    and the occluded sky's; without it, on none."""
    def dens(p):
        return np.where(np.einsum("ij,ij->i", p, p) <= 1.0, 20.0, 0.0)
    b = (np.full(3, -1.0), np.full(3, 1.0))
    lights = [dict(SUN, direction=[1.0, 0.2, -0.3]),
              {"type": "point", "position": [0.0, 0.0, 0.9], "power": 100.0},
              {"type": "ambient", "color": [0.2] * 3, "occlusion": True}]
    q = {"tolerance": 0.05, "light_grid_nodes": 2e5}
    rig = LightRig(lights, dens, b, dict(q, entry_exact_cells=1.0))
    grids = list(rig._all_grids())
    point = [e for e in rig.entries if e["kind"] == "point"][0]["shadow"]
    assert point.faces is not None and len(point.all_grids) >= 5        # a cube map
    assert len(grids) == 1 + len(point.all_grids) + 1
    assert all(g.entry_exact_cells == 1.0 for g in grids)
    plain = LightRig(lights, dens, b, q)
    assert all(g.entry_exact_cells is None for g in plain._all_grids())


def test_volume_clusters_are_disjoint_boxes_holding_every_volume():
    """Light grids' boxes (lighting.volume_clusters): volumes that overlap or nearly touch share
    one; volumes far apart get their own; never more than MAX_CLUSTERS; every volume's box lies
    in exactly one, and no two overlap (each grid holds the medium of its box alone)."""
    from fclouds.lighting import MAX_CLUSTERS, volume_clusters

    def unit(c):
        c = np.asarray(c, dtype=float)
        return c - 1.0, c + 1.0
    assert volume_clusters([unit([0, 0, 0])]) is None
    assert volume_clusters([unit([0, 0, 0]), unit([1.5, 0.5, 0])]) is None          # overlap
    assert volume_clusters([unit([0, 0, 0]), unit([2.1, 0, 0])]) is None            # 0.1 apart
    two = volume_clusters([unit([0, 0, 0]), unit([100, 0, 0])])
    assert two is not None and len(two) == 2
    rng = np.random.default_rng(3)
    # three groups of ten puffs, 200 apart: a grid each; twelve groups along a line: at most
    # MAX_CLUSTERS (neighbours merged); thirty puffs scattered over 600 units: merged down to
    # MAX_CLUSTERS their boxes overlap, and end in one (the box of them all, as without)
    groups = [unit(g + c) for g in ([0, 0, 0], [200, 0, 0], [0, 200, 50])
              for c in rng.uniform(-3, 3, (10, 3))]
    line = [unit([100.0 * k, 0, 0] + c) for k in range(12) for c in rng.uniform(-2, 2, (3, 3))]
    scattered = [unit(c) for c in rng.uniform(-300, 300, (30, 3))]
    for boxes, count in ((groups, 3), (line, MAX_CLUSTERS), (scattered, None)):
        cl = volume_clusters(boxes)
        assert (None if cl is None else len(cl)) == count
        if cl is None:
            continue
        for lo, hi in boxes:
            inside = [bool(np.all(lo >= a) and np.all(hi <= b)) for a, b in cl]
            assert sum(inside) == 1
        for i in range(len(cl)):
            for j in range(i + 1, len(cl)):
                (la, ha), (lb, hb) = cl[i], cl[j]
                assert not (np.all(la <= hb) and np.all(lb <= ha))
