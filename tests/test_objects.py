"""Compiled objects: F's gradient and the perturbations' support boxes against direct checks."""

import numpy as np

from fclouds import scene as sc
from fclouds.objects import compile_scene


def _object(perts, radii=(1.0, 0.8, 0.6), edge=0.0, shift=0.0):
    """The compiled ellipsoid of radii with perturbations perts, soft edge edge, moved shift
    along x."""
    data = {"format": "functional-clouds", "version": 1,
            "camera": {"type": "perspective", "fov_y_deg": 40, "width": 8, "height": 8,
                       "matrix_world": [[1, 0, 0, 0], [0, 0, -1, -5], [0, 1, 0, 0], [0, 0, 0, 1]]},
            "objects": [{"primitive": {"type": "ellipsoid", "radii": list(radii)},
                         "perturbations": perts,
                         "matrix_world": [[1, 0, 0, shift], [0, 1, 0, 0], [0, 0, 1, 0],
                                          [0, 0, 0, 1]],
                         "material": {"type": "volume", "density": 1.0, "edge": edge}}]}
    return compile_scene(sc.validate(data)).objects[0]


def _perts(n, seed=3):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        out.append({"center": rng.uniform(-1, 1, 3).tolist(),
                    "radii": rng.uniform(0.1, 0.5, 3).tolist(),
                    "amplitude": float(rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 3.0))})
    return out


def test_gradient_matches_central_differences():
    obj = _object(_perts(40))
    rng = np.random.default_rng(1)
    p = rng.uniform(obj.box[0], obj.box[1], (400, 3))
    h = 1e-6
    fd = np.stack([(obj.F(p + h * e) - obj.F(p - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
    g = obj.gradient(p)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


def test_support_boxes_hold_every_point_of_each_support():
    """Each perturbation's support is the ellipsoid of its centre and radii: its box is centre
    +- radii (analytic), and points sampled around it where Q_i > 0 all lie in the box."""
    perts = _perts(25)
    obj = _object(perts)
    lo, hi, bounded = obj._support_boxes()
    assert bounded.all()
    rng = np.random.default_rng(2)
    for k, pt in enumerate(perts):
        c, r = np.array(pt["center"]), np.array(pt["radii"])
        p = c + rng.uniform(-1.5, 1.5, (40000, 3)) * r
        q = obj.pcoef[k, :6] @ np.stack([p[:, 0] ** 2, p[:, 1] ** 2, p[:, 2] ** 2, p[:, 0] * p[:, 1],
                                         p[:, 0] * p[:, 2], p[:, 1] * p[:, 2]]) \
            + p @ obj.pcoef[k, 6:9] + obj.pcoef[k, 9]
        inside = p[q > 0]
        assert np.all(inside >= lo[k]) and np.all(inside <= hi[k])
        assert len(inside) > 1000
        np.testing.assert_allclose(lo[k], c - r, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(hi[k], c + r, rtol=1e-8, atol=1e-8)


def test_many_perturbations_sum_by_bricks_to_the_definition():
    """With many perturbations F sums per brick only those whose support reaches it: the value
    must be the definition's, F = sum (p/r)^2 - 1 + sum f_i max(1 - |(p - c_i)/r_i|^2, 0)^3."""
    perts = _perts(150)
    obj = _object(perts)
    assert obj.npert >= obj.BRICK_MIN_PERTS
    rng = np.random.default_rng(2)
    p = rng.uniform(obj.box[0], obj.box[1], (6000, 3))
    want = np.sum((p / np.array([1.0, 0.8, 0.6])) ** 2, axis=1) - 1.0
    for q in perts:
        u = 1.0 - np.sum(((p - q["center"]) / np.array(q["radii"])) ** 2, axis=1)
        want += q["amplitude"] * np.maximum(u, 0.0) ** 3
    got = obj.F(p)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_medium_span_holds_every_point_inside():
    """The light grids sample a line only within _medium_span: every point of a line where F <= 0
    (found by dense sampling) must lie inside it, with bulges reaching out of the base, and for
    an object with more bulges than the span solves for (its box instead)."""
    from fclouds.renderer import SPAN_MAX_BULGES, _medium_span
    rng = np.random.default_rng(5)
    for n in (12, SPAN_MAX_BULGES + 20):
        perts = _perts(n, seed=n)
        for q in perts:
            q["center"] = (np.array(q["center"]) * 1.6).tolist()   # bulges beyond the base
        obj = _object(perts)
        o = rng.uniform(-4, 4, (300, 3))
        target = rng.uniform(-1.2, 1.2, (300, 3))
        d = target - o
        lo, hi = _medium_span([obj])(o, d)
        t = np.linspace(-1.0, 2.5, 3501)
        pts = o[:, None, :] + t[None, :, None] * d[:, None, :]
        inside = (obj.F(pts.reshape(-1, 3)) <= 0).reshape(len(o), len(t))
        assert inside.any(axis=1).sum() > 100                      # most lines do cross it
        tt = np.broadcast_to(t, inside.shape)
        assert np.all((tt[inside] >= np.repeat(lo, inside.sum(1)))
                      & (tt[inside] <= np.repeat(hi, inside.sum(1))))
        # and it is not just the whole line
        assert np.all(np.isfinite(lo[inside.any(axis=1)]))


def test_what_an_object_works_out_is_kept_for_its_definition_alone():
    """objects._MEMO: the support boxes, features, band, bricks and chord counts an object works
    out are shared by every compile of the same definition (the next render of the same clouds
    does not work them out again) and by none of a changed one -- a perturbation's amplitude,
    the object's matrix, its soft edge --, each freshly computed equal to what a cold memo gives;
    shared arrays are read-only."""
    from fclouds import objects

    def obj(amp0=-1.5, edge=0.2, shift=0.0):
        perts = _perts(60)
        perts[0] = dict(perts[0], amplitude=amp0)
        return _object(perts, edge=edge, shift=shift)

    def analyses(o):
        return (o._support_boxes(), o._bulge_features(), o.band_thickness(),
                o.perturbations_per_chord((0.3, 0.2, -1.0)), o._brick_lists())

    def same(a, b):
        if isinstance(a, (tuple, list)):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        return np.array_equal(a, b)

    objects.clear_memo()
    a = obj()
    first = analyses(a)
    b = obj()
    assert b._memo is a._memo and same(analyses(b), first)
    slo = b._support_boxes()[0]
    assert not slo.flags.writeable
    for changed in (dict(amp0=-1.4), dict(edge=0.25), dict(shift=0.5)):
        c = obj(**changed)
        assert c._memo is not a._memo and ("band", 8192) not in c._memo
        got = analyses(c)
        objects.clear_memo()
        cold = analyses(obj(**changed))
        assert same(got, cold)
    # and what the changed ones worked out is theirs: the first definition's is as it was
    objects.clear_memo()
    assert same(analyses(obj()), first)
