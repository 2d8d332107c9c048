"""Functional objects compiled from the scene description into arrays.

An object's free form is, in its own frame (before ``matrix_world``),

    F(X) = Q(X) + sum_i f_i * max(Q_i(X), 0)^3        inside where F <= 0

with Q the base quadric (negative inside) and Q_i the perturbation quadrics (positive on their
support).  Its extinction is sigma(X) = sigma0 * s(F(X)) * tau(X), s = 1 inside when the edge width
w = 0 and clamp(-F/w, 0, 1) otherwise, tau = 1, t(X) or 1 - t(X) for the texture value t.
"""

import hashlib
import math
import threading
from collections import OrderedDict

import numpy as np

from . import quadrics as qd
from .errors import SceneError
from .indexing import ranges

BIG = 1e30

#: what CompiledObject works out about its shape once asked (its perturbations' support boxes,
#: their features, its band, its bricks' lists, the perturbations its chords meet), kept between
#: renders for the objects last compiled, by their definition (_definition_key): a render of the
#: same clouds -- the next viewport pass, the next frame of a camera move, the benchmark's runs --
#: compiles them anew but does not work these out again (the cloud of 1000 bulges' bricks alone
#: took 29 ms a render, in each worker).  Read-only arrays: nothing changes them in place
_MEMO = OrderedDict()
_MEMO_SIZE = 32
_memo_lock = threading.Lock()


def _definition_key(kind, edge, M, coef, pcoef, amp, bounds):
    """A digest of everything an object's shape and band follow from."""
    h = hashlib.blake2b(digest_size=20)
    h.update(f"{kind}|{edge!r}|{len(amp)}|{bounds is None}".encode())
    for a in (M, coef, pcoef, amp) + (() if bounds is None else tuple(bounds)):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.digest()


def _memo_for(key):
    """The shared dict of results for an object definition (made empty when new; the oldest
    definitions dropped beyond _MEMO_SIZE)."""
    with _memo_lock:
        m = _MEMO.get(key)
        if m is None:
            m = _MEMO[key] = {}
            while len(_MEMO) > _MEMO_SIZE:
                _MEMO.popitem(last=False)
        else:
            _MEMO.move_to_end(key)
        return m


def _frozen(*arrays):
    """The arrays made read-only (shared between compiled objects and threads)."""
    for a in arrays:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    return arrays


def clear_memo():
    """Forget every object definition's results (tests; memory)."""
    with _memo_lock:
        _MEMO.clear()


def primitive_coef(prim):
    """Object-space coefficients (10,) of a primitive, and whether it is bounded."""
    kind = prim["type"]
    if kind == "ellipsoid":
        return qd.ellipsoid_coef([0, 0, 0], prim["radii"], 1.0), True
    if kind in ("cylinder", "cone", "paraboloid"):
        a, b = (float(v) for v in prim["radii"])
        coef = np.zeros(10)
        coef[0], coef[1] = 1 / a ** 2, 1 / b ** 2
        if kind == "cylinder":
            coef[9] = -1.0
        elif kind == "cone":
            coef[2] = -1.0
        else:
            coef[8] = -1.0
        return coef, False
    if kind == "hyperboloid":
        a, b, c = (float(v) for v in prim["radii"])
        coef = np.zeros(10)
        if int(prim["sheets"]) == 1:
            coef[:3] = [1 / a ** 2, 1 / b ** 2, -1 / c ** 2]
            coef[9] = -1.0
        else:   # two sheets: inside the bowls around the z axis, beyond |z| = c
            coef[:3] = [1 / a ** 2, 1 / b ** 2, -1 / c ** 2]
            coef[9] = 1.0
        return coef, False
    if kind == "plane":
        n = np.asarray(prim["normal"], dtype=np.float64)
        coef = np.zeros(10)
        coef[6:9] = n
        coef[9] = -float(prim["offset"])
        return coef, False
    if kind == "general":
        coef = qd.coefficients_from_dict(prim["coefficients"])
        return coef, _positive_definite(coef)
    raise SceneError("primitive.type", f"unknown primitive {kind!r}")


def _positive_definite(coef):
    A, _, _ = qd.matrix_parts(coef)
    lam = np.linalg.eigvalsh(A)
    return bool(lam.min() > 1e-12 * max(abs(lam).max(), 1e-300))


def quadric_boxes(coefs):
    """Axis-aligned boxes (lo, hi (K, 3)) of {Q_k <= 0} for quadrics coefs (K, 10), and whether
    each is bounded (A positive definite); unbounded ones span everything, empty ones nothing
    (lo = inf, hi = -inf)."""
    coefs = np.asarray(coefs, dtype=np.float64).reshape(-1, 10)
    K = len(coefs)
    lo = np.full((K, 3), -np.inf)
    hi = np.full((K, 3), np.inf)
    if K == 0:
        return lo, hi, np.zeros(0, dtype=bool)
    A, b, c = qd.matrix_parts(coefs)
    lam = np.linalg.eigvalsh(A)
    bounded = lam.min(axis=1) > 1e-12 * np.maximum(np.abs(lam).max(axis=1), 1e-300)
    pd = np.nonzero(bounded)[0]
    if len(pd):
        Ainv = np.linalg.inv(A[pd])
        bp = b[pd]
        x0 = -0.5 * np.einsum("kij,kj->ki", Ainv, bp)
        k = c[pd] - 0.25 * np.einsum("ki,kij,kj->k", bp, Ainv, bp)
        half = np.sqrt(np.maximum(-k[:, None] * np.einsum("kii->ki", Ainv), 0.0)) * (1 + 1e-9) \
            + 1e-300
        empty = k > 0
        lo[pd] = np.where(empty[:, None], np.inf, x0 - half)
        hi[pd] = np.where(empty[:, None], -np.inf, x0 + half)
    return lo, hi, bounded


def quadric_box(coef):
    """Axis-aligned box of {Q <= 0} for a quadric with positive definite A (None when empty)."""
    lo, hi, _ = quadric_boxes(coef)
    if np.any(lo[0] > hi[0]):
        return None
    return lo[0], hi[0]


class Ramp:
    """Colour as a piecewise-linear function of the texture value t."""

    def __init__(self, stops):
        self.t = np.array([float(s[0]) for s in stops])
        self.rgb = np.array([[float(v) for v in s[1]] for s in stops])

    def __call__(self, t):
        t = np.asarray(t, dtype=np.float64)
        return np.stack([np.interp(t, self.t, self.rgb[:, k]) for k in range(3)], axis=-1)

    @property
    def max(self):
        return self.rgb.max(axis=0)


def colour(value):
    if isinstance(value, dict):
        return Ramp(value["ramp"])
    return np.asarray(value, dtype=np.float64)


class CompiledObject:
    def __init__(self, index, spec, base_dir=None, make_texture=None):
        self.index = index
        self.name = spec.get("name", f"object{index}")
        path = f"objects[{index}]"
        self.M = np.asarray(spec.get("matrix_world", np.eye(4)), dtype=np.float64)
        self.Minv = np.linalg.inv(self.M)
        self.coef, bounded = primitive_coef(spec["primitive"])
        self.forms = qd.PrincipalForms(self.coef[None])
        perts = spec.get("perturbations") or []
        self.pcoef = np.zeros((len(perts), 10))
        ell = []
        for k, p in enumerate(perts):
            if "quadric" in p:
                self.pcoef[k] = qd.coefficients_from_dict(p["quadric"])
            else:
                ell.append(k)
        if ell:
            # the ellipsoidal bulges all at once (1000 of them: 41 ms one by one)
            self.pcoef[ell] = qd.ellipsoid_coefs([perts[k]["center"] for k in ell],
                                                 [perts[k]["radii"] for k in ell], -1.0)
        self.amp = np.array([float(p["amplitude"]) for p in perts], dtype=np.float64)
        self.npert = len(self.amp)
        self.pforms = qd.PrincipalForms(self.pcoef) if self.npert else None
        b = spec.get("bounds")
        self.bounds = None if b is None else (np.asarray(b["min"], float), np.asarray(b["max"], float))
        mat = spec["material"]
        self._memo = _memo_for(_definition_key(
            mat["type"], float(mat.get("edge", 0.0)) if mat["type"] == "volume" else 0.0,
            self.M, self.coef, self.pcoef, self.amp, self.bounds))

        # object-space box that contains {F <= 0}: dents only shrink the base's inside,
        # bulges (f < 0) can add their support
        box = None
        if bounded:
            box = quadric_box(self.coef)
            if box is None:        # the base is empty: only bulges can make an inside
                box = (np.full(3, np.inf), np.full(3, -np.inf))
            slo, shi, bounded_support = self._support_boxes()
            bulges = np.nonzero(self.amp < 0)[0]
            open_ = bulges[~bounded_support[bulges]]
            if len(open_):
                if self.bounds is None:
                    raise SceneError(
                        f"{path}.bounds",
                        f"required: perturbations[{open_[0]}] bulges outwards with an unbounded "
                        "support, so the object has no finite extent without a clip box")
                box = None
            elif len(bulges):
                box = (np.minimum(box[0], slo[bulges].min(axis=0)),
                       np.maximum(box[1], shi[bulges].max(axis=0)))
        if self.bounds is not None:
            if box is None:
                box = self.bounds
            else:
                box = (np.maximum(box[0], self.bounds[0]), np.minimum(box[1], self.bounds[1]))
        if box is None:
            raise SceneError(f"{path}.bounds", "required for an unbounded primitive")
        self.box = box
        self.box_empty = bool(np.any(box[0] > box[1]))

        self.kind = mat["type"]
        self.texture = None
        self.inverse = False
        if mat.get("texture") and make_texture is not None:
            self.texture = make_texture(mat["texture"], base_dir)
            self.inverse = mat.get("texture_mode", "proportional") == "inverse"
        if self.kind == "volume":
            self.sigma0 = float(mat["density"])
            self.edge = float(mat.get("edge", 0.0))
            self.albedo = colour(mat.get("albedo", [1.0, 1.0, 1.0]))
            self.emission = np.asarray(mat.get("emission", [0.0, 0.0, 0.0]), dtype=np.float64)
            self.phase = (float(mat.get("phase_g", 0.0)), float(mat.get("phase_g2", 0.0)),
                          float(mat.get("phase_blend", 0.0)))
        else:
            self.sigma0 = np.inf
            self.edge = 0.0
            self.color = colour(mat.get("color", [1.0, 1.0, 1.0]))
            self.shading = mat.get("shading", "flat")
            self.material = mat
        self.emissive = self.kind == "volume" and bool(np.any(self.emission > 0))

    # world extent ------------------------------------------------------------------------------
    def world_corners(self):
        return qd.box_corners(*self.box) @ self.M[:3, :3].T + self.M[:3, 3]

    def world_box(self):
        c = self.world_corners()
        return c.min(axis=0), c.max(axis=0)

    # point evaluation (object space) ------------------------------------------------------------
    BRICKS = 6            # bricks per axis of the object's box, for perturbation pruning
    # below this many perturbations F sums them all: sorting points into bricks costs about
    # what 40-50 perturbations cost per point (bench: 18 perturbations 129 ns direct against
    # 332 ns by bricks; 100: 1044 against 600)
    BRICK_MIN_PERTS = 48

    def _kept(self, key, make):
        """make()'s result for this object's definition, worked out once (_MEMO)."""
        m = self._memo
        if key not in m:
            m[key] = make()
        return m[key]

    def _support_boxes(self):
        """Object-space boxes of the perturbations' supports (Q_i > 0) and whether each is
        bounded; unbounded ones span everything, empty ones nothing (lo = inf, hi = -inf)."""
        return self._kept("sboxes", lambda: _frozen(*quadric_boxes(-self.pcoef)))

    def _bulge_features(self):
        """(sizes, puffs) of the perturbations with a bounded, non-empty support (object space):
        each one's feature size and whether it is a puff of its own.  The size is its support
        box's smallest half-width w -- or, for a bulge whose F at its centre (where Q peaks at
        Q_c) lies above minus its amplitude there, a = -f Q_c^3 (the bulge alone lifts that
        spot out of the air), the radius of the medium it makes: with the rest of F held at its
        centre's value, F <= 0 where (Q / Q_c)^3 >= 1 + F_c / a, i.e. within s w of the centre,
        s = sqrt(1 - (1 + F_c / a)^(1/3)).  Bulges that overlap into one medium (F_c far below
        -a) keep their support's size, so do dents and bulges that reach no medium (F_c >= 0)."""
        return self._kept("bfeat", self._work_out_bulge_features)

    def _work_out_bulge_features(self):
        slo, shi, bounded = self._support_boxes()
        ok = np.nonzero(bounded & np.all(shi >= slo, axis=1))[0]
        w = 0.5 * (shi - slo)[ok].min(axis=1) if len(ok) else np.zeros(0)
        puff = np.zeros(len(ok), dtype=bool)
        s = np.ones(len(ok))
        bul = np.nonzero(self.amp[ok] < 0)[0]
        if len(bul):
            A, b, _ = qd.matrix_parts(self.pcoef[ok[bul]])
            # the support's peak: grad Q = 2 A x + b = 0 (A negative definite: bounded)
            ctr = np.linalg.solve(2.0 * A, -b[..., None])[..., 0]
            qc = np.einsum("kj,kj->k", qd.phi(ctr), self.pcoef[ok[bul]])
            a = -self.amp[ok[bul]] * np.maximum(qc, 0.0) ** 3
            fc = self._F_direct(ctr) if self.npert <= 2048 else self.F(ctr)
            own = (fc < 0) & (fc > -a) & (a > 0)
            with np.errstate(invalid="ignore", divide="ignore"):
                ss = np.sqrt(np.clip(1.0 - np.cbrt(1.0 + fc / a), 0.0, 1.0))
            s[bul[own]] = ss[own]
            puff[bul[own]] = True
        return _frozen(w * s, puff)

    def _F_direct(self, p):
        """F at points p (n, 3) summing every perturbation, in chunks of points: F's way with
        few perturbations or points, and _bulge_features' for the bulges' centres (cheaper than
        sorting them into bricks, whose lists took the cloud of 1000 bulges 14 ms to build,
        against 6 ms for its 1000 centres so)."""
        ph = qd.phi(p)
        v = ph @ self.coef
        if not self.npert:
            return v
        step = max(1, (1 << 18) // self.npert)
        for s0 in range(0, len(p), step):
            q = np.maximum(ph[s0:s0 + step] @ self.pcoef.T, 0.0)
            v[s0:s0 + step] += (q * q * q) @ self.amp
        return v

    def perturbation_size(self, puffs=False, least=0.0):
        """The typical size of the perturbations' features: the median of _bulge_features'
        sizes (object space; a puff counts by its own radius), or with puffs that of the puffs
        alone (those being the features of a cloud of puffs), of those at least ``least``; inf
        without any."""
        sizes, puff = self._bulge_features()
        if puffs:
            sizes = sizes[puff]
        sizes = sizes[sizes >= least]
        return float(np.median(sizes)) if len(sizes) else math.inf

    def puff_fraction(self):
        """The fraction of the bounded perturbations that are puffs of their own
        (_bulge_features): a cloud of separate puffs, whose sharp-edged shadows fall on one
        another, rather than bulges merged into one medium; 0 without any."""
        _, puff = self._bulge_features()
        return float(np.mean(puff)) if len(puff) else 0.0

    def band_thickness(self, n=8192):
        """The soft edge's band (-edge < F < 0) across its thickness, world units: the median of
        edge / |grad F| (F's gradient taken to world space) over the band's points among n
        points spread over the object's box (a fixed sequence: the same every render).  0 when
        the medium is there but no point falls in its band (far thinner than the box / n^(1/3));
        inf for a hard edge, an unbounded box or no medium at those points."""
        return self._kept(("band", n), lambda: self._work_out_band(n))

    def _work_out_band(self, n):
        lo, hi = self.box
        if not (self.edge > 0 and np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            return math.inf
        p = lo + (hi - lo) * np.random.default_rng(12345).random((n, 3))
        Fv = self.F(p)
        band = np.nonzero((Fv < 0) & (Fv > -self.edge))[0]
        if len(band) >= 16:
            gw = self.gradient(p[band]) @ self.Minv[:3, :3]
            return float(np.median(self.edge / np.maximum(np.linalg.norm(gw, axis=1), 1e-300)))
        return 0.0 if np.any(Fv < 0) else math.inf

    def perturbations_per_chord(self, direction, n=8):
        """How many perturbations a line along direction (world) meets on average, over the
        lines of an n x n grid across the object's world box (at the centres of the cells of
        its shadow's bounding rectangle) that meet where its medium can be (zscan.
        RayCoefficients: each line keeps the perturbations whose support it pierces).  What an
        exact shadow ray through the medium carries (its cost grows with it)."""
        return self._kept(("chord", np.asarray(direction, dtype=np.float64).tobytes(), n),
                          lambda: self._work_out_perturbations_per_chord(direction, n))

    def _work_out_perturbations_per_chord(self, direction, n):
        from . import zscan
        lo, hi = self.world_box()
        if self.npert == 0 or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            return float(self.npert)
        u, v, d = qd.frame(direction)
        r = 0.5 * float(np.linalg.norm(hi - lo))
        c = 0.5 * (lo + hi)
        uv = (qd.box_corners(lo, hi) - c) @ np.stack([u, v]).T
        f = (np.arange(n) + 0.5) / n
        a, b = np.meshgrid(uv[:, 0].min() + np.ptp(uv[:, 0]) * f, uv[:, 1].min() + np.ptp(uv[:, 1]) * f)
        o = c + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v - (r + 1.0) * d
        big = np.full(len(o), 2.0 * r + 2.0)
        rc = zscan.RayCoefficients(self, o, np.broadcast_to(d, o.shape).copy(), np.arange(self.npert),
                                   t_lo=np.zeros(len(o)), t_hi=big)
        meet = np.nonzero(rc.clip1 > np.maximum(rc.clip0, 0.0))[0]
        if len(meet) == 0 or rc.amp is None:
            return 0.0
        return float(np.count_nonzero(rc.amp[meet], axis=1).mean())

    def _brick_lists(self):
        """For a grid of bricks over the object's box, the perturbations whose support meets
        each brick (so that F at a point costs only the perturbations near it)."""
        return self._kept("bricks", self._work_out_brick_lists)

    def _work_out_brick_lists(self):
        nb = self.BRICKS
        lo, hi = self.box
        size = np.maximum(hi - lo, 1e-300) / nb
        slo, shi, _ = self._support_boxes()
        i0 = np.clip(np.floor((slo - lo) / size), 0, nb - 1).astype(np.int64)
        i1 = np.clip(np.floor((shi - lo) / size), 0, nb - 1).astype(np.int64)
        # every (perturbation, brick) pair of the supports' brick ranges at once (the cloud of
        # 1000 bulges' lists took 29 ms in a loop over them), each brick's list in increasing
        # perturbation order
        ks = np.nonzero(~(np.any(slo > shi, axis=1) | np.any(shi < lo, axis=1)
                          | np.any(slo > hi, axis=1)))[0]
        span = i1[ks] - i0[ks] + 1                              # bricks per axis
        cnt = span.prod(axis=1)
        kk = np.repeat(ks, cnt)
        j = ranges(np.zeros_like(cnt), cnt)                     # each pair's brick, 0..cnt-1
        sy, sz = np.repeat(span[:, 1], cnt), np.repeat(span[:, 2], cnt)
        a = i0[kk, 0] + j // (sy * sz)
        b = i0[kk, 1] + (j // sz) % sy
        c = i0[kk, 2] + j % sz
        bid = (a * nb + b) * nb + c
        order = np.argsort(bid, kind="stable")
        cuts = np.cumsum(np.bincount(bid, minlength=nb ** 3))[:-1]
        lists = np.split(kk[order].astype(np.int64), cuts)
        return (*_frozen(lo.copy(), size), list(_frozen(*lists)))

    def F(self, p):
        """F at object-space points (n, 3); with many perturbations each point evaluates only
        those whose support box meets its brick of the object's box."""
        if (self.npert < self.BRICK_MIN_PERTS or len(p) * self.npert < 65536
                or not np.all(np.isfinite(self.box[0]))):
            return self._F_direct(p)
        ph = qd.phi(p)
        v = ph @ self.coef
        lo, size, lists = self._brick_lists()
        nb = self.BRICKS
        ijk = np.clip(np.floor((p - lo) / size), 0, nb - 1).astype(np.int64)
        bid = (ijk[:, 0] * nb + ijk[:, 1]) * nb + ijk[:, 2]
        order = np.argsort(bid, kind="stable")
        sb = bid[order]
        starts = np.searchsorted(sb, np.arange(nb ** 3))
        ends = np.searchsorted(sb, np.arange(nb ** 3), side="right")
        for b in np.nonzero(ends > starts)[0]:
            ks = lists[b]
            if len(ks) == 0:
                continue
            idx = order[starts[b]:ends[b]]
            q = np.maximum(ph[idx] @ self.pcoef[ks].T, 0.0)
            v[idx] += (q * q * q) @ self.amp[ks]
        return v

    def gradient(self, p):
        g = qd.gradient(self.coef, p)
        if self.npert:
            q = np.maximum(qd.evaluate(self.pcoef, p), 0.0)     # (n, K)
            live = np.nonzero(np.any(q > 0, axis=0))[0]
            if len(live):
                # sum_k 3 amp_k q_k^2 grad Q_k, grad Q_k = 2 A_k p + b_k, as two products
                w = 3.0 * self.amp[live] * q[:, live] ** 2           # (n, k)
                A, b, _ = qd.matrix_parts(self.pcoef[live])
                WA = (w @ A.reshape(len(live), 9)).reshape(-1, 3, 3)
                g = g + 2.0 * np.einsum("nij,nj->ni", WA, p) + w @ b
        return g

    def texture_value(self, p):
        if self.texture is None:
            return None
        return self.texture.sample(p)

    def shape(self, Fv):
        """s(F): 1 inside for a hard edge, clamp(-F / w, 0, 1) for a soft one."""
        if self.edge > 0:
            return np.clip(-Fv / self.edge, 0.0, 1.0)
        return (Fv <= 0).astype(np.float64)

    def tau(self, t):
        if t is None:
            return 1.0
        return 1.0 - t if self.inverse else t

    def in_box(self, p):
        if self.bounds is None:
            return np.ones(len(p), dtype=bool)
        return in_box(p, *self.bounds)

    def sigma(self, p):
        """Extinction at object-space points (n, 3) (volumes only)."""
        Fv = self.F(p)
        s = self.shape(Fv) * self.in_box(p)
        t = self.texture_value(p)
        return self.sigma0 * s * self.tau(t)

    def to_object(self, points_world):
        return qd.transform(points_world, self.Minv[:3, :3], self.Minv[:3, 3])


def in_box(p, lo, hi):
    """Which points (n, 3) lie in the box [lo, hi], axis by axis (a reduction over the
    3 columns of (n, 3) comparisons takes several times longer)."""
    m = (p[:, 0] >= lo[0]) & (p[:, 0] <= hi[0])
    for ax in (1, 2):
        m &= p[:, ax] >= lo[ax]
        m &= p[:, ax] <= hi[ax]
    return m


class CompiledScene:
    def __init__(self, scene, base_dir=None):
        try:
            from .textures import make_texture
        except ImportError:          # pragma: no cover - textures module missing
            make_texture = None
        self.objects = []
        for i, spec in enumerate(scene.get("objects", [])):
            obj = CompiledObject(i, spec, base_dir, make_texture)
            if not obj.box_empty:
                self.objects.append(obj)
        self.volumes = [o for o in self.objects if o.kind == "volume"]
        self.surfaces = [o for o in self.objects if o.kind == "surface"]

    def sigma_world(self, points):
        """Total extinction of all volume objects at world points (n, 3)."""
        points = np.asarray(points, dtype=np.float64)
        out = np.zeros(len(points))
        for o in self.volumes:
            p = o.to_object(points)
            m = in_box(p, *o.box)
            if m.all():
                out += o.sigma(p)
            elif np.any(m):
                out[m] += o.sigma(p[m])
        return out

    def opaque_world(self, points):
        """True where a point lies inside an opaque surface object."""
        points = np.asarray(points, dtype=np.float64)
        out = np.zeros(len(points), dtype=bool)
        for o in self.surfaces:
            p = o.to_object(points)
            m = in_box(p, *o.box)
            if np.any(m):
                out[m] |= o.F(p[m]) <= 0
        return out

    def world_box(self, kinds=("volume", "surface")):
        boxes = [o.world_box() for o in self.objects if o.kind in kinds]
        if not boxes:
            return None
        return (np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0))


def compile_scene(scene, base_dir=None):
    return CompiledScene(scene, base_dir)
