"""Independent truths for the hard-case suite (tests/test_hard_cases.py).

Everything here is written from docs/scene-format.md alone: pixel-centre rays, analytic chords of
ellipsoids and boxes, chords of arbitrary F by fine sampling + bisection along each ray, an
independent trilinear grid lookup, and a brute-force midpoint march.  Nothing is imported from the
renderer (the noise texture's baked grid is the one exception, taken in the test itself)."""

import math

import numpy as np

from fclouds import scene as sc

from reference import look_at


# ---------------------------------------------------------------------------------- scenes
def translate(M, t):
    M = np.array(M, dtype=float)
    M[:3, 3] += np.asarray(t, float)
    return M.tolist()


def persp(pos, at, fov=40.0, w=32, h=24, near=0.01, far=1000.0, up=(0, 0, 1), **kw):
    c = {"type": "perspective", "fov_y_deg": float(fov), "matrix_world": look_at(pos, at, up),
         "width": w, "height": h, "near": near, "far": far}
    c.update(kw)
    return c


def ortho(pos, at, height, w=32, h=24, near=0.0, far=1000.0, up=(0, 0, 1), **kw):
    c = {"type": "orthographic", "ortho_height": float(height), "matrix_world": look_at(pos, at, up),
         "width": w, "height": h, "near": near, "far": far}
    c.update(kw)
    return c


def make_scene(objects, cam, base_dir=None, ambient=1.0, **extra):
    """Ambient-lit (colour `ambient`), black background, no early termination."""
    data = {"format": "functional-clouds", "version": 1, "camera": cam, "objects": objects,
            "lights": [{"type": "ambient", "color": [ambient] * 3}] if ambient else [],
            "render": {"transmittance_epsilon": 0.0}}
    for k, v in extra.items():
        if k == "render":
            data["render"].update(v)
        else:
            data[k] = v
    return sc.validate(data, base_dir=base_dir)


def with_render(scene, **render):
    s = dict(scene)
    s["render"] = dict(scene["render"], **render)
    return sc.validate(s)


def volume(density=1.0, **kw):
    m = {"type": "volume", "density": float(density), "albedo": [1, 1, 1]}
    m.update(kw)
    return m


def ellipsoid(radii, M=None, density=1.0, **kw):
    return {"name": "e", "matrix_world": (np.eye(4) if M is None else np.asarray(M)).tolist(),
            "primitive": {"type": "ellipsoid", "radii": [float(r) for r in radii]},
            "material": volume(density, **kw)}


# ---------------------------------------------------------------------------------- rays
def pixel_rays(cam):
    """World rays through pixel centres straight from the doc's formula (with lens shift):
    x = (i + 1/2 - W/2) s + sx L s, y = (H/2 - (j + 1/2)) s + sy L s.
    Returns origins (n, 3), unit directions (n, 3), camera depth per unit length (n,);
    pixel index n = j * W + i (row 0 = top)."""
    W, H = cam["width"], cam["height"]
    L = max(W, H)
    sx, sy = cam.get("shift", [0.0, 0.0])
    M = np.asarray(cam["matrix_world"], float)
    R = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0)
    eye = M[:3, 3]
    jj, ii = np.mgrid[0:H, 0:W]
    ii, jj = ii.ravel().astype(float), jj.ravel().astype(float)
    if cam["type"] == "perspective":
        s = 2 * math.tan(math.radians(cam["fov_y_deg"]) / 2) / H
    else:
        s = cam["ortho_height"] / H
    x = (ii + 0.5 - W / 2) * s + sx * L * s
    y = (H / 2 - (jj + 0.5)) * s + sy * L * s
    if cam["type"] == "perspective":
        dc = np.stack([x, y, -np.ones_like(x)], 1)
        dpl = 1 / np.linalg.norm(dc, axis=1)
        d = dc @ R.T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(eye, d.shape).copy()
    else:
        o = np.stack([x, y, np.zeros_like(x)], 1) @ R.T + eye
        d = np.broadcast_to(-R[:, 2], o.shape).copy()
        dpl = np.ones(len(x))
    return o, d, dpl


def clip_range(cam):
    """Per-ray distance range [lo, hi] allowed by the camera's near/far depths."""
    _, _, dpl = pixel_rays(cam)
    return cam["near"] / dpl, cam["far"] / dpl


def ellipsoid_interval(o, d, M, radii):
    """Entry/exit distances of rays through the ellipsoid (radii) placed by M; (inf, -inf) if
    missed.  Solved in a numerically careful form (no cancellation at grazing)."""
    M = np.asarray(M, float)
    Minv = np.linalg.inv(M)
    r = np.asarray(radii, float)
    oo = (o @ Minv[:3, :3].T + Minv[:3, 3]) / r
    dd = (d @ Minv[:3, :3].T) / r
    a = (dd * dd).sum(1)
    # shift the origin to the closest point of the (object-space) line to the centre
    tc = -(oo * dd).sum(1) / a
    pc = oo + tc[:, None] * dd
    h = 1 - (pc * pc).sum(1)
    s0 = np.full(len(a), np.inf)
    s1 = np.full(len(a), -np.inf)
    m = h > 0
    q = np.sqrt(h[m] / a[m])
    s0[m] = tc[m] - q
    s1[m] = tc[m] + q
    return s0, s1


def ellipsoid_chord(cam, M, radii, o=None, d=None):
    """Analytic chord (world length) of every pixel ray of cam, clipped to [near, far]."""
    if o is None:
        o, d, _ = pixel_rays(cam)
    lo, hi = clip_range(cam)
    s0, s1 = ellipsoid_interval(o, d, M, radii)
    return np.clip(np.minimum(s1, hi) - np.maximum(s0, lo), 0, None), s0, s1


# ---------------------------------------------------------------------------------- F
def general(c, p):
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    g = lambda k: c.get(k, 0.0)
    return (g("xx") * x * x + g("yy") * y * y + g("zz") * z * z + g("xy") * x * y
            + g("xz") * x * z + g("yz") * y * z + g("x") * x + g("y") * y + g("z") * z + g("c"))


def F_object(obj, p):
    """F of an object at object-space points (..., 3), from the format's formulas."""
    prim = obj["primitive"]
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    k = prim["type"]
    if k == "ellipsoid":
        a, b, c = prim["radii"]
        F = (x / a) ** 2 + (y / b) ** 2 + (z / c) ** 2 - 1
    elif k == "general":
        F = general(prim["coefficients"], p)
    else:
        raise NotImplementedError(k)
    for pt in obj.get("perturbations", []):
        if "quadric" in pt and pt["quadric"] is not None:
            q = general(pt["quadric"], p)
        else:
            q = 1 - (((p - np.asarray(pt["center"])) / np.asarray(pt["radii"])) ** 2).sum(-1)
        F = F + pt["amplitude"] * np.maximum(q, 0) ** 3
    return F


def to_object(obj, pw):
    Minv = np.linalg.inv(np.asarray(obj["matrix_world"], float))
    return pw @ Minv[:3, :3].T + Minv[:3, 3]


def chord_by_roots(obj, o, d, s0, s1, n=20000, iters=60, chunk=64):
    """Length of {s in [s0, s1] : F(o + s d) <= 0} per ray: F sampled at n+1 points, every sign
    change refined by bisection (iters halvings), the inside length summed exactly per cell.
    Exact up to features narrower than (s1 - s0)/n that hold two crossings in one cell."""
    nr = len(o)
    out = np.zeros(nr)
    s0 = np.broadcast_to(np.asarray(s0, float), (nr,))
    s1 = np.broadcast_to(np.asarray(s1, float), (nr,))
    k = np.arange(n + 1) / n
    for a in range(0, nr, chunk):
        sl = slice(a, a + chunk)
        ss = s0[sl, None] + k[None, :] * (s1[sl] - s0[sl])[:, None]          # (m, n+1)
        pw = o[sl, None, :] + ss[..., None] * d[sl, None, :]
        F = F_object(obj, to_object(obj, pw))
        inside = F <= 0
        ds = (s1[sl] - s0[sl]) / n
        both = inside[:, 1:] & inside[:, :-1]
        L = both.sum(1) * ds
        ri, ci = np.nonzero(inside[:, 1:] != inside[:, :-1])
        if len(ri):
            lo = ss[ri, ci].copy()
            hi = ss[ri, ci + 1].copy()
            in_lo = inside[ri, ci]
            for _ in range(iters):
                mid = 0.5 * (lo + hi)
                fm = F_object(obj, to_object(obj, o[a + ri] + mid[:, None] * d[a + ri])) <= 0
                go_hi = fm == in_lo          # mid on the same side as lo: the root is above
                lo = np.where(go_hi, mid, lo)
                hi = np.where(go_hi, hi, mid)
            root = 0.5 * (lo + hi)
            part = np.where(in_lo, root - ss[ri, ci], ss[ri, ci + 1] - root)
            np.add.at(L, ri, part)
        out[sl] = L
    return out


# ---------------------------------------------------------------------------------- textures
def grid_lookup(grid, size, p, wrap="repeat"):
    """Trilinear lookup of a grid texture per the doc: value [i] at -size/2 + (i + 1/2) size/n."""
    grid = np.asarray(grid, float)
    n = np.asarray(grid.shape, float)
    g = p / np.asarray(size, float) * n + n / 2 - 0.5          # continuous index coordinates
    if wrap == "clamp":
        g = np.clip(g, 0, n - 1)
    i0 = np.floor(g)
    f = g - i0
    i0 = i0.astype(np.int64)
    out = 0.0
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                idx = [i0[..., 0] + dx, i0[..., 1] + dy, i0[..., 2] + dz]
                for ax in range(3):
                    if wrap == "repeat":
                        idx[ax] = np.mod(idx[ax], grid.shape[ax])
                    else:
                        idx[ax] = np.clip(idx[ax], 0, grid.shape[ax] - 1)
                w = (f[..., 0] if dx else 1 - f[..., 0]) * (f[..., 1] if dy else 1 - f[..., 1]) \
                    * (f[..., 2] if dz else 1 - f[..., 2])
                out = out + w * grid[idx[0], idx[1], idx[2]]
    return out


# ---------------------------------------------------------------------------------- march
def sigma_of(obj, pw, texture=None):
    """sigma of one volume object at world points (..., 3) (texture: callable on object points)."""
    p = to_object(obj, pw)
    F = F_object(obj, p)
    mat = obj["material"]
    w = mat.get("edge", 0.0)
    s = np.clip(-F / w, 0, 1) if w > 0 else (F <= 0).astype(float)
    if obj.get("bounds"):
        lo, hi = np.asarray(obj["bounds"]["min"]), np.asarray(obj["bounds"]["max"])
        s = s * np.all((p >= lo) & (p <= hi), axis=-1)
    if texture is not None:
        t = texture(p)
        s = s * (1 - t if mat.get("texture_mode") == "inverse" else t)
    return mat["density"] * s


def march(obj, o, d, s0, s1, n, texture=None, chunk=256):
    """Brute force, albedo-1 volume under ambient 1, black background: midpoint rule with n
    steps over [s0, s1] per ray.  Returns alpha = radiance (n_rays,)."""
    nr = len(o)
    s0 = np.broadcast_to(np.asarray(s0, float), (nr,))
    s1 = np.broadcast_to(np.asarray(s1, float), (nr,))
    tau = np.zeros(nr)
    k = (np.arange(n) + 0.5) / n
    for a in range(0, nr, chunk):
        sl = slice(a, a + chunk)
        ss = s0[sl, None] + k[None, :] * (s1[sl] - s0[sl])[:, None]
        pw = o[sl, None, :] + ss[..., None] * d[sl, None, :]
        sig = sigma_of(obj, pw.reshape(-1, 3), texture).reshape(ss.shape)
        tau[sl] = sig.sum(1) * (s1[sl] - s0[sl]) / n
    return -np.expm1(-tau)


# ---------------------------------------------------------------------------------- checks
def assert_sane(res):
    """Finite everywhere; 0 <= T <= 1; alpha in [0, 1]; alpha == 1 - T; radiance >= 0."""
    for name in ("rgba", "depth", "transmittance"):
        a = np.asarray(getattr(res, name))
        assert np.all(np.isfinite(a)), f"{name} has NaN/Inf"
    T = res.transmittance
    assert T.min() >= 0.0 and T.max() <= 1.0, f"T out of [0, 1]: [{T.min()}, {T.max()}]"
    A = res.rgba[..., 3]
    assert A.min() >= 0.0 and A.max() <= 1.0, f"alpha out of [0, 1]: [{A.min()}, {A.max()}]"
    assert np.abs(A - (1 - T)).max() <= 1e-6
    assert res.rgba[..., :3].min() >= 0.0


def alpha_of(res):
    return res.rgba[..., 3].astype(np.float64).ravel()


def rel_rmse(res, ref_rgba):
    """The tolerance metric of docs/scene-format.md: RMSE of linear RGBA over all pixels and
    channels, relative to the mean of the reference image's RGBA."""
    got = res.rgba.reshape(-1, 4).astype(np.float64)
    ref = np.asarray(ref_rgba, float).reshape(-1, 4)
    return float(np.sqrt(np.mean((got - ref) ** 2)) / np.mean(ref))


def rgba_from_alpha(alpha):
    """Albedo-1 medium, ambient 1, black background: RGB = alpha."""
    a = np.asarray(alpha, float).ravel()
    return np.stack([a, a, a, a], 1)
