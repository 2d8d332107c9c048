"""Line-box slab test (quadrics.box_span) against sampling the line; many ellipsoids' coefficients at
once; quadric ranges over convex cells (quadrics.PrincipalForms.cell_range) against sampling."""

import numpy as np

from fclouds import quadrics as qd


def test_box_span_is_where_the_line_is_in_the_box():
    """t in [tmin, tmax] exactly where o + t d lies in the box, by sampling t densely; lines
    parallel to a slab (d = 0 there) inside it, outside it and exactly on its face included."""
    rng = np.random.default_rng(8)
    lo, hi = np.array([-1.0, -0.5, 0.0]), np.array([1.0, 2.0, 0.5])
    n = 400
    o = rng.uniform(-3, 3, (n, 3))
    d = rng.normal(size=(n, 3))
    d[:60, 0] = 0.0                      # parallel to the x slabs
    d[60:90, 1:] = 0.0                   # along x only
    o[:20, 0] = rng.uniform(-0.9, 0.9, 20)   # ... inside the x slab
    o[20:30, 0] = lo[0]                  # ... exactly on its face (inside, closed box)
    o[30:40, 0] = 1.5                    # ... outside it
    tmin, tmax = qd.box_span(o, d, lo, hi)
    t = np.linspace(-20, 20, 40001)
    p = o[:, None, :] + t[None, :, None] * d[:, None, :]
    inside = np.all((p >= lo) & (p <= hi), axis=2)
    step = t[1] - t[0]
    for i in range(n):
        ti = t[inside[i]]
        if len(ti) == 0:
            # a miss, or a chord shorter than the sampling step
            assert tmax[i] < tmin[i] or tmax[i] - tmin[i] < 2 * step
            continue
        assert tmin[i] <= ti.min() + 1e-12 and ti.max() <= tmax[i] + 1e-12
        assert ti.min() - tmin[i] < step + 1e-9 and tmax[i] - ti.max() < step + 1e-9
    assert np.all(tmax[30:40] < tmin[30:40])           # parallel and outside: never inside
    assert inside[:30].any(axis=1).sum() > 5


def test_many_ellipsoid_coefficients_at_once_are_the_ellipsoids():
    """ellipsoid_coefs (every bulge of an object at once) against the definition: the
    perturbation form 1 - sum(((x - c) / r)^2) evaluated directly at random points, and the
    one-at-a-time ellipsoid_coef bit for bit."""
    rng = np.random.default_rng(8)
    c = rng.normal(size=(50, 3))
    r = rng.uniform(0.1, 2.0, (50, 3))
    many = qd.ellipsoid_coefs(c, r, -1.0)
    one_by_one = np.array([qd.ellipsoid_coef(c[k], r[k], -1.0) for k in range(50)])
    assert many.tobytes() == one_by_one.tobytes()
    x = rng.normal(size=(200, 3)) * 2
    direct = 1.0 - (((x[:, None, :] - c[None]) / r[None]) ** 2).sum(axis=2)
    np.testing.assert_allclose(qd.evaluate(many, x), direct, rtol=1e-12, atol=1e-9)


def _hexahedra(rng, P):
    """P convex cells: boxes sheared into frustum-like hexahedra (a perspective cell's shape)."""
    lo = rng.uniform(-2, 2, (P, 3))
    size = rng.uniform(0.05, 1.0, (P, 3))
    unit = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    corners = lo[:, None, :] + unit[None] * size[:, None, :]
    corners[..., :2] *= (1.0 + 0.3 * unit[None, :, 2:3])          # wider at the far end
    return corners


def test_cell_range_bounds_the_quadric_over_the_cell():
    """PrincipalForms.cell_range against the quadric sampled inside each cell (random convex
    combinations of its corners): never outside the range, and not vacuous.  For axis-aligned
    forms (spheres, unrotated ellipsoids) the range from the cells' bounding coordinates
    (box=...) equals the one from the corners bit for bit; rotated forms ignore box."""
    rng = np.random.default_rng(3)
    P, K = 300, 40
    corners = _hexahedra(rng, P)
    box = (corners.min(axis=1), corners.max(axis=1))
    c = rng.normal(size=(K, 3))
    aligned = qd.ellipsoid_coefs(c, rng.uniform(0.2, 1.5, (K, 3)), -1.0)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rotated = np.array([qd.transform_coef(aligned[k], np.block([[R, np.zeros((3, 1))],
                                                                  [np.zeros((1, 3)), np.ones((1, 1))]]))
                        for k in range(K)])
    idx = rng.integers(0, K, P)
    wts = rng.dirichlet(np.ones(8), size=(P, 64))                  # points inside each cell
    pts = np.einsum("pnc,pcj->pnj", wts, corners)
    for coefs, is_aligned in ((aligned, True), (rotated, False)):
        forms = qd.PrincipalForms(coefs)
        assert forms.aligned.all() == is_aligned and (is_aligned or not forms.aligned.any())
        lo, hi = forms.cell_range(corners, index=idx)
        blo, bhi = forms.cell_range(lambda: corners, index=idx, box=box)
        assert lo.tobytes() == blo.tobytes() and hi.tobytes() == bhi.tobytes()
        vals = np.array([qd.evaluate(coefs[idx[p]][None], pts[p])[:, 0] for p in range(P)])
        assert np.all(vals >= lo[:, None] - 1e-9) and np.all(vals <= hi[:, None] + 1e-9)
        assert np.mean(hi - vals.max(axis=1)) < 0.5 * np.mean(hi - lo)
