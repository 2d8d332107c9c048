"""The soft edge's density factor integrated over a step (fclouds.softedge) against brute-force
integrals: the mean of clamp(-F / w, 0, 1) over each step by a fine midpoint sum (20000 points)
of the same F."""

import numpy as np
import pytest

from fclouds import softedge

FINE = (np.arange(20000) + 0.5) / 20000


def fine_mean(F, u0, u1, w):
    """Mean of clamp(-F(u) / w, 0, 1) over [u0, u1] (rows), by 20000 midpoints."""
    u = u0[:, None] + FINE[None, :] * (u1 - u0)[:, None]
    return np.clip(-F(u) / w, 0.0, 1.0).mean(axis=1)


def steps(m, C, seed, ragged=False):
    """Step boundaries (m, C + 1): uniform steps of random length and phase; ragged: a random
    first step (the jitter) and the last ones cut short and zero-length (an interval's end)."""
    rng = np.random.default_rng(seed)
    h = rng.uniform(0.02, 0.3, (m, 1))
    x = np.arange(C + 1)[None, :] * h - rng.uniform(0.0, 1.5, (m, 1))
    if ragged:
        x[:, 1:] -= rng.uniform(0.0, 1.0, (m, 1)) * h          # first step a fraction of h
        end = x[:, 0] + rng.uniform(0.3, 1.0, m) * (x[:, -1] - x[:, 0])
        x = np.minimum(x, end[:, None])
    return x


@pytest.mark.parametrize("scale", [0.02, 1.0, 50.0])
def test_step_mean_is_the_exact_integral_of_a_quadratic(scale):
    """F the quadratic through random (F0, Fm, F1) of magnitude `scale` x the band width:
    steps outside, inside, inside the band, and crossing 0 and -w once, twice or not at all."""
    rng = np.random.default_rng(7)
    n, w = 4000, 0.05
    F0, Fm, F1 = (rng.normal(-0.5 * w, scale * w, n) for _ in range(3))
    F0[:50] = Fm[:50] = F1[:50] = -0.3 * w                   # constant inside the band
    Fm[50:100] = 0.5 * (F0[50:100] + F1[50:100])              # linear
    got = softedge.step_mean(F0.astype(np.float32), Fm.astype(np.float32), F1.astype(np.float32), w)
    assert got.dtype == np.float32
    # the quadratic through the three values, x in [0, 1]
    p = 4 * Fm - 3 * F0 - F1
    q = 2 * (F0 + F1) - 4 * Fm

    def F(x):
        return F0[:, None] + p[:, None] * x + q[:, None] * x * x
    want = fine_mean(F, np.zeros(n), np.ones(n), w)
    # the float32 inputs move F by ~1e-7 relative: at 50 band widths that is ~1e-5 of the band
    assert np.max(np.abs(got - want)) <= 2e-6 + 5e-7 * scale
    assert np.all((got >= 0) & (got <= 1))


@pytest.mark.parametrize("ragged", [False, True], ids=["uniform", "ragged"])
def test_pass_mean_is_exact_for_a_quadratic_along_the_ray(ragged):
    """F = a u^2 + b u + c (the base quadric alone along a ray) from its values at the step
    boundaries only: every step's mean is exact, the pass's ends and short or zero-length last
    steps included, and no step reports a misfit."""
    m, C, w = 600, 8, 0.05
    x = steps(m, C, 1, ragged)
    rng = np.random.default_rng(2)
    a, b, c = rng.uniform(0.1, 3.0, (m, 1)), rng.normal(0, 1, (m, 1)), rng.uniform(-0.4, 0.1, (m, 1))

    def F(u):
        return a[:, :1] * u * u + b[:, :1] * u + c[:, :1]
    s, misfit = softedge.pass_mean(F(x).astype(np.float32), x, w)
    for k in range(C):
        live = x[:, k + 1] > x[:, k]
        rows = np.nonzero(live)[0]
        want = fine_mean(lambda u: a[rows] * u * u + b[rows] * u + c[rows], x[rows, k], x[rows, k + 1], w)
        assert np.max(np.abs(s[rows, k] - want)) < 2e-4, k
    assert np.all(np.nan_to_num(misfit) * (1.0 / w) < 1e-3)
    # a pass's end steps have a neighbour on one side only: unknown where they meet the band
    for k in (0, C - 1):
        assert np.all(np.isnan(misfit[:, k]) | (misfit[:, k] == 0))
        assert np.isnan(misfit[:, k]).any()


def test_pass_mean_reads_a_cubic_midpoint_exactly():
    """A cubic F = k3 u^3 + ... along the ray, even steps h: the two quadratics through a
    step's ends and either neighbour err at its midpoint by -+3/8 k3 h^3, so their mean is exact
    and, where F stays within the band, the step's mean is Simpson's rule of a cubic, exact
    too.  The misfit is their disagreement, 3/4 |k3| h^3."""
    m, C, w = 400, 8, 1e3            # a band wide enough to hold all of F: no clamping
    x = steps(m, C, 4)
    rng = np.random.default_rng(5)
    k3 = rng.normal(0, 2.0, (m, 1))

    def F(u):
        return k3 * u ** 3 + 0.5 * u * u - 500.0
    s, misfit = softedge.pass_mean(F(x), x, w)
    for k in range(1, C - 1):
        want = fine_mean(F, x[:, k], x[:, k + 1], w)
        assert np.max(np.abs(s[:, k] - want)) < 1e-6, k
    h = (x[:, 1] - x[:, 0])[:, None]
    # float32 F of magnitude 500 carries ~3e-5 of round-off into the differences
    assert np.allclose(misfit[:, 1:-1], 0.75 * np.abs(k3) * h ** 3, rtol=1e-3, atol=2e-3)


def test_pass_mean_of_a_zero_length_step_whose_ends_differ_by_round_off():
    """A zero-length step (a ray's interval ended inside the pass, or a refined step padded to
    its group's sub-step count) has one depth at both ends, but F there can come from two
    evaluations that sum the perturbations in different orders (a pass's against a refinement's
    F) and differ by round-off.  Its slope is 0 all the same: every mean is what it is with the
    two values equal, finite (a slope of round-off over the 1e-30 floor of a length made the
    curvature overflow and the image NaN)."""
    m, C, w = 50, 8, 0.05
    rng = np.random.default_rng(7)
    x = np.sort(rng.uniform(0.0, 1.0, (m, C + 1)), axis=1)
    x[:, -3:] = x[:, -3:-2]                      # the last two steps of no length
    F = (rng.uniform(0.5, 2.0, (m, 1)) * (x - 0.5) ** 2 - 0.05).astype(np.float32)
    F[:, -3:] = F[:, -3:-2]
    s_equal, _ = softedge.pass_mean(F, x, w)
    G = F.copy()
    G[:, -1] *= np.float32(1.0 + 1e-6)             # round-off at one end of a zero-length step
    s, misfit = softedge.pass_mean(G, x, w)
    assert np.all(np.isfinite(s)) and np.all(np.isfinite(np.nan_to_num(misfit, nan=0.0)))
    assert np.max(np.abs(s - s_equal)) < 1e-5
