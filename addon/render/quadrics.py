"""Quadric forms: value, gradient, polynomial coefficients along rays, interval bounds.

A quadric is Q(x) = x^T A x + b.x + c with A symmetric, stored as the ten coefficients
``[xx, yy, zz, xy, xz, yz, x, y, z, c]`` (the scene description's ``general`` form), so that
Q(x) = phi(x) . coef with phi(x) = [x^2, y^2, z^2, xy, xz, yz, x, y, z, 1].  Every evaluation of
many quadrics at many points is therefore one matrix product.

Along a ray p(u) = p0 + u d every quadric is a polynomial a u^2 + b u + c whose coefficients are
again matrix products (``ray_coefficients``); its range over [u0, u1] is exact (``quadratic_range``).

Over a convex cell (given by its corners) a quadric is bounded through its principal-axes form
Q = sum_k lam_k (w_k - m_k)^2 + sum_k l_k w_k + c' with w_k = v_k . x linear: the range of a linear
form over a convex polytope is attained at its corners, so each term is bounded exactly and the sum
conservatively (``PrincipalForms.cell_range``).
"""

import numpy as np

COEFF_NAMES = ("xx", "yy", "zz", "xy", "xz", "yz", "x", "y", "z", "c")


def transform(points, L, t=None):
    """points (..., 3) -> points @ L.T + t (one matrix product: 2.6x faster than three
    broadcast multiply-adds at 16 k points with BLAS on one thread, as during renders)."""
    out = np.asarray(points) @ np.asarray(L).T
    if t is not None:
        out += t
    return out


def coefficients_from_dict(d):
    return np.array([float(d.get(k, 0.0)) for k in COEFF_NAMES], dtype=np.float64)


_A_INDEX = np.array([[0, 3, 4], [3, 1, 5], [4, 5, 2]])
_A_SCALE = np.array([[1.0, 0.5, 0.5], [0.5, 1.0, 0.5], [0.5, 0.5, 1.0]])


def matrix_parts(coef):
    """(A, b, c) of a coefficient vector (..., 10): A symmetric (..., 3, 3) (the cross terms
    halved), b (..., 3), c (...)."""
    coef = np.asarray(coef, dtype=np.float64)
    return coef[..., _A_INDEX] * _A_SCALE, coef[..., 6:9], coef[..., 9]


def coef_from_parts(A, b, c):
    A = np.asarray(A, dtype=np.float64)
    return np.array([A[0, 0], A[1, 1], A[2, 2], 2 * A[0, 1], 2 * A[0, 2], 2 * A[1, 2],
                     b[0], b[1], b[2], c], dtype=np.float64)


def ellipsoid_coef(center, radii, sign=1.0):
    """sign * ((x-c)/r)^2 summed - sign: sign=+1 gives the ellipsoid primitive (negative inside),
    sign=-1 the perturbation form 1 - sum((x-c)/r)^2 (positive inside)."""
    center = np.asarray(center, dtype=np.float64)
    inv = 1.0 / np.asarray(radii, dtype=np.float64) ** 2
    A = np.diag(inv) * sign
    b = -2.0 * center * inv * sign
    c = (np.sum(center ** 2 * inv) - 1.0) * sign
    return coef_from_parts(A, b, c)


def ellipsoid_coefs(centers, radii, sign=1.0):
    """ellipsoid_coef of many (centers, radii (n, 3)) at once: (n, 10), the same values."""
    center = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    inv = 1.0 / np.asarray(radii, dtype=np.float64).reshape(-1, 3) ** 2
    out = np.empty((len(center), 10))
    out[:, 0:3] = inv * sign
    out[:, 3:6] = 2 * (0.0 * sign)
    out[:, 6:9] = -2.0 * center * inv * sign
    out[:, 9] = (np.sum(center ** 2 * inv, axis=1) - 1.0) * sign
    return out


def transform_coef(coef, M):
    """Coefficients of Q(M x) for an affine 4x4 (or 3x4) matrix M: the quadric expressed in the
    frame whose points map to Q's frame through M."""
    A, b, c = matrix_parts(coef)
    L = np.asarray(M, dtype=np.float64)[:3, :3]
    t = np.asarray(M, dtype=np.float64)[:3, 3]
    A2 = L.T @ A @ L
    b2 = L.T @ (2 * A @ t + b)
    c2 = t @ A @ t + b @ t + c
    return coef_from_parts(A2, b2, c2)


def phi(points):
    """Monomial features (n, 10) of points (n, 3)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    return np.stack([x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, np.ones_like(x)], axis=1)


def evaluate(coefs, points):
    """Values (n, K) of K quadrics (K, 10) at points (n, 3)."""
    return phi(points) @ np.asarray(coefs).T


def gradient(coef, points):
    """Gradient (n, 3) of one quadric (10,) at points (n, 3)."""
    A, b, _ = matrix_parts(coef)
    return 2.0 * points @ A + b


def frame(w):
    """Orthonormal (u, v, w) with w the given direction (normalised): u, v span the plane
    across it (light grids' columns, the patches of parallel shadow rays)."""
    w = np.asarray(w, dtype=np.float64)
    w = w / np.linalg.norm(w)
    e = np.zeros(3)
    e[int(np.argmin(np.abs(w)))] = 1.0
    u = np.cross(w, e)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    return u, v, w


def ray_features(p0, d):
    """What ray_coefficients multiplies the quadrics' coefficients by, for rays p0 + u d (n, 3):
    (f2 (6, n), f1 (6, n), f0 (10, n), d (3, n)); computed once for several sets of quadrics."""
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    px, py, pz = p0[:, 0], p0[:, 1], p0[:, 2]
    f2 = np.stack([dx * dx, dy * dy, dz * dz, dx * dy, dx * dz, dy * dz])
    f1 = np.stack([2 * px * dx, 2 * py * dy, 2 * pz * dz,
                   px * dy + py * dx, px * dz + pz * dx, py * dz + pz * dy])
    f0 = np.stack([px * px, py * py, pz * pz, px * py, px * pz, py * pz, px, py, pz,
                   np.ones_like(px)])
    return f2, f1, f0, np.stack([dx, dy, dz])


def ray_coefficients(coefs, p0, d, features=None):
    """Polynomial coefficients of K quadrics along n rays p(u) = p0 + u d.

    Returns (a, b, c), each (K, n) (one quadric's values contiguous along the rays):
    Q_k(p0 + u d) = a u^2 + b u + c.  features: ray_features(p0, d), when already at hand."""
    coefs = np.asarray(coefs)
    f2, f1, f0, lin = ray_features(p0, d) if features is None else features
    quad = coefs[:, :6]                        # (K, 6)
    return quad @ f2, quad @ f1 + coefs[:, 6:9] @ lin, coefs @ f0


_CORNER_SEL = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=bool)


def box_corners(lo, hi):
    """The 8 corners of boxes [lo, hi]: (8, 3) for one box (lo, hi (3,)), (n, 8, 3) for n
    (lo, hi (n, 3)); x slowest, z fastest."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return np.where(_CORNER_SEL, hi[..., None, :], lo[..., None, :])


def box_span(o, d, lo, hi):
    """Parameter range [tmin, tmax] of the lines o + t d (n, 3) inside the box [lo, hi] (slab
    method; a line parallel to a slab is inside it all along or nowhere; tmin > tmax: misses).
    Axis by axis on contiguous copies of the columns (faster than (n, 3) temporaries)."""
    t0 = np.full(len(o), -np.inf)
    t1 = np.full(len(o), np.inf)
    for ax in range(3):
        oa = np.ascontiguousarray(o[:, ax])
        da = np.ascontiguousarray(d[:, ax])
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ta = (lo[ax] - oa) / da
            tb = (hi[ax] - oa) / da
        near = np.minimum(ta, tb)
        far = np.maximum(ta, tb)
        par = da == 0
        if par.any():
            inside = (oa[par] >= lo[ax]) & (oa[par] <= hi[ax])
            near[par] = np.where(inside, -np.inf, np.inf)
            far[par] = np.where(inside, np.inf, -np.inf)
        np.maximum(t0, near, out=t0)
        np.minimum(t1, far, out=t1)
    return t0, t1


def quadratic_range(a, b, c, u0, u1):
    """Exact range of a u^2 + b u + c over [u0, u1] (arrays broadcast)."""
    v0 = (a * u0 + b) * u0 + c
    v1 = (a * u1 + b) * u1 + c
    lo = np.minimum(v0, v1)
    hi = np.maximum(v0, v1)
    with np.errstate(divide="ignore", invalid="ignore"):
        us = -b / (2 * a)
    inside = (a != 0) & (us > u0) & (us < u1)
    if np.any(inside):
        vs = c - b * b / (4 * np.where(a != 0, a, 1.0))
        lo = np.where(inside & (a > 0), np.minimum(lo, vs), lo)
        hi = np.where(inside & (a < 0), np.maximum(hi, vs), hi)
    return lo, hi


def square_range(lo, hi):
    """Exact range of x^2 for x in [lo, hi]."""
    alo, ahi = np.abs(lo), np.abs(hi)
    top = np.maximum(alo, ahi) ** 2
    bot = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(alo, ahi) ** 2)
    return bot, top


class PrincipalForms:
    """Principal-axes forms of K quadrics for conservative bounds over convex cells."""

    def __init__(self, coefs):
        coefs = np.atleast_2d(np.asarray(coefs, dtype=np.float64))
        A, b, c = matrix_parts(coefs)
        lam, V = np.linalg.eigh(A)                       # A = V diag(lam) V^T, columns of V
        self.V = np.ascontiguousarray(np.swapaxes(V, -1, -2))   # (K, 3 forms, 3): rows v_k
        bp = np.einsum("kij,kj->ki", self.V, b)          # v_k . b
        scale = np.max(np.abs(lam), axis=1, keepdims=True)
        nz = np.abs(lam) > 1e-7 * np.where(scale > 0, scale, 1.0)
        safe = np.where(nz, lam, 1.0)
        self.m = np.where(nz, -bp / (2 * safe), 0.0)      # centre of the completed square
        self.lam = lam                                    # quadratic weight of each form
        self.lin = np.where(nz, 0.0, bp)                  # linear weight where lam ~ 0
        self.const = c - np.sum(np.where(nz, lam * self.m ** 2, 0.0), axis=1)
        self.nz = nz
        # forms along a coordinate axis (spheres, unrotated ellipsoids): their range over a cell
        # is the range of that coordinate over its corners, its bounding box
        a = np.abs(self.V)
        self.aligned = np.all((a.max(axis=2) == 1.0) & ((a > 0).sum(axis=2) == 1), axis=1)
        self.axis = np.argmax(a, axis=2)                                  # (K, 3 forms)
        self.sign = np.take_along_axis(self.V, self.axis[..., None], axis=2)[..., 0]

    def cell_range(self, corners, index=None, box=None):
        """Range of quadric ``index[p]`` over the convex hull of ``corners[p]`` (P, 8, 3).

        With index None, all K quadrics over every cell: corners (P, 8, 3) -> (P, K).  box:
        (lo, hi) (P, 3), the corners' least and greatest coordinates, and corners a callable
        giving them: where every quadric indexed is axis-aligned the corners are not needed
        (the same ranges, without gathering eight corners a quadric)."""
        if index is not None and box is not None and np.all(self.aligned[index]):
            ax, sg = self.axis[index], self.sign[index]                   # (P, 3)
            xlo = np.take_along_axis(box[0], ax, axis=1)
            xhi = np.take_along_axis(box[1], ax, axis=1)
            wlo = np.where(sg > 0, xlo, -xhi)
            whi = np.where(sg > 0, xhi, -xlo)
            return self._range(wlo, whi, index)
        if callable(corners):
            corners = corners()
        if index is None:
            w = np.einsum("pcj,kfj->pkfc", corners, self.V)   # (P, K, 3, 8)
        else:
            w = np.einsum("pcj,pfj->pfc", corners, self.V[index])   # (P, 3, 8)
        return self._range(w.min(axis=-1), w.max(axis=-1), index)

    def _range(self, wlo, whi, index):
        """The range from each form's range [wlo, whi] of its coordinate."""
        if index is None:
            lam, m, lin, nz, const = self.lam, self.m, self.lin, self.nz, self.const
        else:
            lam, m, lin, nz, const = (self.lam[index], self.m[index], self.lin[index],
                                      self.nz[index], self.const[index])
        # quadratic terms lam (w - m)^2 where lam != 0, linear terms lin w otherwise; where lam is
        # tiny but not zero its quadratic part is kept too (conservatively, as lam w^2)
        slo, shi = square_range(wlo - m, whi - m)
        qlo = np.where(lam >= 0, lam * slo, lam * shi)
        qhi = np.where(lam >= 0, lam * shi, lam * slo)
        s2lo, s2hi = square_range(wlo, whi)
        tlo = np.where(lam >= 0, lam * s2lo, lam * s2hi)
        thi = np.where(lam >= 0, lam * s2hi, lam * s2lo)
        llo = np.minimum(lin * wlo, lin * whi)
        lhi = np.maximum(lin * wlo, lin * whi)
        lo = np.where(nz, qlo, tlo + llo).sum(axis=-1) + const
        hi = np.where(nz, qhi, thi + lhi).sum(axis=-1) + const
        return lo, hi
