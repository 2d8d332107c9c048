"""Z-scan: along-ray refinement inside leaf cells and exact front-to-back compositing.

Along a ray p(u) = p0 + u d (object space, u = t - t_mid, t the camera depth) every quadric is a
polynomial a u^2 + b u + c, so F restricted to a ray segment is bounded exactly term by term
(``quadrics.quadratic_range``; R = max(q, 0)^3 is monotone).  Each ray segment of a leaf cell is
refined by 1D interval subdivision: pieces where F > 0 are dropped, pieces entirely inside are
integrated exactly (hard edge, no texture) or sampled at the step spacing, and boundary pieces are
bisected down to the step and then resolved by a bracketed root search (Illinois), so a
homogeneous hard-edged object's opacity is integrated to round-off.  Features thinner than a step
are never skipped: a boundary piece whose ends are both outside is bisected further until its
possible optical depth is negligible.

Each piece carries a constant extinction sigma and source j (radiance emitted or scattered per
world length).  Pieces of all objects of a ray are merged into elementary intervals (overlaps add)
and composited front to back, each exactly: with L the world length of the interval (the depth
step mapped back through the perspective transform) and tau = sigma L,
    opacity = 1 - exp(-tau) = -expm1(-tau),   radiance += T * j * L * (-expm1(-tau) / tau).
"""

import math

import numpy as np

from . import quadrics as qd
from . import softedge

MAX_ELEMS = 1 << 21        # cap on pieces x perturbations evaluated at once
_WIDTHS = (8, 16, 32, 64, 128, 256, 512, 1024, 2048, 4096)   # slot widths rays are grouped by


def _phi1(tau):
    """(1 - exp(-tau)) / tau, stable, 1 at tau = 0 (float64; numpy's exp is several times faster
    than its expm1: the series below 1e-3, where the subtraction would lose digits, is good to
    tau^3 / 24 < 5e-11)."""
    big = tau > 1e-3
    ts = np.where(big, tau, 1.0)
    return np.where(big, (1.0 - np.exp(-ts)) / ts, 1.0 - tau * (0.5 - tau / 6.0))


def _sinhc(y):
    """sinh(y) / y (float32 for float32 y), 1 at 0.  From one exp (numpy's float32 sinh is ~14x
    slower than its exp); below |y| = 0.3, where e^y - e^-y would lose digits, the series to
    y^6 (error < y^8 / 362880 < 2e-10)."""
    c = y.dtype.type
    one = c(1.0)
    small = np.abs(y) < c(0.3)
    ys = np.where(small, one, y)
    e = np.exp(ys)
    y2 = y * y
    series = one + y2 * (c(1.0 / 6.0) + y2 * (c(1.0 / 120.0) + y2 * c(1.0 / 5040.0)))
    return np.where(small, series, (e - one / e) / (c(2.0) * ys))


def decay_rates(pos, q):
    """Decay rate of ln q along rays from neighbouring samples: q (m, C) sampled at positions pos
    (ray parameter) in order, q > 0 where sampled.  Mean of the forward and backward differences,
    one-sided at the ends and next to unsampled steps; (rate, number of differences used, the
    rate's own slope), float32.  The slope, d rate / d pos, is the difference of the forward
    and the backward difference over half the span of the three samples (the curvature of the
    parabola through their ln q; 0 where a neighbour is unsampled)."""
    f32 = np.float32
    m, C = q.shape
    rate = np.zeros((m, C), dtype=f32)
    cnt = np.zeros((m, C), dtype=f32)
    slope = np.zeros((m, C), dtype=f32)
    if C < 2:
        return rate, cnt, slope
    ok = q > 0
    pos = pos.astype(f32)
    with np.errstate(divide="ignore", invalid="ignore"):
        lq = np.log(np.where(ok, q, f32(1.0)).astype(f32))
        fwd = (lq[:, :-1] - lq[:, 1:]) / (pos[:, 1:] - pos[:, :-1])
    fok = ok[:, :-1] & ok[:, 1:] & np.isfinite(fwd)
    fwd = np.where(fok, fwd, f32(0.0))
    rate[:, :-1] += fwd
    rate[:, 1:] += fwd
    cnt[:, :-1] += fok
    cnt[:, 1:] += fok
    if C > 2:
        both = fok[:, 1:] & fok[:, :-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            g = f32(2.0) * (fwd[:, 1:] - fwd[:, :-1]) / (pos[:, 2:] - pos[:, :-2])
        slope[:, 1:-1] = np.where(both & np.isfinite(g), g, f32(0.0))
    return rate / np.maximum(cnt, f32(1.0)), cnt, slope


def decay_factor(beta, tau):
    """For a source sampled at a step's midpoint that decays as exp(-beta (x - 1/2)) across it
    (x in [0, 1]; beta clamped to |beta| <= 4): its exact integral against the step's
    transmittance exp(-tau x), relative to the midpoint value's, exp(beta/2) phi1(tau + beta) /
    phi1(tau) (float32).  With phi1(x) = e^(-x/2) sinhc(x/2) that is sinhc((tau + beta)/2) /
    sinhc(tau/2), sinhc(y) = sinh(y)/y."""
    f32 = np.float32
    beta = np.clip(np.asarray(beta, dtype=f32), f32(-4.0), f32(4.0))
    tau = np.asarray(tau, dtype=f32)
    return _sinhc(f32(0.5) * (tau + beta)) / _sinhc(f32(0.5) * tau)


_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_GL_X = (0.5 * (_GL_X + 1.0)).astype(np.float32)
_GL_W = (0.5 * _GL_W).astype(np.float32)


def ramp_depth(x, ramp):
    """The fraction of a step's optical depth reached at x in [0, 1] when its extinction ramps
    linearly across it, sigma(x) = sigma_mean (1 + ramp (x - 1/2)): x + ramp (x^2 - x) / 2
    (dtype of the arrays kept)."""
    return x + 0.5 * ramp * (x * x - x)


def decay_factor_ramp(beta, tau, ramp, kappa=None):
    """decay_factor for a step whose extinction ramps linearly across it, sigma(x) = sigma_mean
    (1 + ramp (x - 1/2)) (|ramp| <= 2), and whose source's logarithm may curve across it, the
    source exp(-beta (x - 1/2) - kappa (x - 1/2)^2) (|kappa| <= 4; None: 0): the source's exact
    weight sigma(x) exp(-tau(x)) against that, relative to its weight alone (8-point
    Gauss-Legendre: 1e-4 relative up to tau 8 without kappa, 2e-4 with it, float32); the
    arguments (n,) arrays."""
    f32 = np.float32
    beta = np.clip(np.asarray(beta, dtype=f32), f32(-4.0), f32(4.0))
    tau = np.asarray(tau, dtype=f32)
    r = np.clip(np.asarray(ramp, dtype=f32), f32(-2.0), f32(2.0))
    # (points, steps) arrays, the steps along the second axis: every operation runs its inner
    # loop over the steps (with the 8 points last, numpy looped over them step by step: 2x
    # the time)
    x = _GL_X[:, None]
    y = x - f32(0.5)
    w = f32(1.0) + y * r
    w *= np.exp(-tau * ramp_depth(x, r))
    e = beta * y
    if kappa is not None:
        e += np.clip(np.asarray(kappa, dtype=f32), f32(-4.0), f32(4.0)) * (y * y)
    np.negative(e, out=e)
    np.exp(e, out=e)
    e *= w
    return (_GL_W @ e) / np.maximum(_GL_W @ w, f32(1e-30))


def _quadratic_roots(a, b, c):
    """(discriminant, smaller root, larger root) of a u^2 + b u + c (arrays; the roots are
    meaningless where the discriminant is negative or a = 0), without cancellation:
    q = -(b + sign(b) sqrt(disc)) / 2, roots q/a and c/q."""
    disc = b * b
    disc -= 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.sqrt(np.maximum(disc, 0.0))
        np.copysign(q, b, out=q)
        q += b
        q *= -0.5
        r1 = q / a
        r2 = c / q
        zero = q == 0
        r2[zero] = r1[zero]
    return disc, np.minimum(r1, r2), np.maximum(r1, r2)


def _chord(a, b, c):
    """Where a u^2 + b u + c <= 0 along each ray, as a hull [lo, hi] (lo > hi: nowhere;
    infinite ends where the set is unbounded)."""
    n = len(a)
    lo = np.full(n, -np.inf)
    hi = np.full(n, np.inf)
    disc, r_lo, r_hi = _quadratic_roots(a, b, c)
    pos = a > 0
    meet = pos & (disc >= 0)
    lo = np.where(meet, r_lo, lo)
    hi = np.where(meet, r_hi, hi)
    none = (pos & (disc < 0)) | ((a == 0) & (b == 0) & (c > 0))
    lo = np.where(none, np.inf, lo)
    hi = np.where(none, -np.inf, hi)
    return lo, hi


#: up to this many perturbation slots, F's sum over them runs slot by slot on (rows, points)
#: arrays; wider, as one broadcast (rows, points, slots) product (measured here on 20000 x 9
#: points: slot by slot 2.8x faster at 3 slots, 1.6x at 12, 1.2-1.5x at 16, even at 32)
SLOT_LOOP_MAX = 16


def _add_perturbations(v, u, A, B, C, amp):
    """v += sum_k amp_k max(A_k u^2 + B_k u + C_k, 0)^3 in place: u and v (m,) or (m, P), the
    coefficients (m, w), one row per row of u."""
    w = A.shape[1]
    col = (lambda x, k: x[:, k]) if u.ndim == 1 else (lambda x, k: x[:, k:k + 1])  # noqa: E731
    if w <= SLOT_LOOP_MAX:
        q = np.empty_like(v)
        t = np.empty_like(v)
        zero = v.dtype.type(0.0)
        for k in range(w):
            np.multiply(col(A, k), u, out=q)
            q += col(B, k)
            q *= u
            q += col(C, k)
            np.maximum(q, zero, out=q)
            np.multiply(q, q, out=t)
            t *= q
            t *= col(amp, k)
            v += t
        return
    if u.ndim == 2:
        A, B, C, amp = A[:, None], B[:, None], C[:, None], amp[:, None]
    uc = u[..., None]
    q = (A * uc + B) * uc + C
    np.maximum(q, 0.0, out=q)
    q *= q * q
    v += np.einsum("...k,...k->...", q, np.broadcast_to(amp, q.shape))


class RayCoefficients:
    """Polynomial coefficients of one object's quadrics along a batch of rays.

    Perturbations are pruned per ray: a perturbation whose support (Q_i > 0) the ray does not
    pierce within [t_lo, t_hi] is dropped for that ray, and every ray keeps only the ones it
    pierces (padded with zero amplitudes to the batch's largest count), so F along a ray costs
    only what reaches it."""

    CHUNK = 1 << 21

    def __init__(self, obj, origins, dirs, perts, t_lo=None, t_hi=None, rows=None,
                 hull_only=False, live=None):
        """rows: the rays (indices) that need coefficients; the others get no perturbations and
        an empty clip range (and, when they are most rays, zero coefficients).  live: (rays,
        perturbations) which perturbations each ray may have (the others dropped for it, as if
        it did not pierce them).  hull_only:
        only clip0/clip1 (the perturbations' coefficients are not kept: K = 0)."""
        if rows is not None and 2 * len(rows) < len(origins):
            full_n = len(origins)
            sub = RayCoefficients(obj, origins[rows], dirs[rows], perts,
                                  None if t_lo is None else t_lo[rows],
                                  None if t_hi is None else t_hi[rows],
                                  live=None if live is None else live[rows])
            for name in ("o", "d", "tm", "base", "A", "B", "C", "amp", "clip0", "clip1"):
                v = getattr(sub, name)
                if v is None:
                    setattr(self, name, None)
                    continue
                # rays without coefficients: F = 0, and nowhere to march (empty clip range)
                fill = {"clip0": np.inf, "clip1": -np.inf}.get(name, 0)
                out = np.full((full_n,) + v.shape[1:], fill, dtype=v.dtype)
                out[rows] = v
                setattr(self, name, out)
            self.K = sub.K
            self.pert_evals_saved = sub.pert_evals_saved
            return
        # most rays wanted (or all): every ray gets its coefficients (cheaper than scattering
        # the wanted ones into full arrays), the others no perturbations and an empty clip range
        unwanted = None
        if rows is not None:
            unwanted = np.ones(len(origins), dtype=bool)
            unwanted[rows] = False
        Minv = obj.Minv
        n = len(origins)
        self.o = qd.transform(origins, Minv[:3, :3], Minv[:3, 3])
        self.d = qd.transform(dirs, Minv[:3, :3])
        centre = 0.5 * (obj.box[0] + obj.box[1])
        dd = np.einsum("ij,ij->i", self.d, self.d)
        # reparametrise about the point of the ray closest to the object's centre
        self.tm = np.einsum("ij,ij->i", centre - self.o, self.d) / dd
        p0 = self.o + self.tm[:, None] * self.d
        perts = np.asarray(perts, dtype=np.int64)
        feats = qd.ray_features(p0, self.d) if len(perts) and n <= self.CHUNK // len(perts) \
            else None
        a, b, c = (x[0] for x in qd.ray_coefficients(obj.coef[None], p0, self.d,
                                                      features=feats))
        self.base = np.stack([a, b, c], axis=1)
        self.K = 0
        self.A = self.B = self.C = self.amp = None
        # the hull of where F <= 0 can be along each ray, in u: F > 0 wherever the base quadric
        # is positive and no bulge (negative amplitude) is live, so {F <= 0} lies in the base's
        # chord united with the bulges' chords (unbounded where a quadric's is)
        hull_lo, hull_hi = _chord(a, b, c)
        if len(perts):
            u_lo = None if t_lo is None else t_lo - self.tm
            u_hi = None if t_hi is None else t_hi - self.tm
            amp_p = obj.amp[perts]
            parts = []
            # the perturbations' coefficients laid out (K, rays): each perturbation's values are
            # contiguous, and so are the reductions over them (up to CHUNK values at once)
            step = max(1, self.CHUNK // len(perts))
            for s0 in range(0, n, step):
                sl = slice(s0, min(n, s0 + step))
                A, B, C = qd.ray_coefficients(obj.pcoef[perts], p0[sl], self.d[sl],
                                              features=feats)
                disc, lo_r, hi_r = _quadratic_roots(A, B, C)
                # A < 0: support is [lo_r, hi_r] (empty without real roots); otherwise unbounded
                bounded = A < 0
                touch = disc > 0
                if u_lo is not None:
                    touch &= hi_r > u_lo[None, sl]
                if u_hi is not None:
                    touch &= lo_r < u_hi[None, sl]
                if not bounded.all():
                    touch = np.where(bounded, touch, ~((A == 0) & (B == 0) & (C <= 0)))
                    lo_r[~bounded] = -np.inf
                    hi_r[~bounded] = np.inf
                touch[amp_p == 0] = False
                if live is not None:
                    touch &= live[sl].T
                if unwanted is not None:
                    touch[:, unwanted[sl]] = False
                bulge = touch & (amp_p < 0)[:, None]
                # the bulges' chords (masked assignments: several times faster than where)
                lo_r[~bulge] = np.inf
                hi_r[~bulge] = -np.inf
                hull_lo[sl] = np.minimum(hull_lo[sl], lo_r.min(axis=0))
                hull_hi[sl] = np.maximum(hull_hi[sl], hi_r.max(axis=0))
                if hull_only:
                    continue
                nlive = touch.sum(axis=0)
                k = int(nlive.max()) if nlive.size else 0
                K = len(perts)
                if 4 * k > 3 * K:
                    # some ray keeps nearly all: no compaction (it would save less than it
                    # costs), the others' amplitudes zeroed
                    amp = np.where(touch, amp_p[:, None], 0.0)
                    parts.append(tuple(np.ascontiguousarray(x.T) for x in (A, B, C, amp))
                                 + (K,))
                    continue
                # each ray's live perturbations to its first slots, in order (the rest zero)
                m = touch.shape[1]
                if k == 0:
                    parts.append((np.zeros((m, 0)),) * 4 + (0,))
                    continue
                # slot of a live (perturbation p, ray r): r's first slot plus how many of r's
                # perturbations before p are live (a running count down the perturbations; a
                # Python loop over them had cost 60-1000 iterations per call, most of the time of
                # the exact shadow rays' many small patches, _line_coefficients)
                src = np.flatnonzero(touch)
                pk = src // m
                before = np.cumsum(touch, axis=0, dtype=np.int64).ravel()
                dst = np.take(before, src) - 1 + (src - pk * m) * k

                def pack(vals):
                    out = np.zeros(m * k)
                    out[dst] = vals
                    return out.reshape(m, k)
                parts.append(tuple(pack(np.take(x.ravel(), src)) for x in (A, B, C))
                             + (pack(amp_p[pk]), k))
            self.K = max((p[4] for p in parts), default=0)
            if self.K:
                def pad(x):
                    if x.shape[1] == self.K:
                        return x
                    return np.pad(x, ((0, 0), (0, self.K - x.shape[1])))
                # one chunk (the usual case) as it is: no copy
                self.A, self.B, self.C, self.amp = (
                    pad(parts[0][i]) if len(parts) == 1 else
                    np.concatenate([pad(p[i]) for p in parts]) for i in range(4))
        self.pert_evals_saved = len(perts) - self.K
        # clip box along each ray, in t
        if obj.bounds is not None:
            self.clip0, self.clip1 = qd.box_span(self.o, self.d, *obj.bounds)
        else:
            self.clip0 = np.full(n, -np.inf)
            self.clip1 = np.full(n, np.inf)
        # a hair wider than the roots (their round-off), then in t
        pad = 1e-9 * (1.0 + np.abs(hull_lo) + np.abs(hull_hi))
        with np.errstate(invalid="ignore"):
            self.clip0 = np.maximum(self.clip0, np.where(np.isfinite(pad), hull_lo - pad, hull_lo)
                                    + self.tm)
            self.clip1 = np.minimum(self.clip1, np.where(np.isfinite(pad), hull_hi + pad, hull_hi)
                                    + self.tm)
        if unwanted is not None:
            self.clip0[unwanted] = np.inf
            self.clip1[unwanted] = -np.inf

    @staticmethod
    def assemble(n, parts):
        """One RayCoefficients for n rays from pieces (rows, coefficients of those rows), each
        with its own perturbations (padded with zero amplitudes to the largest count)."""
        out = RayCoefficients.__new__(RayCoefficients)
        K = max(rc.K for _, rc in parts)
        out.K = K
        out.pert_evals_saved = 0
        for name, width in (("o", 3), ("d", 3), ("tm", None), ("base", 3), ("clip0", None),
                            ("clip1", None)):
            arr = np.zeros((n,) if width is None else (n, width))
            for rows, rc in parts:
                arr[rows] = getattr(rc, name)
            setattr(out, name, arr)
        for name in ("A", "B", "C", "amp"):
            if K == 0:
                setattr(out, name, None)
                continue
            arr = np.zeros((n, K))
            for rows, rc in parts:
                if rc.K:
                    arr[rows, :rc.K] = getattr(rc, name)
            setattr(out, name, arr)
        return out

    def subset(self, idx):
        """The coefficients of rays idx, as a RayCoefficients of their own (row k = ray idx[k])."""
        out = RayCoefficients.__new__(RayCoefficients)
        for name in ("o", "d", "tm", "base", "A", "B", "C", "amp", "clip0", "clip1"):
            v = getattr(self, name)
            setattr(out, name, None if v is None else np.take(v, idx, axis=0))
        out.K = self.K
        out.pert_evals_saved = self.pert_evals_saved
        return out

    def _slots(self):
        """Per ray, the perturbation slots up to its last live one (compaction puts a ray's live
        perturbations first; the batch pads every ray to the widest)."""
        if getattr(self, "_kr", None) is None:
            live = self.amp != 0
            self._kr = np.where(live.any(axis=1), self.K - np.argmax(live[:, ::-1], axis=1), 0)
        return self._kr

    def _narrow(self, f32, w):
        """(A, B, C, amp) in float32 or float64, their first w slots, contiguous (gathers from a
        strided view are several times slower); cached per width."""
        if f32:
            self._ensure_f32()
        full = self._f32[1:] if f32 else (self.A, self.B, self.C, self.amp)
        if w == self.K:
            return full
        cache = self.__dict__.setdefault("_narrowed", {})
        key = (f32, w)
        if key not in cache:
            cache[key] = tuple(np.ascontiguousarray(x[:, :w]) for x in full)
        return cache[key]

    def groups(self, r, cols=1):
        """Pieces (positions in r, width) of rows r, each holding at most MAX_ELEMS values of
        `cols` columns by `width` perturbation slots.  With many slots, rows are grouped by the
        width their own live perturbations need (0, 8, 16, 32, ... up to K), so a ray meeting 5
        of a batch's 100 padded slots costs 8 of them."""
        K = self.K
        n = len(r)
        if K <= 16 or n == 0:
            step = max(1, MAX_ELEMS // max(1, K * cols))
            for s in range(0, n, step):
                yield slice(s, min(n, s + step)), K
            return
        widths = np.array([0] + [w for w in _WIDTHS if w < K] + [K])
        b = np.searchsorted(widths, self._slots()[r])
        order = np.argsort(b, kind="stable")
        cut = np.searchsorted(b[order], np.arange(len(widths) + 1))
        for gi, w in enumerate(widths):
            pos = order[cut[gi]:cut[gi + 1]]
            step = max(1, MAX_ELEMS // max(1, int(w) * cols))
            for s in range(0, len(pos), step):
                yield pos[s:s + step], int(w)

    def value(self, r, u):
        """F at parameters u of rays r (1-D), or of rows r (m,) at u (m, C)."""
        out = np.empty(u.shape)
        for sl, w in self.groups(r, 1 if u.ndim == 1 else u.shape[1]):
            rr, uu = r[sl], u[sl]
            bc = np.take(self.base, rr, axis=0)
            if uu.ndim == 2:
                bc = bc[:, None, :]
            v = (bc[..., 0] * uu + bc[..., 1]) * uu + bc[..., 2]
            if w:
                _add_perturbations(v, uu, *(np.take(x, rr, axis=0)
                                            for x in self._narrow(False, w)))
            out[sl] = v
        return out

    def value32(self, r, u):
        """F in float32 at u (m, C) of rows r (m,): for sampling, where 1e-7 relative is plenty."""
        self._ensure_f32()
        u = u.astype(np.float32)
        out = np.empty(u.shape, dtype=np.float32)
        for sl, w in self.groups(r, u.shape[1]):
            rr, uu = r[sl], u[sl]
            bc = np.take(self._f32[0], rr, axis=0)[:, None, :]
            v = (bc[..., 0] * uu + bc[..., 1]) * uu + bc[..., 2]
            if w:
                _add_perturbations(v, uu, *(np.take(x, rr, axis=0)
                                            for x in self._narrow(True, w)))
            out[sl] = v
        return out

    def _ensure_f32(self):
        if not hasattr(self, "_f32"):
            f = np.float32
            self._f32 = (self.base.astype(f),) + ((self.A.astype(f), self.B.astype(f),
                                                   self.C.astype(f), self.amp.astype(f))
                                                  if self.K else ())

    def empty32(self, r, u0, u1):
        """True where F > 0 all over [u0, u1] on rays r, decided in float32 from a lower bound
        of F (each perturbation at its own worst end: a bulge at the largest value its quadric
        takes there, a carving at the smallest).  The bound must exceed 1e-4 of the magnitude of
        the terms it sums, so float32 round-off cannot call a span empty that is not."""
        self._ensure_f32()
        f = np.float32
        out = np.empty(len(r), dtype=bool)
        for sl, w in self.groups(r):
            rr = r[sl]
            a0 = u0[sl].astype(f)[:, None]
            a1 = u1[sl].astype(f)[:, None]
            bc = np.take(self._f32[0], rr, axis=0)
            lo = qd.quadratic_range(bc[:, 0:1], bc[:, 1:2], bc[:, 2:3], a0, a1)[0][:, 0]
            mag = np.abs(lo) + np.abs(bc[:, 2])
            if w:
                A, B, C, amp = (np.take(x, rr, axis=0) for x in self._narrow(True, w))
                ql, qh = qd.quadratic_range(A, B, C, a0, a1)
                qq = np.maximum(np.where(amp < 0, qh, ql), f(0.0))
                t = qq * qq * qq * amp
                lo = lo + t.sum(axis=1)
                mag = mag + np.abs(t).sum(axis=1)
            out[sl] = lo > f(1e-4) * mag
        return out

    def bounds(self, r, u0, u1):
        """Conservative range of F over [u0, u1] on rays r."""
        lo = np.empty(len(r))
        hi = np.empty(len(r))
        for sl, w in self.groups(r):
            rr, a0, a1 = r[sl], u0[sl], u1[sl]
            bc = np.take(self.base, rr, axis=0)
            l, h = qd.quadratic_range(bc[:, 0], bc[:, 1], bc[:, 2], a0, a1)
            if w:
                A, B, C, amp = (np.take(x, rr, axis=0) for x in self._narrow(False, w))
                ql, qh = qd.quadratic_range(A, B, C, a0[:, None], a1[:, None])
                rl = np.maximum(ql, 0.0) ** 3
                rh = np.maximum(qh, 0.0) ** 3
                pos = amp > 0
                l = l + np.einsum("pk,pk->p", np.where(pos, rl, rh), amp)
                h = h + np.einsum("pk,pk->p", np.where(pos, rh, rl), amp)
            lo[sl], hi[sl] = l, h
        return lo, hi

    def piece_lower_bounds(self, r, edges):
        """Conservative lower bound of F over each piece [edges[:, j], edges[:, j+1]] of rows r
        (edges (m, C+1), nondecreasing): what `bounds` gives piece by piece, the lower side
        only, each quadric evaluated once at each edge (neighbouring pieces share it) and at
        its vertex clipped into each piece.  A term f max(q, 0)^3 is smallest where s q is
        largest (s = -sign f): at a piece's ends or, where s q is concave, at its vertex --
        which, clipped into the piece, is one of the ends or the vertex itself, and where s q
        is convex lies between the ends' values (so taking the largest of the three is right
        either way)."""
        m, n1 = edges.shape
        out = np.empty((m, n1 - 1))
        for sl, w in self.groups(r, n1):
            rr = r[sl]
            # pieces along the first axis, rows along the second: every operation below runs
            # its inner loop over the rows (on (m, C) arrays a per-row (m, 1) operand made
            # numpy loop over the C pieces of each row; with the vertices found by a clip
            # instead of gathered, the dense target's bounds 16 -> 10 ms a render)
            ue = np.ascontiguousarray(edges[sl].T)                      # (C + 1, m)
            bc = np.take(self.base, rr, axis=0).T
            acc = self._piece_extreme(bc[0], bc[1], bc[2], ue, np.minimum)
            if w:
                A, B, C, amp = (np.ascontiguousarray(np.take(x, rr, axis=0).T)
                                for x in self._narrow(False, w))
                s = np.where(amp < 0, 1.0, -1.0)
                sA, sB, sC = s * A, s * B, s * C
                for k in range(w):
                    g = self._piece_extreme(sA[k], sB[k], sC[k], ue, np.maximum)
                    g *= s[k]                                   # back to q: its max or min
                    np.maximum(g, 0.0, out=g)
                    g *= g * g
                    g *= amp[k]
                    acc += g
            out[sl] = acc.T
        return out

    @staticmethod
    def _piece_extreme(a, b, c, ue, pick):
        """pick (np.minimum or np.maximum) of a u^2 + b u + c over each piece of ue (C+1, m)
        when the quadratic's vertex is that extreme (convex for the minimum, concave for the
        maximum), a bound on the same side in any case: the values at both ends and at the
        vertex clipped into the piece; a, b, c (m,), the result (C, m)."""
        v = (a * ue + b) * ue + c
        with np.errstate(divide="ignore", invalid="ignore"):
            us = -b / (2.0 * a)
        us = np.where(np.isfinite(us), us, ue[0])            # a = 0: no vertex (an end)
        uc = np.maximum(us, ue[:-1])
        np.minimum(uc, ue[1:], out=uc)
        vc = (a * uc + b) * uc + c
        out = pick(v[:-1], v[1:])
        return pick(out, vc, out=out)

    def slope_bounds(self, r, u0, u1):
        """Conservative range of dF/du over [u0, u1] on rays r: F' = 2 a u + b +
        sum_k 3 f_k max(q_k, 0)^2 q_k'(u), each factor bounded exactly (q_k' is linear)."""
        lo = np.empty(len(r))
        hi = np.empty(len(r))
        for sl, w in self.groups(r):
            rr, a0, a1 = r[sl], u0[sl], u1[sl]
            bc = np.take(self.base, rr, axis=0)
            d0 = 2 * bc[:, 0] * a0 + bc[:, 1]
            d1 = 2 * bc[:, 0] * a1 + bc[:, 1]
            l, h = np.minimum(d0, d1), np.maximum(d0, d1)
            if w:
                A, B, C, amp = (np.take(x, rr, axis=0) for x in self._narrow(False, w))
                ql, qh = qd.quadratic_range(A, B, C, a0[:, None], a1[:, None])
                m2l = np.maximum(ql, 0.0) ** 2
                m2h = np.maximum(qh, 0.0) ** 2
                p0 = 2 * A * a0[:, None] + B
                p1 = 2 * A * a1[:, None] + B
                pl, ph = np.minimum(p0, p1), np.maximum(p0, p1)
                # product of [m2l, m2h] (>= 0) and [pl, ph]
                cands = (m2l * pl, m2l * ph, m2h * pl, m2h * ph)
                tl = np.minimum(np.minimum(cands[0], cands[1]), np.minimum(cands[2], cands[3]))
                th = np.maximum(np.maximum(cands[0], cands[1]), np.maximum(cands[2], cands[3]))
                f3 = 3.0 * amp
                l = l + np.einsum("pk,pk->p", np.where(f3 >= 0, tl, th), f3)
                h = h + np.einsum("pk,pk->p", np.where(f3 >= 0, th, tl), f3)
            lo[sl], hi[sl] = l, h
        return lo, hi


def _split(r, u0, u1, m):
    """Split pieces into m[i] equal parts."""
    idx = np.repeat(np.arange(len(r)), m)
    k = np.arange(len(idx)) - np.repeat(np.cumsum(m) - m, m)
    w = (u1 - u0)[idx] / m[idx]
    a = u0[idx] + k * w
    return r[idx], a, a + w


def _roots(rc, r, a, b, fa, fb, iters=60):
    """Bracketed root of F on [a, b] (fa, fb of opposite signs).

    Illinois steps (superlinear on smooth F), with a bisection whenever a step fails to halve
    the bracket, so the bracket always shrinks geometrically; converged roots drop out."""
    lo, hi = np.minimum(a, b).astype(np.float64), np.maximum(a, b).astype(np.float64)
    flo = np.where(a <= b, fa, fb).astype(np.float64)
    fhi = np.where(a <= b, fb, fa).astype(np.float64)
    x = 0.5 * (lo + hi)
    act = np.arange(len(r))
    wlo, whi = flo.copy(), fhi.copy()           # Illinois weights (halved when a side sticks)
    width0 = hi - lo
    for it in range(iters):
        if len(act) == 0:
            break
        l, h, fl, fh = lo[act], hi[act], wlo[act], whi[act]
        den = fh - fl
        xs = np.where(den != 0, l - fl * (h - l) / np.where(den != 0, den, 1.0), 0.5 * (l + h))
        # every third step, or when the secant leaves the bracket, bisect
        bad = ~((xs > l) & (xs < h)) | (it % 3 == 2)
        xs = np.where(bad, 0.5 * (l + h), xs)
        fx = rc.value(r[act], xs)
        left = (fx > 0) == (flo[act] > 0)       # the root lies right of xs
        nl = np.where(left, xs, l)
        nh = np.where(left, h, xs)
        lo[act], hi[act] = nl, nh
        flo[act] = np.where(left, fx, flo[act])
        fhi[act] = np.where(left, fhi[act], fx)
        wlo[act] = np.where(left, fx, wlo[act] * 0.5)
        whi[act] = np.where(left, whi[act] * 0.5, fx)
        x[act] = xs
        done = (nh - nl) <= 1e-13 * (np.abs(nl) + np.abs(nh) + width0[act])
        act = act[~done]
    return 0.5 * (lo + hi)


class Refined:
    """Pieces of one object along rays: inside pieces and sampled pieces."""

    def __init__(self):
        self.parts = []      # (r, u0, u1, s_weight or None, sample_u or None)

    def add(self, r, u0, u1, weight=None, us=None):
        if len(r):
            self.parts.append((r, u0, u1, weight, us))


def refine(rc, obj, r, u0, u1, dlen, h, sampled, jit, stats, dip_tol=1e-5, max_levels=60):
    """Refine ray segments [u0, u1] (rays r) of one object.

    Returns a list of pieces (r, u0, u1, shape, us): ``shape`` is s(F) at the sample point (None
    when s = 1 over the piece), ``us`` the sample parameter (None when the piece needs no sample,
    i.e. it is exact).  ``h`` is the world step, ``dlen`` the world length per unit t of each ray,
    ``jit`` the per-ray jitter in [0, 1)."""
    out = Refined()
    soft = obj.edge > 0
    surface = obj.kind == "surface"
    sig = obj.sigma0 if not surface else np.inf
    for _level in range(max_levels):
        if len(r) == 0:
            break
        lo, hi = rc.bounds(r, u0, u1)
        stats["interval_evals"] += len(r)
        keep = lo <= 0
        r, u0, u1, lo, hi = r[keep], u0[keep], u1[keep], lo[keep], hi[keep]
        if len(r) == 0:
            break
        full = hi <= -obj.edge
        lw = (u1 - u0) * dlen[r]
        # entirely inside: exact, or sampled at the step
        if np.any(full):
            fr, f0, f1, fl = r[full], u0[full], u1[full], lw[full]
            if sampled and not surface:
                m = np.maximum(1, np.ceil(fl / h)).astype(np.int64)
                sr, s0, s1 = _split(fr, f0, f1, m)
                out.add(sr, s0, s1, None, s0 + jit[sr] * (s1 - s0))
            else:
                out.add(fr, f0, f1, None, None)
        mixed = ~full
        r, u0, u1, lw = r[mixed], u0[mixed], u1[mixed], lw[mixed]
        if len(r) == 0:
            break
        long_ = lw > h
        nxt_r, nxt_0, nxt_1 = [], [], []
        if np.any(long_):
            lr, l0, l1, ll = r[long_], u0[long_], u1[long_], lw[long_]
            if (sampled or soft) and not surface:
                m = np.clip(np.ceil(ll / h), 2, 16).astype(np.int64)
            else:
                m = np.full(len(lr), 2, dtype=np.int64)
            a, b, c = _split(lr, l0, l1, m)
            nxt_r.append(a), nxt_0.append(b), nxt_1.append(c)
        short = ~long_
        if np.any(short):
            sr, s0, s1, sl = r[short], u0[short], u1[short], lw[short]
            if soft:
                us = s0 + jit[sr] * (s1 - s0)
                Fs = rc.value(sr, us)
                stats["samples"] += len(sr)
                w = np.clip(-Fs / obj.edge, 0.0, 1.0)
                nz = w > 0
                out.add(sr[nz], s0[nz], s1[nz], w[nz], us[nz])
            else:
                fa = rc.value(sr, s0)
                fb = rc.value(sr, s1)
                stats["samples"] += 2 * len(sr)
                ina, inb = fa <= 0, fb <= 0
                # the ends' signs tell the whole story only where F is monotone over the piece
                # (at most one crossing); elsewhere a shell or a needle thinner than the piece
                # may hide between them: bisect further while what it could hold matters
                dl, dh = rc.slope_bounds(sr, s0, s1)
                mono = (dl > 0) | (dh < 0)
                small = (sl <= dip_tol * h) if surface else (sig * sl <= dip_tol)
                resolved = mono | small
                if surface:
                    resolved |= ina           # a surface is hit where the piece starts inside
                both_in = ina & inb & resolved
                cross = (ina != inb) & resolved
                if np.any(both_in):
                    br, b0, b1 = sr[both_in], s0[both_in], s1[both_in]
                    us = b0 + jit[br] * (b1 - b0) if (sampled and not surface) else None
                    out.add(br, b0, b1, None, us)
                if np.any(cross):
                    cr, c0, c1 = sr[cross], s0[cross], s1[cross]
                    root = _roots(rc, cr, c0, c1, fa[cross], fb[cross])
                    stats["samples"] += len(cr) * 8
                    starts_in = ina[cross]
                    p0 = np.where(starts_in, c0, root)
                    p1 = np.where(starts_in, root, c1)
                    us = p0 + jit[cr] * (p1 - p0) if (sampled and not surface) else None
                    out.add(cr, p0, p1, None, us)
                more = ~resolved
                if np.any(more):
                    a, b, c = _split(sr[more], s0[more], s1[more],
                                     np.full(int(more.sum()), 2, dtype=np.int64))
                    nxt_r.append(a), nxt_0.append(b), nxt_1.append(c)
        if nxt_r:
            r, u0, u1 = np.concatenate(nxt_r), np.concatenate(nxt_0), np.concatenate(nxt_1)
        else:
            break
    return out.parts


class LineSigma:
    """Extinction of volumes along lines origins + t dirs (world), t within [t_lo, t_hi] of each
    line (zero outside: the caller's range holds every point where the media can be): F from
    the lines' own coefficients (RayCoefficients: a quadratic per quadric, only the
    perturbations a line pierces within its range), so a sample costs what reaches its line
    instead of F's ten monomials times every quadric.  What ``CompiledScene.sigma_world`` gives
    at the same points, to round-off.  The light grids' columns (lighting.py).

    Where the lines' coefficients would prune little, an object is sampled at points instead
    (measured on the light grids' builds, one thread: the target cloud's 12 bulges, 4 slots a
    column, 21 -> 19 ms and its dense tables 1.5x faster; 10 blobs, every slot live, 17 -> 25
    ms on lines; 1000 blobs, whose coefficients cost more than the bricks' lists, 48 -> 180 ms)."""

    #: objects with more perturbations are sampled at points (objects.F prunes them by bricks)
    MAX_PERTURBATIONS = 48
    #: ... and those whose lines keep more than this share of their perturbations live
    MAX_SLOT_SHARE = 0.5

    def __init__(self, objs, origins, dirs, t_lo, t_hi):
        t_lo = np.asarray(t_lo, dtype=np.float64)
        t_hi = np.asarray(t_hi, dtype=np.float64)
        self.parts = []
        for obj in objs:
            rc = None
            if obj.npert <= self.MAX_PERTURBATIONS:
                rc = RayCoefficients(obj, origins, dirs, np.arange(obj.npert), t_lo=t_lo,
                                     t_hi=t_hi)
            if rc is None or rc.K > self.MAX_SLOT_SHARE * obj.npert:
                # F at points (objects.F: its matrix products, or its bricks' lists with many
                # perturbations), the lines (object space) only placing them
                Minv = obj.Minv
                lines = (qd.transform(origins, Minv[:3, :3], Minv[:3, 3]),
                         qd.transform(dirs, Minv[:3, :3]))
                b0, b1 = qd.box_span(*lines, *obj.box)
                self.parts.append((obj, None, lines, np.maximum(b0, t_lo), np.minimum(b1, t_hi)))
                continue
            # the object's box (outside it sigma_world holds nothing) and the caller's range
            b0, b1 = qd.box_span(rc.o, rc.d, *obj.box)
            lo = np.maximum(np.maximum(rc.clip0, b0), t_lo)
            hi = np.minimum(np.minimum(rc.clip1, b1), t_hi)
            self.parts.append((obj, rc, None, lo, hi))

    def __call__(self, rows, t):
        """sigma at t of lines rows: t (m,) with rows (m,), or t (m, k) with rows (m,)."""
        t = np.asarray(t, dtype=np.float64)
        out = np.zeros(t.shape)
        for obj, rc, lines, lo, hi in self.parts:
            lr, hr = lo[rows], hi[rows]
            if t.ndim == 2:
                lr, hr = lr[:, None], hr[:, None]
            ok = (t >= lr) & (t <= hr)
            if not ok.any():
                continue
            if rc is None:
                idx = np.nonzero(ok)
                rr, tt = rows[idx[0]], t[idx]
                p = np.take(lines[0], rr, axis=0) + tt[:, None] * np.take(lines[1], rr, axis=0)
                out[idx] += obj.sigma(p)
                continue
            if t.ndim == 2:
                # whole rows (their coefficients once per row), the samples outside masked
                rsel = np.nonzero(ok.any(axis=1))[0]
                okr = ok[rsel]
                s = np.zeros(okr.shape)
                s[okr] = self._rows(obj, rc, rows[rsel], t[rsel], okr)
                out[rsel] += obj.sigma0 * s
            else:
                i = np.nonzero(ok)[0]
                out[i] += obj.sigma0 * self._flat(obj, rc, rows[i], t[i])
        return out

    @staticmethod
    def _flat(obj, rc, rr, tt):
        """The soft factor times the texture at t tt of lines rr (1-D, every sample within its
        line's range), evaluated as rows: each line's samples in one row, the rows in blocks
        of lengths within 2x of each other padded to the block's longest (F per row of
        coefficients instead of per sample: on the target cloud's columns 3.5x faster than
        gathering every sample's coefficients)."""
        n = len(rr)
        if n == 0:
            return np.zeros(0)
        order = None
        if n > 1 and np.any(rr[1:] < rr[:-1]):
            order = np.argsort(rr, kind="stable")
            rr, tt = rr[order], tt[order]
        starts = np.flatnonzero(np.r_[True, rr[1:] != rr[:-1]])
        lens = np.diff(np.r_[starts, n])
        res = np.empty(n)
        cls = np.floor(np.log2(lens)).astype(np.int64)
        for c in np.unique(cls):
            runs = np.nonzero(cls == c)[0]
            L = int(lens[runs].max())
            col = np.arange(L)
            valid = col[None, :] < lens[runs, None]
            idx = starts[runs, None] + np.minimum(col[None, :], lens[runs, None] - 1)
            res[idx[valid]] = LineSigma._rows(obj, rc, rr[starts[runs]], tt[idx], valid)
        if order is not None:
            back = np.empty(n)
            back[order] = res
            res = back
        return res

    @staticmethod
    def _rows(obj, rc, rr, t2, valid):
        """The soft factor times the texture at t2 (m, k) of lines rr (m,), F from each row's
        coefficients, at the samples valid (m, k) (1-D, in their order): the texture is looked
        up only there."""
        s = obj.shape(rc.value(rr, t2 - rc.tm[rr][:, None]))[valid]
        if obj.texture is not None:
            ri = np.nonzero(valid)[0]
            p = np.take(rc.o, rr[ri], axis=0) + t2[valid][:, None] * np.take(rc.d, rr[ri], axis=0)
            s = s * obj.tau(obj.texture_value(p))
        return s


#: line_optical_depth's chords: steps at least, and at most when a tolerance doubles them
LINE_STEPS = 8
LINE_MAX_STEPS = 256
#: ... and the transmittance error per live perturbation of a chord in LINE_STEPS steps that
#: sizes their first steps (rms over points inside the benchmark's clouds toward the sun: the
#: target's 12 bulges, ~2 live a chord, 4.5e-5 each; the cloud of 1000, ~32 live, 8.4e-5 each),
#: falling as h^LINE_ERR_ORDER (2.7e-3, 3.0e-4, 3.0e-5, 2.7e-6 in 8, 16, 32, 64 steps there).
#: Without it the doubling alone stopped where two coarse partitions agreed by chance (the
#: cloud of 1000 at tolerance 1e-5: 1.6e-4 rms, a few chords 2 % off)
LINE_ERR_PER_PERT = 1.5e-4
LINE_ERR_ORDER = 3.4


def line_steps(rc, rows, tol):
    """First steps of line_optical_depth's chords rows (RayCoefficients rc) at tolerance tol:
    LINE_STEPS, or the power of two times as many that brings LINE_ERR_PER_PERT x the chord's
    live perturbations below a tenth of tol (at most LINE_MAX_STEPS)."""
    ns = np.full(len(rows), LINE_STEPS, dtype=np.int64)
    if not rc.K or len(rows) == 0:
        return ns
    nlive = np.count_nonzero(rc.amp[rows] != 0, axis=1)
    g = (LINE_ERR_PER_PERT * np.maximum(nlive, 1) / (0.1 * tol)) ** (1.0 / LINE_ERR_ORDER)
    more = g > 1.0
    ns[more] = np.minimum(LINE_MAX_STEPS, LINE_STEPS * 2 ** np.ceil(np.log2(g[more])))
    return ns


#: line_optical_depth's lines of an object with at least this many perturbations, all along one
#: direction (toward a sun), take their perturbations patch by patch of the plane across it:
#: those whose support's box casts its shadow on the patch and reaches past the lines' start
#: (RayCoefficients would solve every line against every perturbation first: the cloud of 1000
#: bulges at tolerance 3e-3 spent 3.7 of its 4.9 s there) ...
LINE_PRUNE_MIN = 48
#: ... in at most this many patches per side of the lines' extent across it, and patches of
#: about this many lines at least (each patch's RayCoefficients costs ~0.2 ms however few lines
#: it holds: as much as 3000 line-perturbation pairs)
LINE_PRUNE_CELLS = 12
LINE_PRUNE_LINES = 64


def _line_coefficients(obj, origins, dirs, dist):
    """RayCoefficients of the lines origins + t dirs, t in [0, dist], for line_optical_depth:
    every perturbation offered to every line, or (LINE_PRUNE_MIN) to parallel lines only those
    whose support may meet them."""
    n = len(origins)
    t_lo, t_hi = np.zeros(n), np.asarray(dist, dtype=np.float64)
    if obj.npert < LINE_PRUNE_MIN or n < 2 or np.any(np.ptp(dirs, axis=0) > 0):
        return RayCoefficients(obj, origins, dirs, np.arange(obj.npert), t_lo=t_lo, t_hi=t_hi)
    cells = min(LINE_PRUNE_CELLS, max(1, int(math.sqrt(n / LINE_PRUNE_LINES))))
    Minv = obj.Minv
    oo = qd.transform(origins, Minv[:3, :3], Minv[:3, 3])
    do = qd.transform(np.asarray(dirs[:1], dtype=np.float64), Minv[:3, :3])[0]
    u, v, _ = qd.frame(do)
    P = np.stack([u, v, do / float(do @ do)])        # across (2) and t along the direction
    ruv = oo @ P.T                                   # (n, 3): across, and t of the origin
    slo, shi, bounded = obj._support_boxes()
    every = ~bounded & ~np.any(slo > shi, axis=1)   # unbounded supports: every line
    K = obj.npert
    plo = np.full((K, 3), np.inf)
    phi = np.full((K, 3), -np.inf)
    b = np.nonzero(bounded & np.all(shi >= slo, axis=1))[0]
    if len(b):
        c = qd.box_corners(slo[b], shi[b]) @ P.T     # (k, 8, 3)
        plo[b], phi[b] = c.min(axis=1), c.max(axis=1)
    lo, hi = ruv[:, :2].min(axis=0), ruv[:, :2].max(axis=0)
    size = np.maximum((hi - lo) / cells, 1e-12)
    ij = np.minimum(((ruv[:, :2] - lo) / size).astype(np.int64), cells - 1)
    cell = ij[:, 0] * cells + ij[:, 1]
    order = np.argsort(cell, kind="stable")
    bounds = np.flatnonzero(np.r_[True, cell[order][1:] != cell[order][:-1], True])
    parts = []
    for k in range(len(bounds) - 1):
        rows = order[bounds[k]:bounds[k + 1]]
        r = ruv[rows]
        meet = (np.all(plo[:, :2] <= r[:, :2].max(axis=0), axis=1)
                & np.all(phi[:, :2] >= r[:, :2].min(axis=0), axis=1)
                & (phi[:, 2] >= r[:, 2].min()))
        perts = np.flatnonzero(meet | every)
        parts.append((rows, RayCoefficients(obj, origins[rows], dirs[rows], perts,
                                            t_lo=t_lo[rows], t_hi=t_hi[rows])))
    return RayCoefficients.assemble(n, parts)


def _chord_F(rc, rows, a, b, tm, x):
    """F (float32, as step_mean takes it) at fractions x of chords [a, b] of rows.  (F summed in
    float64 and rounded differs from F summed in float32 by a few units of its terms' 1e-7: far
    below the band's width.)"""
    return rc.value32(rows, a[:, None] + (b - a)[:, None] * x[None, :] - tm[:, None])


def _chord_taus(obj, Fx, a, b, n, pair=True):
    """Optical depths of chords [a, b] in n equal steps and (pair, n even) in n / 2, from F at
    the 2n + 1 points Fx that are both partitions' ends and midpoints."""
    L = obj.sigma0 * (b - a) / n
    fine = L * softedge.step_mean(Fx[:, 0:-1:2], Fx[:, 1::2], Fx[:, 2::2],
                                  obj.edge).astype(np.float64).sum(axis=1)
    if n % 2 or not pair:
        return fine, None
    coarse = 2.0 * L * softedge.step_mean(Fx[:, 0:-1:4], Fx[:, 2::4], Fx[:, 4::4],
                                          obj.edge).astype(np.float64).sum(axis=1)
    return fine, coarse


def line_optical_depth(obj, origins, dirs, dist, steps=LINE_STEPS, tol=None):
    """Optical depth of an untextured volume along segments origins + t dirs, t in [0, dist]
    (dirs unit vectors: t in world units; dist may be inf), without sampling error where F is a
    quadratic along the line: between where the medium can be along each line (its clip box and
    the chords of its base quadric and bulges, RayCoefficients), a soft edge's factor is
    integrated over equal steps, each from F at its ends and midpoint (softedge.step_mean: exact
    for the base quadric alone, kinks included): ``steps`` of them; with a tolerance tol, a
    chord starts in as many as its live perturbations need (line_steps), doubled (up to
    LINE_MAX_STEPS) until its transmittance in them and in half as many differ by at most tol / 2,
    so that what is left (about a tenth of that difference where bulges make F other than a
    quadric: it falls as h^3.4) is about a twentieth of tol.  A cloud of 1000 bulges (~32 live
    on a chord) erred 2.7e-3 rms in 8 steps (its 1e-5 reference 9.2e-5 off one made with 64).
    A hard edge's inside stretches are found by refine's bracketed roots.  Shadow rays of dense
    media, where light grids cannot resolve the terminator (LightRig.exact)."""
    n = len(origins)
    out = np.zeros(n)
    if n == 0:
        return out
    rc = _line_coefficients(obj, origins, dirs, dist)
    a = np.maximum(rc.clip0, 0.0)
    b = np.minimum(rc.clip1, dist)
    rows = np.nonzero(b > a)[0]
    if len(rows) == 0:
        return out
    a, b = a[rows], b[rows]
    tm = rc.tm[rows]
    if obj.edge > 0:
        if tol is None:
            Fx = _chord_F(rc, rows, a, b, tm, np.arange(2 * steps + 1) / (2 * steps))
            out[rows] = _chord_taus(obj, Fx, a, b, steps, pair=False)[0]
            return out
        ns = np.maximum(line_steps(rc, rows, tol), 2 * max(1, steps // 2))
        for k in np.unique(ns):
            g, k = np.nonzero(ns == k)[0], int(k)
            Fx = _chord_F(rc, rows[g], a[g], b[g], tm[g], np.arange(2 * k + 1) / (2 * k))
            while True:
                fine, coarse = _chord_taus(obj, Fx, a[g], b[g], k)
                done = (np.abs(np.exp(-fine) - np.exp(-coarse)) <= 0.5 * tol) | \
                    (k >= LINE_MAX_STEPS)
                out[rows[g[done]]] = fine[done]
                if done.all():
                    break
                # twice the steps: F at the points it has and at the midpoints between them
                g, Fx = g[~done], Fx[~done]
                F2 = np.empty((len(g), 4 * k + 1), dtype=Fx.dtype)
                F2[:, ::2] = Fx
                F2[:, 1::2] = _chord_F(rc, rows[g], a[g], b[g], tm[g],
                                       (np.arange(2 * k) + 0.5) / (2 * k))
                Fx, k = F2, 2 * k
    else:
        stats = {"interval_evals": 0, "samples": 0}
        for ip, u0, u1, _sh, _us in refine(rc, obj, rows, a - tm, b - tm, np.ones(n),
                                           float(np.max(b - a)) / steps, False, np.zeros(n),
                                           stats):
            out += obj.sigma0 * np.bincount(ip, weights=u1 - u0, minlength=n)
    return out


def step_optical_depths(obj, rc, rows, edges):
    """Optical depth of one volume over the steps [edges[:, j], edges[:, j + 1]] (t along rays
    rows of rc, RayCoefficients of unit-direction rays; edges (m, k + 1) nondecreasing), each
    step cut to where the medium can be (clip box, chords): sigma0 x the soft factor's mean over
    the step (softedge.step_mean from F at its ends and midpoint: exact where F is a quadratic
    along the ray, kinks included; a hard edge: the midpoint inside or not) x the texture's mean
    over the step (1 - it, inverse: Simpson's rule on its values at the step's ends and
    midpoint, weighted by the soft factor there) x the step's length.  The shadow rays of
    textured dense media (lighting.marched_optical_depth): the soft edge's steep entry into the
    medium is integrated, only the texture sampled."""
    lo, hi = rc.clip0[rows, None], rc.clip1[rows, None]
    # a ray the medium cannot be on (an empty clip range: inf, -inf) gets steps of no length
    e = np.where(hi >= lo, np.clip(edges, lo, hi), edges[:, :1])
    L = e[:, 1:] - e[:, :-1]
    mid = 0.5 * (e[:, 1:] + e[:, :-1])
    tm = rc.tm[rows, None]
    if obj.edge > 0:
        Fe = rc.value32(rows, e - tm)
        Fm = rc.value32(rows, mid - tm)
        s = softedge.step_mean(Fe[:, :-1], Fm, Fe[:, 1:], obj.edge).astype(np.float64)
    else:
        s = (rc.value32(rows, mid - tm) <= 0).astype(np.float64)
    if obj.texture is not None:
        # the texture's mean over the step weighted by the soft factor, by Simpson's rule on
        # both at the step's ends and midpoint (the midpoint's alone where the weights vanish);
        # neighbouring steps share their end's sample
        lr = np.nonzero(((L > 0) & (s > 0)).any(axis=1))[0]
        if len(lr):
            k = L.shape[1]
            ri = rows[lr]
            ta = np.concatenate([e[lr], mid[lr]], axis=1)                  # (l, 2k + 1)
            tex = obj.texture.sample((rc.o[ri][:, None, :] + ta[..., None] * rc.d[ri][:, None, :])
                                     .reshape(-1, 3)).astype(np.float64).reshape(len(lr), -1)
            if obj.inverse:
                tex = 1.0 - tex
            t0, t1, tmid = tex[:, :k], tex[:, 1:k + 1], tex[:, k + 1:]
            if obj.edge > 0:
                g = np.clip(np.concatenate([Fe[lr], Fm[lr]], axis=1) * (-1.0 / obj.edge), 0.0, 1.0)
                w0, w1, wm = g[:, :k], g[:, 1:k + 1], 4.0 * g[:, k + 1:]
            else:
                w0 = w1 = np.ones((len(lr), k))
                wm = np.full((len(lr), k), 4.0)
            ws = w0 + wm + w1
            s[lr] *= np.where(ws > 0, (w0 * t0 + wm * tmid + w1 * t1) / np.where(ws > 0, ws, 1.0),
                              tmid)
    return obj.sigma0 * s * L


class Film:
    """Per-ray accumulators of a batch of rays, composited front to back.

    With an atmosphere (fog / layers) every stretch of a ray contributes T (j I1 + I2) where
    I1 = Int f(s) exp(-sigma (s - s0)) ds and I2 the atmosphere's own in-scatter (atmosphere.py),
    f the atmosphere's transmittance; empty stretches between media are integrated too
    (``gap_to``), so the rule tying fog and clouds holds along the whole ray."""

    def __init__(self, origins, dirs, atmosphere=None):
        n = len(origins)
        self.rgb = np.zeros((n, 3))
        self.T = np.ones(n)
        self.depth = np.full(n, np.inf)
        self.done = np.zeros(n, dtype=bool)
        self.dlen = np.linalg.norm(dirs, axis=1)
        self.origins = origins
        self.udirs = dirs / self.dlen[:, None]
        self.atm = atmosphere if (atmosphere is not None and atmosphere.active) else None
        self.t_done = np.zeros(n)        # depth up to which the atmosphere has been integrated
        if self.atm is not None:
            self.t_done[:] = 0.0

    # atmosphere -----------------------------------------------------------------------------
    def _atm_interval(self, rows, ta, tb, sigma):
        """(I1 (m,), I2 (m, 3)) of stretches [ta, tb] (depths) of rays rows, per world length."""
        dl = self.dlen[rows]
        return self.atm.interval(self.origins[rows], self.udirs[rows], ta * dl, tb * dl, sigma)

    def gap_to(self, rows, t):
        """Integrate the atmosphere over the empty stretch from t_done to t on rays rows."""
        if self.atm is None or len(rows) == 0:
            return
        t0 = self.t_done[rows]
        m = (t > t0) & ~self.done[rows] & (self.T[rows] > 0)
        if np.any(m):
            rr = rows[m]
            _, I2 = self._atm_interval(rr, t0[m], t[m], np.zeros(len(rr)))
            self.rgb[rr] += self.T[rr, None] * I2
        self.t_done[rows] = np.maximum(t0, t)

    def finish(self, far, background, film_transparent):
        """Atmosphere up to the far distance, then the background seen through everything."""
        if self.atm is None:
            if not film_transparent:
                # every ray at once (rays done add nothing): cheaper than gathering the others
                self.rgb += np.where(self.done, 0.0, self.T)[:, None] * np.asarray(background)
            return
        alive = np.nonzero(~self.done)[0]
        self.gap_to(alive, np.full(len(alive), far))
        if not film_transparent:
            f = self.atm.transmittance(self.origins[alive], self.udirs[alive],
                                       far * self.dlen[alive])
            self.rgb[alive] += (self.T[alive] * f)[:, None] * background

    def _weights(self, rows, ta, tb, sigma, L, tau):
        """Per stretch: the factor of j (I1) and the atmosphere's own radiance (I2)."""
        if self.atm is None:
            return L * _phi1(tau), None
        I1, I2 = self._atm_interval(rows, ta, tb, sigma)
        return I1, I2

    # exact pieces ------------------------------------------------------------------------------
    def composite(self, ray, ta, tb, sigma, j, hit_ray=None, hit_t=None, hit_rgb=None):
        """Add pieces (ray, [ta, tb], sigma, j (m, 3)) and opaque hits, all lying behind what was
        composited before on each ray; overlapping pieces add."""
        n = len(self.T)
        hit = np.full(n, np.inf)
        hcol = np.zeros((n, 3))
        if hit_ray is not None and len(hit_ray):
            order = np.lexsort((hit_t, hit_ray))
            hr, ht, hc = hit_ray[order], hit_t[order], hit_rgb[order]
            first = np.ones(len(hr), dtype=bool)
            first[1:] = hr[1:] != hr[:-1]
            hit[hr[first]] = ht[first]
            hcol[hr[first]] = hc[first]
        if len(ray):
            tb = np.minimum(tb, hit[ray])
            ok = tb > ta
            ray, ta, tb, sigma, j = ray[ok], ta[ok], tb[ok], sigma[ok], j[ok]
        if len(ray):
            # elementary intervals of the union of pieces: events sorted by (ray, t)
            er = np.concatenate([ray, ray])
            et = np.concatenate([ta, tb])
            ds = np.concatenate([sigma, -sigma])
            dj = np.concatenate([j, -j])
            order = np.lexsort((et, er))
            er, et, ds, dj = er[order], et[order], ds[order], dj[order]
            cs = np.cumsum(ds)
            cj = np.cumsum(dj, axis=0)
            first = np.ones(len(er), dtype=bool)
            first[1:] = er[1:] != er[:-1]
            start = np.nonzero(first)[0]
            seg = np.cumsum(first) - 1
            s_run = cs - (cs - ds)[start][seg]
            j_run = cj - (cj - dj)[start][seg]
            # interval k runs from event k to event k+1 of the same ray
            valid = np.zeros(len(er), dtype=bool)
            valid[:-1] = er[:-1] == er[1:]
            k = np.nonzero(valid)[0]
            ir = er[k]
            self.gap_to(er[start], et[start])
            self._add_intervals(ir, et[k], et[k + 1], np.maximum(s_run[k], 0.0),
                                np.maximum(j_run[k], 0.0))
            last = np.nonzero(np.append(er[1:] != er[:-1], True))[0]
            if self.atm is not None:
                self.t_done[er[last]] = np.maximum(self.t_done[er[last]], et[last])
        if hit_ray is not None and len(hit_ray):
            hm = np.isfinite(hit) & ~self.done
            hr = np.nonzero(hm)[0]
            self.gap_to(hr, hit[hr])
            f = np.ones(len(hr))
            if self.atm is not None:
                f = self.atm.transmittance(self.origins[hr], self.udirs[hr], hit[hr] * self.dlen[hr])
            self.rgb[hr] += (self.T[hr] * f)[:, None] * hcol[hr]
            setd = hm & (self.T >= 0.5) & ~np.isfinite(self.depth)
            self.depth[setd] = hit[setd]
            self.T[hm] = 0.0
            self.done |= hm

    def _add_intervals(self, ir, t0, t1, s_k, j_k):
        """Composite elementary intervals sorted by (ray, t) with constant sigma and j."""
        n = len(self.T)
        L = (t1 - t0) * self.dlen[ir]
        tau = s_k * L
        ctau = np.cumsum(tau)
        kf = np.ones(len(ir), dtype=bool)
        kf[1:] = ir[1:] != ir[:-1]
        kseg = np.cumsum(kf) - 1
        kstart = np.nonzero(kf)[0]
        before = ctau - tau - (ctau - tau)[kstart][kseg]
        Tb = self.T[ir] * np.exp(-before)
        w, I2 = self._weights(ir, t0, t1, s_k, L, tau)
        contrib = (Tb * w)[:, None] * j_k
        if I2 is not None:
            contrib += Tb[:, None] * I2
        np.add.at(self.rgb, ir, contrib)
        Ta = Tb * np.exp(-tau)
        self._depth_crossings(ir, t0, s_k, Tb, Ta)
        total = np.bincount(ir, weights=tau, minlength=n)
        self.T = self.T * np.exp(-total)

    def _depth_crossings(self, ir, t0, s_k, Tb, Ta):
        cr = (Tb >= 0.5) & (Ta < 0.5) & ~np.isfinite(self.depth[ir])
        if np.any(cr):
            with np.errstate(divide="ignore"):
                dz = np.log(Tb[cr] / 0.5) / (s_k[cr] * self.dlen[ir[cr]])
            np.minimum.at(self.depth, ir[cr], t0[cr] + dz)

    # marched samples ---------------------------------------------------------------------------
    def composite_steps(self, rows, bnd, sigma, j):
        """Composite C consecutive steps on each of the rays ``rows`` (distinct): step c spans
        depths [bnd[:, c], bnd[:, c+1]] with constant sigma[:, c] and source j[:, c]."""
        if self.atm is not None:
            self.gap_to(rows, bnd[:, 0])
        L = (bnd[:, 1:] - bnd[:, :-1]) * self.dlen[rows, None]
        tau = sigma * L
        ctau = np.cumsum(tau, axis=1)
        T0 = self.T[rows]
        Ta = T0[:, None] * np.exp(-ctau)          # after each step, and before it:
        Tb = np.empty_like(Ta)
        Tb[:, 0] = T0
        Tb[:, 1:] = Ta[:, :-1]
        if self.atm is None:
            wt = (Tb * (L * _phi1(tau))).astype(np.float32)     # j is float32
            self.rgb[rows] += np.matmul(wt[:, None, :], j)[:, 0, :]
        else:
            m, C = sigma.shape
            dl = self.dlen[rows]
            if self.atm.fog is not None and self.atm.fog["type"] == "exp" and not self.atm.has_layers:
                ok = np.zeros(m, dtype=bool)       # closed form: exact and cheap
            else:
                # steps far shorter than the atmosphere's scales (Atmosphere.steps)
                I1, I2, ok = self.atm.steps(self.origins[rows], self.udirs[rows],
                                            bnd * dl[:, None], sigma)
            if not np.all(ok):
                ex = np.nonzero(~ok)[0]
                rr = np.repeat(rows[ex], C)
                e1, e2 = self._atm_interval(rr, bnd[ex, :-1].ravel(), bnd[ex, 1:].ravel(),
                                            sigma[ex].ravel())
                if not np.any(ok):
                    I1, I2 = e1.reshape(m, C), e2.reshape(m, C, 3)
                else:
                    I1[ex], I2[ex] = e1.reshape(len(ex), C), e2.reshape(len(ex), C, 3)
            self.rgb[rows] += np.einsum("mc,mck->mk", Tb * I1, j) + np.einsum("mc,mck->mk", Tb, I2)
            self.t_done[rows] = np.maximum(self.t_done[rows], bnd[:, -1])
        cr = (Tb >= 0.5) & (Ta < 0.5)
        if np.any(cr):
            first = np.argmax(cr, axis=1)
            has = cr.any(axis=1) & ~np.isfinite(self.depth[rows])
            ri = np.nonzero(has)[0]
            c = first[ri]
            s_c = sigma[ri, c]
            with np.errstate(divide="ignore"):
                dz = np.log(Tb[ri, c] / 0.5) / (s_c * self.dlen[rows[ri]])
            self.depth[rows[ri]] = bnd[ri, c] + dz
        self.T[rows] = Ta[:, -1]
