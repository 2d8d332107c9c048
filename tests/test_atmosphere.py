"""Fog and layered atmosphere: analytic cases and brute-force quadrature references."""

import numpy as np
import pytest

from fclouds.atmosphere import Atmosphere

EYE = np.zeros((1, 3))
FWD = np.array([[0.0, 1.0, 0.0]])


def composite(atm, o, d, D, surface, sigma=0.0):
    """What the renderer does for a ray ending on a surface of radiance `surface` at distance D."""
    i1, i2 = atm.interval(o, d, np.zeros(len(o)), np.full(len(o), D), np.full(len(o), sigma))
    return i2 + atm.transmittance(o, d, np.full(len(o), D))[:, None] * np.exp(-sigma * D) * surface


@pytest.mark.parametrize("fog,expected_f", [
    ({"type": "linear", "start": 2.0, "end": 12.0}, 0.4),
    ({"type": "exp", "density": 0.15}, np.exp(-0.15 * 8.0)),
    ({"type": "exp2", "density": 0.15}, np.exp(-(0.15 * 8.0) ** 2)),
    ({"type": "exp", "density": 0.15, "start": 3.0}, np.exp(-0.15 * 5.0)),
    ({"type": "exp2", "density": 0.15, "start": 3.0}, np.exp(-(0.15 * 5.0) ** 2)),
])
def test_fog_in_front_of_surface(fog, expected_f):
    col = np.array([0.3, 0.5, 0.9])
    atm = Atmosphere({"fog": dict(fog, color=col.tolist())})
    surf = np.array([1.0, 0.2, 0.0])
    got = composite(atm, EYE, FWD, 8.0, surf)[0]
    want = expected_f * surf + (1 - expected_f) * col
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(atm.transmittance(EYE, FWD, [8.0]), [expected_f], rtol=1e-12)


def test_linear_fog_start_equals_end_is_a_step():
    col = np.array([0.7, 0.7, 0.7])
    atm = Atmosphere({"fog": {"type": "linear", "color": col.tolist(), "start": 5.0, "end": 5.0}})
    surf = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(composite(atm, EYE, FWD, 4.999, surf)[0], surf, rtol=1e-12)
    np.testing.assert_allclose(composite(atm, EYE, FWD, 5.001, surf)[0], col, rtol=1e-12)
    assert np.all(np.isfinite(atm.transmittance(EYE, FWD, [0.0, 5.0, 7.0])))
    # the step is attenuated by a cloud in front of it
    i1, i2 = atm.interval(EYE, FWD, [3.0], [9.0], [0.2])
    np.testing.assert_allclose(i2[0], col * np.exp(-0.2 * 2.0), rtol=1e-12)
    np.testing.assert_allclose(i1[0], (1 - np.exp(-0.2 * 2.0)) / 0.2, rtol=1e-9)


def test_inactive_atmosphere():
    atm = Atmosphere(None)
    assert not atm.active
    i1, i2 = atm.interval(EYE, FWD, [1.0], [3.0], [0.5])
    np.testing.assert_allclose(i1, [(1 - np.exp(-1.0)) / 0.5])
    assert np.all(i2 == 0)


# ----------------------------------------------------------------- layers, brute force
LAYERS = [
    {"altitude": 0.0, "color": [0.2, 0.3, 0.5], "attenuation": 0.30},
    {"altitude": 1.0, "color": [0.4, 0.4, 0.6], "attenuation": 0.10},
    {"altitude": 1.0, "color": [0.9, 0.5, 0.1], "attenuation": 0.50},   # sharp step at z = 1
    {"altitude": 2.5, "color": [0.6, 0.7, 0.9], "attenuation": 0.05},
    {"altitude": 4.0, "color": [1.0, 1.0, 1.0], "attenuation": 0.00},
]


def ref_ac(z, layers):
    """Independent attenuation/colour at altitude z (right-continuous at steps)."""
    alt = np.array([la["altitude"] for la in layers])
    a = np.zeros_like(z)
    c = np.zeros(z.shape + (3,))
    for i in range(len(layers) - 1):
        z0, z1 = alt[i], alt[i + 1]
        if z1 <= z0:
            continue
        m = (z >= z0) & (z < z1)
        t = (z[m] - z0) / (z1 - z0)
        a[m] = layers[i]["attenuation"] * (1 - t) + layers[i + 1]["attenuation"] * t
        c[m] = np.outer(1 - t, layers[i]["color"]) + np.outer(t, layers[i + 1]["color"])
    return a, c


def ode_reference(o, d, D, surface, layers, steps=4_000_000):
    """Solve dL/ds = -a(z(s)) (L - c(z(s))) from the surface back to the eye with `steps` cells of
    constant a, c (midpoint values); each cell's step is exact, so the only error is the O(h)
    (h = D/steps) sampling of a and c.  Written out as the sum it unrolls to."""
    h = D / steps
    s = (np.arange(steps) + 0.5) * h
    a, c = ref_ac(o[2] + s * d[2], layers)
    tau = np.concatenate([[0.0], np.cumsum(a * h)])       # optical depth eye -> cell start
    T = np.exp(-tau)
    return (T[:-1, None] * c * (-np.expm1(-a * h))[:, None]).sum(0) + T[-1] * np.asarray(surface)


@pytest.mark.parametrize("o,d,D", [
    ([0.0, 0.0, -0.5], [0.0, 0.6, 0.8], 4.0),      # crosses z=0 and z=1 (two layers)
    ([0.0, 0.0, 0.3], [0.8, 0.0, 0.6], 7.0),       # crosses three layers and leaves the top
    ([0.0, 0.0, 3.7], [0.0, 0.8, -0.6], 9.0),      # going down through all of them
    ([0.0, 0.0, 1.7], [1.0, 0.0, 0.0], 6.0),       # horizontal inside a layer (dz = 0)
    ([0.0, 0.0, 1.0], [0.0, 1.0, 0.0], 3.0),       # horizontal exactly on the sharp step
    ([0.0, 0.0, 1.2], [0.0, 0.99995, -0.01], 30.0),  # grazing, crosses the step at s = 20
])
def test_layers_against_ode(o, d, D):
    d = np.array(d) / np.linalg.norm(d)
    atm = Atmosphere({"layers": LAYERS})
    surf = np.array([0.05, 0.8, 0.3])
    got = composite(atm, np.array([o]), d[None], D, surf)[0]
    want = ode_reference(np.array(o), d, D, surf, LAYERS)
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-8)


def test_outside_layers_no_atmosphere():
    atm = Atmosphere({"layers": LAYERS})
    o = np.array([[0.0, 0.0, 5.0]])
    t = atm.transmittance(o, FWD, [100.0])
    assert t[0] == 1.0
    i1, i2 = atm.interval(o, FWD, [0.0], [np.inf], [1.0])
    np.testing.assert_allclose(i1, [1.0])
    assert np.all(i2 == 0)


def test_background_gap_to_infinity_is_finite():
    atm = Atmosphere({"layers": LAYERS, "fog": {"type": "exp2", "color": [1, 1, 1], "density": 0.01}})
    o = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5]])
    d = np.array([[0.0, 1.0, 0.0], [0.0, 0.8, 0.6]])
    i1, i2 = atm.interval(o, d, [0.0, 0.0], [np.inf, np.inf], [0.0, 0.0])
    assert np.all(np.isfinite(i2)) and np.all(np.isfinite(i1))
    # energy conservation for a white surface behind a white-ish atmosphere: L <= 1
    L = composite(atm, o, d, 1e6, np.ones(3))
    assert np.all(L <= 1 + 1e-9)


# ------------------------------------------------------------ I1 / I2 brute force
def brute_interval(atm, o, d, s0, s1, sigma, layers, fog, m=20001):
    """Composite Simpson on the pieces between the kinks/jumps (altitude crossings, fog start/end)."""
    br = [s0, s1]
    if layers is not None and d[2] != 0:
        br += [(la["altitude"] - o[2]) / d[2] for la in layers]
    if fog is not None:
        br += [fog.get("start", 0.0), fog.get("end", 100.0)]
    br = np.unique(np.clip(br, s0, s1))
    i1, i2 = 0.0, np.zeros(3)
    for a, b in zip(br[:-1], br[1:]):
        p1, p2 = _simpson_piece(atm, o, d, a, b, s0, sigma, layers, fog, m)
        i1, i2 = i1 + p1, i2 + p2
    return i1, i2


def _simpson_piece(atm, o, d, a0, b0, s0, sigma, layers, fog, m):
    s = np.linspace(a0, b0, m)
    # nudge the ends inside the piece so one-sided values are used at jumps
    eps = (b0 - a0) * 1e-12
    s[0] += eps
    s[-1] -= eps
    oo = np.broadcast_to(o, (m, 3))
    dd = np.broadcast_to(d, (m, 3))
    f = atm.transmittance(oo, dd, s)
    ff = np.ones(m)
    rate = np.zeros(m)
    if fog is not None:
        rho = fog.get("density", 0.0)
        x = np.maximum(s - fog.get("start", 0.0), 0.0)
        if fog["type"] == "exp":
            ff = np.exp(-rho * x)
            rate = np.where(x > 0, rho * ff, 0.0)
        elif fog["type"] == "exp2":
            ff = np.exp(-(rho * x) ** 2)
            rate = 2 * rho * rho * x * ff
        else:
            a, b = fog["start"], fog["end"]
            ff = np.clip((b - s) / (b - a), 0, 1)
            rate = np.where((s > a) & (s < b), 1 / (b - a), 0.0)
    tl = Atmosphere({"layers": layers}).transmittance(oo, dd, s) if layers else np.ones(m)
    g = np.zeros((m, 3))
    if layers is not None:
        a, c = ref_ac(o[2] + s * d[2], layers)
        g += (a * f)[:, None] * c
    if fog is not None:
        g += (rate * tl)[:, None] * np.array(fog["color"])
    e = np.exp(-sigma * (s - s0))
    wts = np.full(m, 1.0)
    wts[1:-1:2], wts[2:-1:2] = 4.0, 2.0
    h = (b0 - a0) / (m - 1)
    return (wts * f * e).sum() * h / 3, (wts[:, None] * g * e[:, None]).sum(0) * h / 3


@pytest.mark.parametrize("fog", [
    None,
    {"type": "exp", "color": [0.5, 0.6, 0.7], "density": 0.2},
    {"type": "exp2", "color": [0.5, 0.6, 0.7], "density": 0.2},
    {"type": "exp", "color": [0.5, 0.6, 0.7], "density": 0.3, "start": 2.5},
    {"type": "exp2", "color": [0.5, 0.6, 0.7], "density": 0.3, "start": 2.5},
    {"type": "linear", "color": [0.5, 0.6, 0.7], "start": 1.0, "end": 6.0},
])
@pytest.mark.parametrize("with_layers", [False, True])
def test_interval_against_quadrature(fog, with_layers):
    if fog is None and not with_layers:
        pytest.skip("nothing to integrate")
    rng = np.random.default_rng(7)
    layers = LAYERS if with_layers else None
    atm = Atmosphere({"fog": fog, "layers": layers})
    for _ in range(6):
        o = np.array([0.0, 0.0, rng.uniform(-0.5, 3.0)])
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        s0 = rng.uniform(0, 3)
        s1 = s0 + rng.uniform(0.1, 6)
        sigma = float(rng.choice([0.0, rng.uniform(0, 2), rng.uniform(5, 60)]))
        i1, i2 = atm.interval(o[None], d[None], [s0], [s1], [sigma])
        r1, r2 = brute_interval(atm, o, d, s0, s1, sigma, layers, fog)
        np.testing.assert_allclose(i1[0], r1, rtol=1e-6, atol=1e-13)
        np.testing.assert_allclose(i2[0], r2, rtol=1e-6, atol=1e-13)


def test_interval_additivity_and_vectorisation():
    """Splitting an interval and compositing the halves gives the same as the whole."""
    atm = Atmosphere({"layers": LAYERS, "fog": {"type": "exp2", "color": [0.8, 0.8, 0.9], "density": 0.05}})
    rng = np.random.default_rng(3)
    n = 50
    o = np.column_stack([rng.normal(size=n), rng.normal(size=n), rng.uniform(-1, 5, n)])
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s0, s1, sm = np.zeros(n), rng.uniform(1, 20, n), None
    sm = s1 * rng.uniform(0.1, 0.9, n)
    sig = rng.uniform(0, 3, n)
    a1, a2 = atm.interval(o, d, s0, s1, sig)
    b1, b2 = atm.interval(o, d, s0, sm, sig)
    c1, c2 = atm.interval(o, d, sm, s1, sig)
    tb = np.exp(-sig * sm)
    np.testing.assert_allclose(a1, b1 + tb * c1, rtol=1e-9)
    np.testing.assert_allclose(a2, b2 + tb[:, None] * c2, rtol=1e-9, atol=1e-15)
    # one ray at a time gives the same numbers
    for i in (0, 17, 49):
        e1, e2 = atm.interval(o[i:i + 1], d[i:i + 1], s0[i:i + 1], s1[i:i + 1], sig[i:i + 1])
        np.testing.assert_allclose(e1, a1[i:i + 1], rtol=1e-9)
        np.testing.assert_allclose(e2, a2[i:i + 1], rtol=1e-9, atol=1e-15)


def test_dense_cloud_interval_is_accurate():
    atm = Atmosphere({"layers": LAYERS})
    o = np.array([[0.0, 0.0, 0.5]])
    d = np.array([[0.0, 0.6, 0.8]])
    sigma = 500.0
    i1, i2 = atm.interval(o, d, [1.0], [3.0], [sigma])
    f0 = atm.transmittance(o, d, [1.0])[0]
    a, c = ref_ac(np.array([0.5 + 0.8]), LAYERS)
    # for a very dense interval only the first ~1/sigma matters
    np.testing.assert_allclose(i1[0], f0 / sigma, rtol=5e-3)
    np.testing.assert_allclose(i2[0], (a[0] * f0 / sigma) * c[0], rtol=5e-3)


@pytest.mark.parametrize("fog", [
    None,
    {"type": "exp", "color": [0.5, 0.6, 0.7], "density": 0.3, "start": 2.5},
    {"type": "exp2", "color": [0.5, 0.6, 0.7], "density": 0.3, "start": 2.5},
    {"type": "linear", "color": [0.5, 0.6, 0.7], "start": 1.0, "end": 6.0},
])
@pytest.mark.parametrize("with_layers", [False, True])
def test_short_steps_match_the_exact_interval(fog, with_layers):
    """Atmosphere.steps (the marched Z-scan's steps inside clouds) against the exact interval of
    every step: within 0.5 % of the largest step's value at steps of 0.1 (atmospheric extinction
    up to ~1.5 here), and second order — halving the steps cuts the error by 3x or more.  Rows
    whose steps cross a layer altitude, the fog's start or the linear fog's end, or hold a fog
    optical depth above 0.2 in a step, are flagged (not ok) and left to the exact interval."""
    if fog is None and not with_layers:
        pytest.skip("nothing to integrate")
    atm = Atmosphere({"fog": fog, "layers": LAYERS if with_layers else None})
    rng = np.random.default_rng(11)
    m, C = 300, 8
    o = np.column_stack([np.zeros(m), np.zeros(m), rng.uniform(-0.5, 4.5, m)])
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s0 = rng.uniform(0.0, 8.0, m)
    sigma = rng.choice([0.0, 1.0, 8.0], size=(m, C)) * rng.uniform(0.5, 1.0, (m, C))
    frac = rng.uniform(0.2, 1.0, (m, C))
    out = []
    for h in (0.1, 0.05):
        s = np.concatenate([s0[:, None], s0[:, None] + np.cumsum(h * frac, axis=1)], axis=1)
        i1, i2, ok = atm.steps(o, d, s, sigma)
        rr = np.repeat(np.arange(m), C)
        e1, e2 = atm.interval(o[rr], d[rr], s[:, :-1].ravel(), s[:, 1:].ravel(), sigma.ravel())
        e1, e2 = e1.reshape(m, C), e2.reshape(m, C, 3)
        # left to the exact interval: rows crossing a layer altitude, the fog's start or the
        # linear fog's end, or where the fog's optical depth over a step exceeds 0.2
        sa, sb = s[:, 0], s[:, -1]
        crosses = np.zeros(m, dtype=bool)
        if with_layers:
            za, zb = o[:, 2] + sa * d[:, 2], o[:, 2] + sb * d[:, 2]
            for la in LAYERS:
                crosses |= (za - la["altitude"]) * (zb - la["altitude"]) < 0
        if fog is not None:
            for x in (fog["start"], fog["end"] if fog["type"] == "linear" else np.inf):
                crosses |= (sa < x) & (sb > x)
            fs = atm._fog_f(s)
            with np.errstate(divide="ignore", invalid="ignore"):
                crosses |= np.any(np.log(fs[:, :-1] / fs[:, 1:]) > 0.2, axis=1)
        assert np.array_equal(~ok, crosses)
        assert ok.sum() >= m // 3
        assert np.isfinite(i1[ok]).all() and np.isfinite(i2[ok]).all()
        d1 = np.abs(i1 - e1) / np.abs(e1[ok]).max()
        d2 = np.abs(i2 - e2).max(axis=2) / np.abs(e2[ok]).max()
        out.append((ok, np.maximum(d1, d2).max(axis=1)))
        assert out[-1][1][ok].max() <= 5e-3, (h, out[-1][1][ok].max())
    both = out[0][0] & out[1][0]
    errs = [out[0][1][both].max(), out[1][1][both].max()]
    assert errs[1] <= errs[0] / 3 or errs[0] < 1e-9, errs
