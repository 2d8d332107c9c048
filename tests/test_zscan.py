"""The Z-scan's step formulas against direct numerical integration."""

import math

import numpy as np
import pytest

from fclouds import zscan


def test_decay_factor_is_the_steps_exact_integral():
    """A source decaying as exp(-beta (x - 1/2)) across a step of optical depth tau: its integral
    against the step's transmittance, relative to the midpoint value's, by a 20000-point
    midpoint rule (beta clamped to |beta| <= 4, as documented)."""
    rng = np.random.default_rng(5)
    beta = np.concatenate([rng.uniform(-6, 6, 400), [0.0, 1e-6, -1e-6, 4.0, -4.0]])
    tau = np.concatenate([rng.uniform(0, 8, 400), [0.0, 0.0, 1e-7, 5.0, 0.0]])
    x = (np.arange(20000) + 0.5) / 20000
    b = np.clip(beta, -4, 4)[:, None]
    t = tau[:, None]
    want = np.exp(-b * (x - 0.5) - t * x).mean(axis=1) / np.exp(-t * x).mean(axis=1)
    got = zscan.decay_factor(beta.astype(np.float32), tau.astype(np.float32))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=2e-6)


def test_ray_polynomials_of_many_perturbations_are_F_along_the_ray():
    """F along rays from the per-ray polynomials (rows grouped by how many perturbation slots
    each ray needs) against F at the points themselves, for rays meeting a few or many of 400
    perturbations; interval bounds must hold every sampled value, and a span called empty must
    have F > 0 at every sample."""
    import test_objects as to
    perts = to._perts(400, seed=11)
    obj = to._object(perts)
    rng = np.random.default_rng(4)
    n = 600
    o = rng.uniform(-4, 4, (n, 3))
    d = rng.uniform(-1.0, 1.0, (n, 3)) - o
    rc = zscan.RayCoefficients(obj, o, d, np.arange(obj.npert))
    kr = rc._slots()
    assert rc.K > 16 and kr.min() < 8 and kr.max() > 16      # the grouping has work to do
    r = rng.integers(0, n, 900)
    u = rng.uniform(-0.5, 1.5, (900, 4)) - rc.tm[r][:, None]
    pts = o[r][:, None, :] + (u + rc.tm[r][:, None])[..., None] * d[r][:, None, :]
    want = obj.F(pts.reshape(-1, 3)).reshape(u.shape)
    scale = np.abs(want).max()
    np.testing.assert_allclose(rc.value(r, u), want, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(rc.value32(r, u), want, rtol=1e-4, atol=1e-5 * scale)
    u0, u1 = u.min(axis=1), u.max(axis=1)
    lo, hi = rc.bounds(r, u0, u1)
    s = np.linspace(0, 1, 41)
    us = u0[:, None] + (u1 - u0)[:, None] * s
    fs = rc.value(r, us)
    assert np.all(lo[:, None] <= fs + 1e-9 * scale) and np.all(fs <= hi[:, None] + 1e-9 * scale)
    empty = rc.empty32(r, u0, u1)
    assert empty.any() and not empty.all()
    assert np.all(fs[empty] > 0)
    # piece by piece (8 pieces of each span, some of zero length, as the capped steps use
    # them): each piece's lower bound holds F at 41 points of that piece, and is at least as
    # tight as the whole span's
    C = 8
    edges = u0[:, None] + (u1 - u0)[:, None] * np.sort(rng.uniform(0, 1, (900, C + 1)), axis=1)
    edges[::5, 6:] = edges[::5, 6:7]
    plo = rc.piece_lower_bounds(r, edges)
    assert plo.shape == (900, C)
    ue = edges[:, :-1, None] + (edges[:, 1:] - edges[:, :-1])[..., None] * s
    fp = rc.value(r, ue.reshape(900, -1)).reshape(900, C, len(s))
    assert np.all(plo[..., None] <= fp + 1e-9 * scale)
    assert np.all(plo >= lo[:, None] - 1e-9 * scale)
    assert np.mean(plo > lo[:, None] + 1e-6 * scale) > 0.5


def _demo_volume(density, edge, bounds):
    """The untextured cumulus (reference.untextured_cumulus), optionally clipped by a box."""
    from fclouds import scene as sc
    from reference import untextured_cumulus
    data = untextured_cumulus(density=density, edge=edge)
    obj = data["objects"][0]
    if bounds:
        obj["bounds"] = {"min": [-3, -3, -0.45], "max": [3, 3, 3]}
    return sc.validate({"format": "functional-clouds", "version": 1, "camera": data["camera"],
                        "objects": [obj]})


def test_line_optical_depth_is_the_brute_force_integral():
    """Shadow rays of dense media (LightRig.exact): the optical depth along segments from points
    inside and around the cloud (12 bulges), soft-edged, and hard-edged clipped by a box,
    against the midpoint rule with steps h = 2e-4 through the test's own F
    (reference.sigma_world).  The midpoint rule errs by up to sigma h / 2 where a segment
    crosses a hard boundary (at most 6 here), by far less across a soft edge's band: allowed
    |delta tau| <= 3 sigma h + 1e-3 tau for the hard edge, 2e-3 + 1e-3 tau for the soft one."""
    from reference import sigma_world
    from fclouds.objects import compile_scene
    from fclouds.quadrics import box_span
    rng = np.random.default_rng(7)
    sigma, h = 50.0, 2e-4
    for edge, bounds, slack in ((0.25, False, 2e-3), (0.0, True, 3 * 50.0 * 2e-4)):
        scene = _demo_volume(sigma, edge, bounds)
        obj = compile_scene(scene).objects[0]
        lo, hi = obj.world_box()
        p = lo + (hi - lo) * rng.random((2000, 3))
        inside = sigma_world(scene, p) > 0
        p = np.concatenate([p[inside][:40], p[~inside][:20]])
        d = rng.normal(size=p.shape)
        d /= np.linalg.norm(d, axis=1)[:, None]
        dist = rng.uniform(0.05, 2.0, len(p))
        dist[::4] = np.inf                                    # suns: to the cloud's end
        got = zscan.line_optical_depth(obj, p, d, dist)
        _, t_out = box_span(p, d, lo, hi)
        end = np.minimum(dist, t_out)
        want = np.zeros(len(p))
        for i in range(len(p)):
            s = (np.arange(int(np.ceil(end[i] / h))) + 0.5) * h
            s = s[s < end[i]]
            want[i] = sigma_world(scene, p[i] + s[:, None] * d[i]).sum() * h
        assert (want > 1.0).sum() > 20 and (want == 0).sum() > 5
        assert np.all(np.abs(got - want) <= slack + 1e-3 * want)


def test_line_optical_depth_at_a_tolerance_resolves_many_bulges():
    """Given the render tolerance, a chord's steps are doubled until they converge (from as
    many as its live perturbations need, zscan.line_steps): the transmittance must be within a
    tenth of the tolerance (rms) through a cloud of 300 bulges of radius 0.2-0.35 (~7 live on a
    chord toward the sun, each steeper than the benchmark's 1000: 1.1e-3 of error each in 8
    steps against 8.4e-5 there), from points inside it, against the same integral in 1024
    steps.  In the fixed 8 steps it erred 7.7e-3 rms; with the steps from the live
    perturbations alone 3.2e-4 at tolerance 1e-3; so, 8.6e-5 / 2.8e-5 / 4.3e-6 at 1e-3 / 3e-4 /
    1e-4."""
    from fclouds import scene as sc
    from fclouds.objects import compile_scene
    from reference import untextured_cumulus
    rng = np.random.default_rng(3)
    c = rng.uniform(-1, 1, (2000, 3))
    c = c[np.sum(c * c, axis=1) <= 1.0][:300] * np.array([2.0, 1.5, 1.0])
    qc = np.sum((c / np.array([0.8, 0.6, 0.4])) ** 2, axis=1) - 1.0
    perts = [{"center": c[i].tolist(), "radii": [float(r)] * 3,
              "amplitude": -float(max(qc[i], 0.0) + 1.5)}
             for i, r in enumerate(rng.uniform(0.2, 0.35, len(c)))]
    obj = compile_scene(sc.validate({
        "format": "functional-clouds", "version": 1, "camera": untextured_cumulus()["camera"],
        "objects": [{"primitive": {"type": "ellipsoid", "radii": [0.8, 0.6, 0.4]},
                     "perturbations": perts,
                     "material": {"type": "volume", "density": 4.0, "edge": 0.25}}]})).objects[0]
    lo, hi = obj.world_box()
    p = lo + (hi - lo) * rng.random((40000, 3))
    p = p[obj.sigma(obj.to_object(p)) > 0][:3000]
    d = np.broadcast_to(np.array([0.55, -0.45, 0.70]) / np.linalg.norm([0.55, -0.45, 0.70]),
                        p.shape).copy()
    inf = np.full(len(p), np.inf)
    want = np.exp(-zscan.line_optical_depth(obj, p, d, inf, steps=1024))
    assert len(p) == 3000 and 0.05 < want.mean() < 0.5

    def rms(**kw):
        return float(np.sqrt(np.mean((np.exp(-zscan.line_optical_depth(obj, p, d, inf, **kw))
                                      - want) ** 2)))
    assert rms(steps=8) > 5e-3
    for tol in (1e-3, 3e-4, 1e-4):
        assert rms(tol=tol) <= 0.1 * tol


def test_parallel_lines_through_many_bulges_take_only_those_that_may_meet_them(monkeypatch):
    """Lines toward a sun through an object of 48 perturbations or more are offered, patch by
    patch of the plane across them, only the perturbations whose support box's shadow covers the
    patch and reaches past the lines' start (zscan._line_coefficients): the optical depths must
    be those of every perturbation offered to every line -- through 400 bulges, from points
    inside and around the cloud (some behind every bulge toward the light, some beyond the
    box), along a direction askew to the object's axes and under a rotated, scaled transform --
    and lines not parallel (a point light's) keep every perturbation."""
    from fclouds import scene as sc
    from fclouds.objects import compile_scene
    from reference import untextured_cumulus
    rng = np.random.default_rng(5)
    c = rng.uniform(-1, 1, (3000, 3))
    c = c[np.sum(c * c, axis=1) <= 1.0][:400] * np.array([2.0, 1.5, 1.0])
    perts = [{"center": c[i].tolist(), "radii": [float(r)] * 3, "amplitude": -2.5}
             for i, r in enumerate(rng.uniform(0.15, 0.4, len(c)))]
    t = 0.6
    M = np.array([[1.3 * math.cos(t), -math.sin(t), 0, 0.4], [1.3 * math.sin(t), math.cos(t), 0, -0.2],
                  [0, 0, 0.8, 1.0], [0, 0, 0, 1]])
    obj = compile_scene(sc.validate({
        "format": "functional-clouds", "version": 1, "camera": untextured_cumulus()["camera"],
        "objects": [{"primitive": {"type": "ellipsoid", "radii": [0.8, 0.6, 0.4]},
                     "perturbations": perts, "matrix_world": M.tolist(),
                     "material": {"type": "volume", "density": 4.0, "edge": 0.25}}]})).objects[0]
    lo, hi = obj.world_box()
    p = lo - 0.5 + (hi - lo + 1.0) * rng.random((12000, 3))
    d = np.broadcast_to(np.array([0.35, -0.6, 0.72]) / np.linalg.norm([0.35, -0.6, 0.72]),
                        p.shape).copy()
    dist = np.where(rng.random(len(p)) < 0.3, rng.uniform(0.2, 2.0, len(p)), np.inf)
    got = zscan.line_optical_depth(obj, p, d, dist, tol=1e-3)
    monkeypatch.setattr(zscan, "LINE_PRUNE_MIN", 10 ** 9)
    want = zscan.line_optical_depth(obj, p, d, dist, tol=1e-3)
    assert (want > 0.1).sum() > 500 and (want == 0).sum() > 100
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # lines starting on one plane across the direction, through the cloud's middle: each
    # patch's lines start at one depth, and the bulges the plane cuts must stay theirs
    u = np.cross(d[0], [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(d[0], u)
    a, b = np.meshgrid(np.linspace(-3, 3, 60), np.linspace(-3, 3, 60))
    q = 0.5 * (lo + hi) + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    dq, inf = d[:len(q)], np.full(len(q), np.inf)
    want_q = zscan.line_optical_depth(obj, q, dq, inf, tol=1e-3)
    monkeypatch.setattr(zscan, "LINE_PRUNE_MIN", 48)
    np.testing.assert_allclose(zscan.line_optical_depth(obj, q, dq, inf, tol=1e-3), want_q,
                               rtol=1e-12, atol=1e-12)
    assert (want_q > 0.1).sum() > 300
    # pruned: fewer perturbation slots per line than the whole cloud
    monkeypatch.setattr(zscan, "LINE_PRUNE_MIN", 48)
    rc = zscan._line_coefficients(obj, p, d, dist)
    full = zscan.RayCoefficients(obj, p, d, np.arange(obj.npert), t_lo=np.zeros(len(p)), t_hi=dist)
    np.testing.assert_array_equal(np.count_nonzero(rc.amp, axis=1),
                                  np.count_nonzero(full.amp, axis=1))
    # a point light's lines, not parallel: every perturbation offered (the same object as above)
    d2 = p - np.array([0.0, 0.0, 30.0])
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    rc2 = zscan._line_coefficients(obj, p, -d2, dist)
    np.testing.assert_array_equal(rc2.amp, zscan.RayCoefficients(
        obj, p, -d2, np.arange(obj.npert), t_lo=np.zeros(len(p)), t_hi=dist).amp)


def test_step_optical_depths_are_the_brute_force_integral():
    """The steps of textured media's shadow rays (zscan.step_optical_depths: the soft factor's
    mean from F at each step's ends and midpoint, the texture's mean by Simpson's rule weighted
    by the soft factor) from points inside the soft-edged cloud (12 bulges, sigma 50), over
    0.8 along random directions, against the midpoint rule with steps of 1e-4 through the
    test's own F (reference.sigma_world) and the texture as fclouds.textures samples it.
    Untextured, steps of 0.04: within 2e-3 + 1e-3 tau (exact for the base quadric, the bulges
    nearly so; as line_optical_depth).  With a noise texture (cells of 1/16): second order in
    the step (halving it cuts the worst error by 2.5x or more), and at steps of half a cell
    (what the renderer's grids come to) within 0.01 + 0.005 tau (the texture at the midpoint
    alone erred 1.6 % there)."""
    from reference import sigma_world, untextured_cumulus
    from fclouds import scene as sc
    from fclouds.objects import compile_scene
    from fclouds.textures import make_texture
    rng = np.random.default_rng(11)
    tex = {"type": "noise", "seed": 4, "frequency": 2.0, "octaves": 3, "resolution": 32}
    D, hh = 0.8, 1e-4
    for textured in (False, True):
        data = untextured_cumulus(density=50.0, edge=0.25)
        obj = data["objects"][0]
        if textured:
            obj["material"]["texture"] = dict(tex)
        scene = sc.validate({"format": "functional-clouds", "version": 1,
                             "camera": data["camera"], "objects": [obj]})
        co = compile_scene(scene).objects[0]
        look = {0: make_texture(scene["objects"][0]["material"]["texture"]).sample} \
            if textured else None
        lo, hi = co.world_box()
        p = lo + (hi - lo) * rng.random((3000, 3))
        p = p[sigma_world(scene, p, look) > 0][:40]
        d = rng.normal(size=p.shape)
        d /= np.linalg.norm(d, axis=1)[:, None]
        n = len(p)
        rc = zscan.RayCoefficients(co, p, d, np.arange(co.npert), t_lo=np.zeros(n),
                                   t_hi=np.full(n, np.inf))
        s = (np.arange(int(round(D / hh))) + 0.5) * hh
        want = np.array([sigma_world(scene, p[i] + s[:, None] * d[i], look).sum() * hh
                         for i in range(n)])
        assert want.max() > 10.0 and want.min() < 1.0

        def err(h):
            k = int(np.ceil(D / h))
            edges = np.minimum(np.arange(k + 1) * h, D)[None, :] + np.zeros((n, 1))
            got = zscan.step_optical_depths(co, rc, np.arange(n), edges).sum(axis=1)
            return np.abs(got - want)
        if not textured:
            assert np.all(err(0.04) <= 2e-3 + 1e-3 * want)
            continue
        cell = co.texture.cell_size * float(np.linalg.svd(co.M[:3, :3], compute_uv=False).min())
        e1, e2, e4 = (err(cell / k) for k in (1, 2, 4))
        assert e1.max() >= 2.5 * e2.max() and e2.max() >= 2.5 * e4.max()
        assert np.all(e2 <= 0.01 + 0.005 * want)
    # a shadow ray that misses the cloud (its clip range empty: another object's point, in a
    # scene of several) holds nothing, not NaN
    far = np.array([[lo[0] - 5.0, lo[1] - 5.0, lo[2] - 5.0]])
    up = np.array([[0.0, 0.0, 1.0]])
    rc = zscan.RayCoefficients(co, far, up, np.arange(co.npert), t_lo=np.zeros(1),
                               t_hi=np.full(1, np.inf))
    got = zscan.step_optical_depths(co, rc, np.arange(1), np.linspace(0.0, 1.0, 9)[None, :])
    assert np.array_equal(got, np.zeros((1, 8)))


def test_decay_factor_ramp_is_the_steps_exact_integral():
    """The same with the extinction ramping linearly across the step, sigma(x) proportional to
    1 + r (x - 1/2) (|r| <= 2, clamped as documented): the source's weight sigma(x)
    exp(-tau(x)) against exp(-beta (x - 1/2)), relative to the weight alone, by a 20000-point
    midpoint rule; at r = 0 it is decay_factor."""
    rng = np.random.default_rng(6)
    n = 400
    beta = rng.uniform(-6, 6, n)
    tau = np.concatenate([rng.uniform(0, 8, n - 3), [0.0, 1e-7, 8.0]])
    r = np.concatenate([rng.uniform(-2.5, 2.5, n - 3), [2.0, -2.0, 1.0]])
    x = (np.arange(20000) + 0.5) / 20000
    b, t, rr = np.clip(beta, -4, 4)[:, None], tau[:, None], np.clip(r, -2, 2)[:, None]
    w = (1 + rr * (x - 0.5)) * np.exp(-t * (x + 0.5 * rr * (x * x - x)))
    want = (w * np.exp(-b * (x - 0.5))).mean(axis=1) / w.mean(axis=1)
    got = zscan.decay_factor_ramp(beta.astype(np.float32), tau.astype(np.float32),
                                  r.astype(np.float32))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-4)
    flat = zscan.decay_factor_ramp(beta.astype(np.float32), tau.astype(np.float32),
                                   np.zeros(n, dtype=np.float32))
    np.testing.assert_allclose(flat, zscan.decay_factor(beta.astype(np.float32),
                                                        tau.astype(np.float32)), rtol=1e-4)


def test_decay_factor_ramp_with_a_curved_exponent_is_the_steps_exact_integral():
    """The source exp(-beta (x - 1/2) - kappa (x - 1/2)^2) (|kappa| <= 4, clamped as documented)
    against a step whose extinction ramps: its weight sigma(x) exp(-tau(x)), relative to the
    weight alone, by a 20000-point midpoint rule; kappa None is kappa 0."""
    rng = np.random.default_rng(8)
    n = 400
    beta = rng.uniform(-5, 5, n)
    tau = np.concatenate([rng.uniform(0, 8, n - 2), [0.0, 8.0]])
    r = rng.uniform(-2, 2, n)
    kappa = np.concatenate([rng.uniform(-5, 5, n - 2), [4.0, -4.0]])
    x = (np.arange(20000) + 0.5) / 20000
    y = x - 0.5
    b, t, rr, k = (v[:, None] for v in (np.clip(beta, -4, 4), tau, r, np.clip(kappa, -4, 4)))
    w = (1 + rr * y) * np.exp(-t * (x + 0.5 * rr * (x * x - x)))
    want = (w * np.exp(-b * y - k * y * y)).mean(axis=1) / w.mean(axis=1)
    f32 = np.float32
    got = zscan.decay_factor_ramp(beta.astype(f32), tau.astype(f32), r.astype(f32), kappa.astype(f32))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=2e-4)
    np.testing.assert_allclose(zscan.decay_factor_ramp(beta.astype(f32), tau.astype(f32), r.astype(f32)),
                               zscan.decay_factor_ramp(beta.astype(f32), tau.astype(f32), r.astype(f32),
                                                       np.zeros(n, dtype=f32)), rtol=1e-6)


def test_decay_rates_and_their_slope_follow_a_curved_log_light():
    """ln q = c - a t - g t^2 / 2 sampled at uneven positions: the rate (mean of the forward and
    backward differences) at a sample between two sampled neighbours is a + g t + g (h_f - h_b)
    / 4 (h_f, h_b: the spacings to them), its slope is g exactly (the parabola through three samples); at the ends
    and next to an unsampled step (q = 0) the slope is 0 and the rate one-sided."""
    rng = np.random.default_rng(9)
    m, C = 50, 8
    a = rng.uniform(-3, 3, (m, 1))
    g = rng.uniform(-20, 20, (m, 1))
    pos = np.cumsum(rng.uniform(0.02, 0.1, (m, C)), axis=1)
    q = np.exp(1.0 - a * pos - 0.5 * g * pos * pos)
    q[:5, 4] = 0.0                                    # an unsampled step
    rate, cnt, slope = zscan.decay_rates(pos.astype(np.float32), q.astype(np.float32))
    inner = np.zeros((m, C), dtype=bool)
    inner[:, 1:-1] = True
    inner[:5, 3:6] = False
    np.testing.assert_allclose(slope[inner], np.broadcast_to(g, (m, C))[inner], rtol=2e-2, atol=0.05)
    assert np.all(slope[~inner] == 0)
    hf = np.zeros((m, C))
    hb = np.zeros((m, C))
    hf[:, :-1] = pos[:, 1:] - pos[:, :-1]
    hb[:, 1:] = hf[:, :-1]
    want = a + g * pos + 0.25 * g * (hf - hb)
    np.testing.assert_allclose(rate[inner], want[inner], rtol=2e-2, atol=0.02)
    assert np.all(cnt[inner] == 2)


@pytest.mark.parametrize("on_lines", [True, False])
def test_line_sigma_is_the_extinction_at_the_lines_points(on_lines, monkeypatch):
    """The light grids sample the density along their columns from each column's own
    coefficients (zscan.LineSigma): at points of random lines through two overlapping clouds
    (12 bulges each; one soft-edged and rotated, one hard-edged, clipped by a box and textured),
    at 1-D and at 2-D sample layouts, the extinction must be the test's own (reference.sigma_world,
    the texture as fclouds.textures samples it) to round-off, and zero outside each line's given
    range (the caller's promise: the media lie within it).  Both ways of sampling: from the
    lines' coefficients, and at points (where those would prune little)."""
    if not on_lines:
        monkeypatch.setattr(zscan.LineSigma, "MAX_PERTURBATIONS", 0)
    from reference import sigma_world, untextured_cumulus
    from fclouds import scene as sc
    from fclouds.objects import compile_scene
    from fclouds.quadrics import box_span
    from fclouds.textures import make_texture
    rng = np.random.default_rng(5)
    a = untextured_cumulus(density=30.0, edge=0.25)["objects"][0]
    b = untextured_cumulus(density=70.0, edge=0.0)["objects"][0]
    c, s_ = np.cos(0.6), np.sin(0.6)
    a["matrix_world"] = [[c, -s_, 0, 0.3], [s_, c, 0, -0.2], [0, 0, 1, 0.1], [0, 0, 0, 1]]
    b["bounds"] = {"min": [-3, -3, -0.2], "max": [3, 3, 3]}
    b["material"]["texture"] = {"type": "noise", "seed": 2, "frequency": 2.0, "octaves": 2,
                                "resolution": 32}
    data = untextured_cumulus()
    scene = sc.validate({"format": "functional-clouds", "version": 1, "camera": data["camera"],
                         "objects": [a, b]})
    cs = compile_scene(scene)
    look = {1: make_texture(scene["objects"][1]["material"]["texture"]).sample}
    lo, hi = cs.world_box()
    n, k = 300, 64
    o = lo + (hi - lo) * rng.random((n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    t0, t1 = box_span(o, d, lo, hi)
    # every line's range holds its part of the box; a few are cut short at either end (zero
    # beyond)
    cut = np.arange(n) % 7 == 0
    cut0 = np.arange(n) % 7 == 3
    t1c = np.where(cut, 0.5 * (t0 + t1), t1)
    t0c = np.where(cut0, 0.5 * (t0 + t1), t0)
    ls = zscan.LineSigma(cs.volumes, o, d, t0c, t1c)
    # (on lines: the rotated cloud at least; the other's lines may keep most bulges live)
    assert any(rc is not None for _, rc, _, _, _ in ls.parts) == on_lines
    t = t0[:, None] + (t1 - t0)[:, None] * rng.random((n, k))
    rows = np.arange(n)
    want = sigma_world(scene, (o[:, None, :] + t[..., None] * d[:, None, :]).reshape(-1, 3),
                       look).reshape(n, k)
    want[(t > t1c[:, None]) | (t < t0c[:, None])] = 0.0
    assert (want > 0).mean() > 0.2 and (want[cut] > 0).any() and (want[cut0] > 0).any()
    assert np.any(want >= 69.0)
    got2 = ls(rows, t)
    sel = rng.permutation(n)[:200]
    got1 = ls(np.repeat(sel, k), t[sel].reshape(-1)).reshape(200, k)
    # a point within round-off of a hard boundary may fall either side: at most a handful
    for got, w in ((got2, want), (got1, want[sel])):
        off = np.abs(got - w) > 1e-9 * (1 + np.abs(w))
        assert off.sum() <= 2
        assert np.allclose(got[~off], w[~off], rtol=1e-9, atol=1e-9)
