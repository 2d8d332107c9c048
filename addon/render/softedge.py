"""The soft edge: a volume's density factor s = clamp(-F / w, 0, 1) over its band -w < F < 0.

Sampled at a step's midpoint, s errs by more than the midpoint rule's smooth-function error
where the step holds one of the band's ends: s has a kink there (it rises from 0 where F = 0 and
stops at 1 where F = -w).  A band that rises within less than half a step from where a ray's
march starts or ends (the hull of its media: the surface of a thin shell, of a dense core) is
seen at full density by the step's midpoint sample: the thin shell of the benchmark came out too
opaque by most of its error.  ``step_mean`` integrates s over each step instead from F at the
step's two ends and its midpoint: F along a ray is a polynomial (a quadratic for the base quadric
alone), and clamp(g, 0, 1) of the quadratic g through the three values is integrated exactly,
kinks included (Simpson's rule where g stays within [0, 1], the pieces between the crossings of
g = 0 and g = 1 elsewhere).  ``pass_mean`` does it for a pass of steps from F at their
boundaries alone, one evaluation a step.
"""

import numpy as np

#: the most steps crossing the band's ends whose two parts go to one _positive_part call
MERGE_MAX = 4096


def step_mean(F0, Fm, F1, edge):
    """Mean of clamp(-F / w, 0, 1) over steps (arrays of one shape, float32 out) whose F is the
    quadratic through F0, Fm, F1 at the step's start, midpoint and end."""
    f32 = np.float32
    k = f32(-1.0 / edge)
    g0, gm, g1 = (np.ascontiguousarray(x, dtype=f32) * k for x in (F0, Fm, F1))
    return _mean(g0, gm, g1)[0]


def _mean(g0, gm, g1):
    """step_mean in band units g = -F / w (contiguous float32 arrays), with the quadratic's
    range over the step: (mean, lo, hi, reach), lo and hi its samples' least and greatest, by
    at most reach from its own."""
    f32 = np.float32
    # Simpson's rule, exact where g stays within [0, 1] and, clamped, where it stays out of it
    out = np.clip((g0 + f32(4.0) * gm + g1) * f32(1.0 / 6.0), 0.0, 1.0)
    # g(x) = g0 + p x + q x^2 strays beyond its three samples by at most |q| / 16 (its vertex
    # lies within a quarter step of one of them)
    p = f32(4.0) * gm - f32(3.0) * g0 - g1
    q = f32(2.0) * (g0 + g1) - f32(4.0) * gm
    reach = np.abs(q) * f32(1.0 / 16.0)
    lo = np.minimum(np.minimum(g0, g1), gm)
    hi = np.maximum(np.maximum(g0, g1), gm)
    lo_r, hi_r = lo - reach, hi + reach
    cross = np.flatnonzero((lo_r < 1) & (hi_r > 0) & ((lo_r < 0) | (hi_r > 1)))
    if len(cross):
        out.ravel()[cross] = _crossing_mean(g0.ravel()[cross], p.ravel()[cross], q.ravel()[cross],
                                            lo_r.ravel()[cross] < 0, hi_r.ravel()[cross] > 1)
    return out, lo, hi, reach


def _crossing_mean(g0, p, q, below, above):
    """Mean over [0, 1] of clamp(g, 0, 1), g = g0 + p x + q x^2: clamp(g, 0, 1) =
    max(g, 0) - max(g - 1, 0), each the integral of g - level over where it is positive.
    below, above (masks): where g may fall below 0 and rise above 1 on [0, 1]; elsewhere
    max(g, 0) is g, integrated as a quadratic, and max(g - 1, 0) is 0 (a step crossing one
    end of the band: half the root finding).  Both parts in one call of _positive_part up to
    MERGE_MAX steps (its numpy calls, not its elements, are most of its cost on a few hundred
    steps; beyond, the copies cost more)."""
    one = g0.dtype.type(1.0)
    f = g0.dtype.type
    out = g0 + f(0.5) * p + f(1.0 / 3.0) * q
    b = np.flatnonzero(below)
    a = np.flatnonzero(above)
    nb = len(b)
    if nb + len(a) > MERGE_MAX:
        out[b] = _positive_part(g0[b], p[b], q[b])
        out[a] -= _positive_part(g0[a] - one, p[a], q[a])
    elif nb or len(a):
        part = _positive_part(np.concatenate([g0[b], g0[a] - one]),
                              np.concatenate([p[b], p[a]]), np.concatenate([q[b], q[a]]))
        out[b] = part[:nb]
        out[a] -= part[nb:]
    return np.clip(out, 0.0, 1.0)


def _positive_part(c, p, q):
    """Integral over [0, 1] of max(c + p x + q x^2, 0), exactly: the pieces between the roots,
    each counted where its midpoint value is positive (each exact by Simpson's rule)."""
    f = c.dtype.type
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        quad = np.abs(q) > f(1e-6) * (np.abs(c) + np.abs(p))
        disc = p * p - f(4.0) * q * c
        sq = np.sqrt(np.maximum(disc, f(0.0)))
        w = f(-0.5) * (p + np.copysign(sq, p))
        r1 = np.where(quad, w / q, -c / p)
        r2 = np.where(quad & (w != 0), c / w, r1)
        real = np.isfinite(r1) & np.isfinite(r2) & (~quad | (disc > 0))
    a = np.clip(np.minimum(r1, r2), f(0.0), f(1.0))
    b = np.clip(np.maximum(r1, r2), f(0.0), f(1.0))
    a[~real] = 1.0
    b[~real] = 1.0

    # the three pieces side by side, rows of one array: [0, a], [a, b], [b, 1]
    x = np.stack([np.zeros_like(c), a, b, np.ones_like(c)])
    x0, x1 = x[:-1], x[1:]
    xm = f(0.5) * (x0 + x1)
    h0 = c + x0 * (p + x0 * q)
    hm = c + xm * (p + xm * q)
    h1 = c + x1 * (p + x1 * q)
    # Simpson's rule, exact on a quadratic piece (no difference of antiderivatives to cancel:
    # float32 holds); the pieces summed in order
    pieces = ((x1 - x0) * (h0 + f(4.0) * hm + h1) * f(1.0 / 6.0)) * (hm > 0)
    return pieces[0] + pieces[1] + pieces[2]


def pass_mean(Fb, bnd, edge, with_misfit=True):
    """Mean soft factor over each step of a pass from F at its step boundaries alone: Fb, bnd
    (rows, C + 1).  F at a step's midpoint is read from the quadratics through the step's ends
    and the next boundary on either side (their mean where both exist: exact for a cubic F with
    even steps), and step_mean integrates through the three values: exact where F is a
    quadratic along the ray (the base quadric alone), for one evaluation of F per step, as a
    midpoint sample costs.  Returns (mean, misfit): misfit, the two quadratics' disagreement at
    the midpoint (twice what either errs by for a cubic), measures how far F strays from a
    quadratic there (0 where the step, give or take that, stays out of the band; NaN where it
    has a neighbour on one side only; None without with_misfit).

    Column slices of these (rows, 8) arrays are copied out once: numpy runs an operation on a
    slice several times slower than on a whole array."""
    f32 = np.float32
    g = np.asarray(Fb, dtype=f32) * f32(-1.0 / edge)       # in band units: s = clamp(g, 0, 1)
    L = np.diff(bnd, axis=1).astype(f32)
    g0 = np.ascontiguousarray(g[:, :-1])
    g1 = np.ascontiguousarray(g[:, 1:])
    live = L > 0
    # a zero-length step's slope is 0 (its ends' F may come from evaluations summing the
    # perturbations in another order: g0 and g1 can differ by round-off)
    d = np.where(live, (g1 - g0) / np.maximum(L, f32(1e-30)), f32(0.0))
    m, C = L.shape
    # second divided differences at the inner boundaries (between steps j-1 and j), padded
    # with zeros at the pass's ends
    dd = np.zeros((m, C + 1), dtype=f32)
    nb = np.zeros((m, C + 1), dtype=f32)
    both = live[:, :-1] & live[:, 1:]
    dd[:, 1:-1] = np.diff(d, axis=1) / np.maximum(L[:, :-1] + L[:, 1:], f32(1e-30)) * both
    nb[:, 1:-1] = both
    cnt = nb[:, :-1] + nb[:, 1:]
    curv = (dd[:, :-1] + dd[:, 1:]) / np.maximum(cnt, f32(1.0))
    hh = f32(0.25) * L * L                                  # (half a step)^2
    gm = f32(0.5) * (g0 + g1) - curv * hh
    s, lo, hi, reach = _mean(g0, gm, g1)
    if not with_misfit:
        return s, None
    misfit = np.abs(dd[:, 1:] - dd[:, :-1]) * hh
    misfit[cnt < 2] = np.nan
    # no error where the step's g, give or take the misfit, stays out of the band
    reach += np.fmax(misfit, f32(0.0))
    misfit[(lo - reach >= 1) | (hi + reach <= 0)] = 0.0
    return s, misfit * f32(edge)
