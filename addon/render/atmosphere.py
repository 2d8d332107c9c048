"""Fog functions and the layered atmosphere (issue 3).

Everything is measured along camera rays ``X(s) = origin + s * dir`` (``dir`` unit, ``origin`` the
eye), ``s`` the distance from the eye in world units.  The atmosphere is described by two functions
of ``s`` (see ``docs/lighting.md``):

* ``f(s)``  -- transmittance of the atmosphere from the eye to ``s`` (fog x layers);
* ``g(s)``  -- radiance scattered in by the atmosphere per unit length at ``s``, already attenuated
  by the atmosphere between ``s`` and the eye.

The renderer composites ``L = Int f T_cloud j ds + Int g T_cloud ds + f(D) T_cloud(D) background``
from elementary intervals of constant cloud extinction ``sigma`` and source ``j`` with
:meth:`Atmosphere.interval`:  ``contribution = T_before * (j * I1 + I2)``.

Fog (``d`` = distance from the eye)::

    linear: f = clamp((end - d) / (end - start), 0, 1)     start == end: f = 1 for d < start, else 0
    exp:    f = exp(-density * max(d - start, 0))
    exp2:   f = exp(-(density * max(d - start, 0))**2)      (start defaults to 0)
    in-scatter g_fog = -f'(d) * fog_color   (a Dirac step of fog_color at d = start when start == end)

Layers: ``[{altitude, color, attenuation}, ...]`` with non-decreasing world-z altitudes; between
neighbours colour ``c(z)`` and attenuation ``a(z)`` (per world unit) vary linearly with altitude,
equal altitudes make a sharp step, outside the list there is no atmosphere.  Along a ray
``T_layers(s) = exp(-Int_0^s a(z(u)) du)`` and the in-scatter is ``c(z) a(z) T_layers``.  Fog and
layers together: transmittances multiply, the in-scatter of each is attenuated by the other.

The layer optical depth is computed exactly (piecewise trapezoids between altitude crossings, valid
for every ray direction including horizontal ones).  ``interval`` is exact in closed form when there
are no layers and the fog is ``exp`` (or absent); otherwise it is Gauss-Legendre quadrature on the
pieces between which every factor is smooth (altitude crossings, fog start/end), with the order
chosen from the exponent variation on each piece, and the range cut where the total optical depth
from ``s0`` exceeds 40 (the tail is below e^-40 of the start); the relative error is below 1e-9.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Atmosphere"]

_E_CLIP = 40.0          # optical depth (from s0) beyond which an interval's integrand is dropped
_STEP_FOG_TAU = 0.2     # Atmosphere.steps: the fog's optical depth per step it models
_FAR = 1e13             # stands for "infinity" in interval ends
_GL = {n: np.polynomial.legendre.leggauss(n) for n in (8, 16, 32)}


def _ramp(x):
    """(1 - e^-x (1 + x)) / x^2 = Int_0^1 u e^(-x u) du, for x >= 0 (1/2 at 0)."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        xs = np.where(x < 1e-3, 1.0, x)
        big = -(np.expm1(-xs) + xs * np.exp(-xs)) / (xs * xs)
    return np.where(x < 1e-3, 0.5 - x / 3.0 + x * x / 8.0, big)


def _expint(k, length):
    """Int_0^length exp(-k u) du for k >= 0 (length may be inf)."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        x = k * length
        small = x < 1e-8
        big = -np.expm1(-np.where(small, 1.0, x)) / np.where(small, 1.0, k)
        out = np.where(small, length * (1.0 - 0.5 * np.where(small, x, 0.0)), big)
    return out


class Atmosphere:
    """Fog and layered atmosphere from the normalized ``scene["atmosphere"]`` (may be None)."""

    def __init__(self, spec):
        spec = spec or {}
        fog = spec.get("fog")
        layers = spec.get("layers")
        self.fog = None
        if fog is not None:
            self.fog = {
                "type": fog["type"],
                "color": np.asarray(fog.get("color", [1.0, 1.0, 1.0]), dtype=np.float64).reshape(3),
                "start": float(fog.get("start", 0.0)),
                "end": float(fog.get("end", 100.0)),
                "density": float(fog.get("density", 0.01)),
            }
            if self.fog["type"] in ("exp", "exp2") and self.fog["density"] <= 0.0:
                self.fog = None           # f == 1 everywhere: no fog at all
        self.alt = self.att = self.col = None
        if layers:
            alt = np.array([float(la["altitude"]) for la in layers], dtype=np.float64)
            att = np.array([float(la["attenuation"]) for la in layers], dtype=np.float64)
            col = np.array([la["color"] for la in layers], dtype=np.float64).reshape(-1, 3)
            if len(alt) >= 2 and np.any(att > 0) and alt[-1] > alt[0]:
                if np.any(np.diff(alt) < 0):
                    raise ValueError("atmosphere layers must have non-decreasing altitudes")
                self.alt, self.att, self.col = alt, att, col
                # per altitude segment: its base, height, and attenuation and colour with their
                # slopes (0 across a sharp step)
                h = np.diff(alt)
                inv = np.where(h > 0, 1.0 / np.where(h > 0, h, 1.0), 0.0)
                self._segments = (alt[:-1], h, att[:-1], np.diff(att) * inv, col[:-1],
                                  np.diff(col, axis=0) * inv[:, None])
        self.has_layers = self.alt is not None
        self.active = self.fog is not None or self.has_layers

    # ------------------------------------------------------------------ fog
    def _fog_f(self, s):
        fog = self.fog
        if fog is None:
            return np.ones_like(s)
        t, rho = fog["type"], fog["density"]
        a, b = fog["start"], fog["end"]
        with np.errstate(over="ignore", invalid="ignore"):
            if t == "exp":
                return np.exp(-rho * np.maximum(s - a, 0.0))
            if t == "exp2":
                return np.exp(-np.square(rho * np.maximum(s - a, 0.0)))
        if b > a:
            return np.clip((b - s) / (b - a), 0.0, 1.0)
        return np.where(s < a, 1.0, 0.0)

    def _fog_rate(self, s, f):
        """-f'(s) (without the Dirac part of a step fog)."""
        fog = self.fog
        if fog is None:
            return np.zeros_like(s)
        t, rho = fog["type"], fog["density"]
        a, b = fog["start"], fog["end"]
        if t == "exp":
            return np.where(s > a, rho * f, 0.0)
        if t == "exp2":
            return 2.0 * rho * rho * np.maximum(s - a, 0.0) * f
        if b > a:
            return np.where((s > a) & (s < b), 1.0 / (b - a), 0.0)
        return np.zeros_like(s)

    def _fog_exponent(self, s):
        """The part of -ln f that is used to cut intervals (0 for linear fog, a polynomial factor)."""
        fog = self.fog
        if fog is None or fog["type"] == "linear":
            return np.zeros_like(s)
        rho = fog["density"]
        x = rho * np.maximum(s - fog["start"], 0.0)
        return x if fog["type"] == "exp" else np.square(x)

    # --------------------------------------------------------------- layers
    def _layer_ac(self, j, z):
        """Attenuation (..,) and colour (..,3) at altitudes z inside layer interval j (-1/K-1 = none)."""
        z0, h, a0, sa, c0, sc = self._segments
        ok = (j >= 0) & (j < len(z0))
        jj = np.clip(j, 0, len(z0) - 1)
        with np.errstate(invalid="ignore"):
            u = np.clip(z - np.take(z0, jj), 0.0, np.take(h, jj))
        u = np.where(ok & np.isfinite(u), u, 0.0)
        a = np.where(ok, np.take(a0, jj) + u * np.take(sa, jj), 0.0)
        c = np.take(c0, jj, axis=0) + u[..., None] * np.take(sc, jj, axis=0)
        c *= ok[..., None]
        return a, c

    def _layer_index(self, z):
        j = np.searchsorted(self.alt, z, side="right") - 1
        return np.where(np.isfinite(z), j, -1)

    @staticmethod
    def _z_at(oz, dz, s):
        with np.errstate(invalid="ignore", over="ignore"):
            return oz + np.where(dz != 0.0, s * dz, 0.0)

    def _crossings(self, oz, dz):
        """(n, K) distances at which the rays cross the layer altitudes (inf when horizontal)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (self.alt[None, :] - oz[:, None]) / dz[:, None]
        return np.where(np.isfinite(x), x, np.inf)

    def _pieces(self, oz, dz, lo, hi, extra=None):
        """Sorted piece ends (n, m+1) covering [lo, hi] split at the layer crossings (and extra)."""
        cols = [lo[:, None]]
        if self.has_layers:
            cols.append(np.clip(self._crossings(oz, dz), lo[:, None], hi[:, None]))
        if extra is not None:
            cols.append(np.clip(extra, lo[:, None], hi[:, None]))
        cols.append(hi[:, None])
        return np.sort(np.concatenate(cols, axis=1), axis=1)

    def _piece_layers(self, oz, dz, pa, pb):
        """Per piece: attenuation and colour at both ends, optical depth of the piece."""
        with np.errstate(invalid="ignore"):
            mid = 0.5 * (pa + pb)
            mid = np.where(np.isfinite(mid), mid, pa)
        zoz, zdz = oz[:, None], dz[:, None]
        j = self._layer_index(self._z_at(zoz, zdz, mid))
        # a very long last piece: its midpoint altitude must still be inside (horizontal rays)
        a_a, c_a = self._layer_ac(j, self._z_at(zoz, zdz, pa))
        a_b, c_b = self._layer_ac(j, self._z_at(zoz, zdz, pb))
        length = pb - pa
        with np.errstate(invalid="ignore", over="ignore"):
            mean = 0.5 * (a_a + a_b)
            d = np.where(mean > 0, length * mean, 0.0)
        return j, a_a, a_b, c_a, c_b, d

    def _layer_tau(self, oz, dz, s):
        if not self.has_layers:
            return np.zeros_like(s)
        z0 = np.zeros_like(s)
        p = self._pieces(oz, dz, z0, s)
        *_, d = self._piece_layers(oz, dz, p[:, :-1], p[:, 1:])
        return d.sum(axis=1)

    # ---------------------------------------------------------------- public
    @staticmethod
    def _prep(origins, dirs, *vals):
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        n = max(len(o), len(d), *(np.size(v) for v in vals))
        o = np.broadcast_to(o, (n, 3))
        d = np.broadcast_to(d, (n, 3))
        vs = [np.broadcast_to(np.asarray(v, dtype=np.float64).reshape(-1), (n,)).copy() for v in vals]
        return o, d, vs

    def transmittance(self, origins, dirs, s):
        """f(s): transmittance of fog x layers from the eye to distance s along each ray, (n,)."""
        o, d, (s,) = self._prep(origins, dirs, s)
        f = self._fog_f(s)
        if self.has_layers:
            f = f * np.exp(-self._layer_tau(o[:, 2].copy(), d[:, 2].copy(), s))
        return f

    def inscatter(self, origins, dirs, s0, s1):
        """Atmosphere radiance added between s0 and s1 when nothing else is there, (n,3) (= I2, sigma=0)."""
        n = len(np.asarray(origins).reshape(-1, 3))
        return self.interval(origins, dirs, s0, s1, np.zeros(n))[1]

    def interval(self, origins, dirs, s0, s1, sigma):
        """(I1 (n,), I2 (n,3)) over [s0, s1] with constant cloud extinction sigma (n,) >= 0.

        I1 = Int f(s) exp(-sigma (s - s0)) ds,  I2 = Int g(s) exp(-sigma (s - s0)) ds.
        s1 may be inf (then I1 is inf where nothing attenuates; I2 stays finite).
        """
        o, d, (s0, s1, sigma) = self._prep(origins, dirs, s0, s1, sigma)
        n = len(s0)
        sigma = np.maximum(sigma, 0.0)
        length = np.maximum(s1 - s0, 0.0)
        if not self.active:
            return _expint(sigma, length), np.zeros((n, 3))
        fog = self.fog
        if not self.has_layers and fog["type"] == "exp":
            # exact: f = 1 before start, exp(-rho (s - start)) after
            rho, a = fog["density"], fog["start"]
            s1c = s0 + length
            sb = np.clip(a, s0, s1c)
            i1a = _expint(sigma, sb - s0)
            with np.errstate(over="ignore", invalid="ignore"):
                i1b = np.exp(-sigma * (sb - s0) - rho * (sb - a)) * _expint(rho + sigma, s1c - sb)
            i1b = np.where(s1c > sb, i1b, 0.0)
            return i1a + i1b, (rho * i1b)[:, None] * fog["color"][None, :]
        return self._interval_quadrature(o, d, s0, np.maximum(s1, s0), sigma)

    def steps(self, origins, dirs, s, sigma):
        """(I1 (m, C), I2 (m, C, 3), ok (m,)): :meth:`interval` of the consecutive steps
        [s[:, c], s[:, c+1]] of each ray (s (m, C+1) non-decreasing distances from the eye,
        sigma (m, C) the cloud's extinction per unit length on each step), for steps far shorter
        than the atmosphere's own scales (the marched Z-scan's steps inside clouds).

        On each step the atmosphere's transmittance is taken as an exponential: through its
        values at both ends for the fog (exact for exp fog), at the mean of the layer
        attenuation at both ends for the layers (exact: linear in altitude inside a layer); the
        in-scatter per unit length and unit transmittance (fog rate -f'/f x fog colour + layer
        attenuation x colour) as linear between its values at both ends (exact for exp and
        exp2 fog), integrated exactly against the step's exponential.  Not covered (ok False,
        the caller integrates them with :meth:`interval`): rows whose steps cross a layer
        altitude, the fog's start or the linear fog's end (the rates jump or kink there), where
        the transmittance falls to 0 (a step fog), or where a step holds a fog optical depth
        above _STEP_FOG_TAU."""
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        s = np.asarray(s, dtype=np.float64)
        sigma = np.maximum(np.asarray(sigma, dtype=np.float64), 0.0)
        L = np.maximum(s[:, 1:] - s[:, :-1], 0.0)
        f = self._fog_f(s)
        fa, fb = f[:, :-1], f[:, 1:]
        ok = ~np.any((fa > 0) & (fb <= 0) & (L > 0), axis=1)
        s_a, s_b = s[:, 0], s[:, -1]
        if self.fog is not None:
            # the fog's rate jumps or kinks where it starts (and the linear fog's where it ends)
            ends = (self.fog["start"], self.fog["end"]) if self.fog["type"] == "linear" \
                else (self.fog["start"],)
            for x in ends:
                ok &= ~((s_a < x) & (s_b > x))
        if self.has_layers:
            # the layers' attenuation has kinks (or steps) at their altitudes
            za = self._z_at(o[:, 2], d[:, 2], s_a)
            zb = self._z_at(o[:, 2], d[:, 2], s_b)
            lo, hi = np.minimum(za, zb), np.maximum(za, zb)
            ok &= (np.searchsorted(self.alt, lo, side="right")
                   == np.searchsorted(self.alt, hi, side="left"))
        with np.errstate(divide="ignore", invalid="ignore"):
            kf = np.where((L > 0) & (fa > 0) & (fb > 0), np.log(fa / np.where(fb > 0, fb, 1.0))
                          / np.where(L > 0, L, 1.0), 0.0)
        kf = np.maximum(kf, 0.0)
        # and where the fog's own optical depth over a step is not small (the linear fog's
        # rate 1/(end - s) grows without bound toward its end): the models below are good to
        # about (kf L)^2 / 8
        ok &= np.all(kf * L <= _STEP_FOG_TAU, axis=1)
        # the in-scatter per unit length and unit transmittance at the steps' ends, linear
        # across each step (the fog's rate -f'/f, the layers' attenuation x colour)
        eps = np.zeros(s.shape + (3,))
        if self.fog is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                rate = np.where(f > 0, self._fog_rate(s, f) / np.where(f > 0, f, 1.0), 0.0)
            eps += rate[..., None] * self.fog["color"]
        if self.has_layers:
            oz, dz = o[:, 2].copy(), d[:, 2].copy()
            z = self._z_at(oz[:, None], dz[:, None], s)
            j = self._layer_index(0.5 * (z[:, :-1] + z[:, 1:]))
            a_a, c_a = self._layer_ac(j, z[:, :-1])
            a_b, c_b = self._layer_ac(j, z[:, 1:])
            al = 0.5 * (a_a + a_b)          # the layer's mean attenuation (linear in z)
            aL = al * L
            Fc = fa * np.exp(-self._layer_tau(oz, dz, s[:, 0].copy()))[:, None] \
                * np.exp(-(np.cumsum(aL, axis=1) - aL))
            e_a = eps[:, :-1] + a_a[..., None] * c_a
            e_b = eps[:, 1:] + a_b[..., None] * c_b
        else:
            al = 0.0
            Fc = fa
            e_a, e_b = eps[:, :-1], eps[:, 1:]
        kappa = sigma + kf + al
        I1 = Fc * _expint(kappa, L)
        I2 = I1[..., None] * e_a + (Fc * L * _ramp(kappa * L))[..., None] * (e_b - e_a)
        return I1, I2, ok

    # ------------------------------------------------------------ quadrature
    def _interval_quadrature(self, o, d, s0, s1, sigma):
        n = len(s0)
        oz, dz = o[:, 2].copy(), d[:, 2].copy()
        s1e = np.minimum(s1, s0 + _FAR)
        fog = self.fog
        extra = None
        if fog is not None:
            extra = np.broadcast_to(np.array([fog["start"], fog["end"]]), (n, 2))
        p = self._pieces(oz, dz, s0, s1e, extra)
        pa, pb = p[:, :-1], p[:, 1:]
        if self.has_layers:
            _, a_a, a_b, c_a, c_b, dp = self._piece_layers(oz, dz, pa, pb)
            tau0 = self._layer_tau(oz, dz, s0)
            tau_start = tau0[:, None] + np.cumsum(dp, axis=1) - dp
        else:
            a_a = a_b = dp = np.zeros_like(pa)
            c_a = c_b = np.zeros(pa.shape + (3,))
            tau_start = np.zeros_like(pa)
        ef0 = self._fog_exponent(s0)
        e_start = sigma[:, None] * (pa - s0[:, None]) + self._fog_exponent(pa) - ef0[:, None] \
            + tau_start - tau_start[:, :1]
        keep = (pb > pa) & (e_start < _E_CLIP)
        r, k = np.nonzero(keep)
        pa, pb = pa[r, k], pb[r, k]
        a_a, a_b, c_a, c_b = a_a[r, k], a_b[r, k], c_a[r, k], c_b[r, k]
        tau_s, e_s = tau_start[r, k], e_start[r, k]
        sg = sigma[r]
        plen = pb - pa

        def a_lin(s):
            with np.errstate(invalid="ignore", divide="ignore"):
                t = np.where(plen > 0, (s - pa) / np.where(plen > 0, plen, 1.0), 0.0)
            return a_a + t * (a_b - a_a), t

        def exponent(s):  # optical depth from s0 at s inside the piece
            al, _ = a_lin(s)
            return e_s + sg * (s - pa) + self._fog_exponent(s) - self._fog_exponent(pa) \
                + 0.5 * (s - pa) * (a_a + al)

        e_end = exponent(pb)
        cut = e_end > _E_CLIP
        if np.any(cut):  # bisection for the point where the optical depth reaches _E_CLIP
            lo, hi = pa[cut].copy(), pb[cut].copy()
            sub = np.nonzero(cut)[0]
            save = (pa, pb, a_a, a_b, e_s, sg, plen)
            pa, pb, a_a, a_b, e_s, sg, plen = (x[sub] for x in save)
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                big = exponent(mid) > _E_CLIP
                hi = np.where(big, mid, hi)
                lo = np.where(big, lo, mid)
            pa, pb, a_a, a_b, e_s, sg, plen = save
            pb = pb.copy()
            pb[sub] = hi
            e_end = e_end.copy()
            e_end[sub] = _E_CLIP
        # Gauss-Legendre on each piece, of the order its exponent's variation asks for
        var = e_end - e_s
        i1p = np.zeros(len(pa))
        i2p = np.zeros((len(pa), 3))
        groups = ((8, var <= 4.0), (16, (var > 4.0) & (var <= 16.0)), (32, ~(var <= 16.0)))
        for order, sel in groups:
            q = np.nonzero(sel)[0]
            if len(q):
                i1p[q], i2p[q] = self._nodes(order, pa[q], pb[q], plen[q], a_a[q], a_b[q], c_a[q],
                                             c_b[q], tau_s[q], sg[q], s0[r[q]])
        i1 = np.bincount(r, weights=i1p, minlength=n)
        i2 = np.stack([np.bincount(r, weights=i2p[:, c], minlength=n) for c in range(3)], axis=1)
        if fog is not None and fog["type"] == "linear" and not fog["end"] > fog["start"]:
            a = fog["start"]
            hit = (s0 <= a) & (a < s1)
            if np.any(hit):
                idx = np.nonzero(hit)[0]
                tl = np.exp(-self._layer_tau(oz[idx], dz[idx], np.full(len(idx), a))) if self.has_layers else 1.0
                i2[idx] += (tl * np.exp(-sigma[idx] * (a - s0[idx])))[:, None] * fog["color"]
        return i1, i2

    def _nodes(self, order, pa, pb, plen, a_a, a_b, c_a, c_b, tau_s, sg, s0):
        """Gauss-Legendre of the given order over pieces [pa, pb] (of uncut length plen):
        (I1 (m,), I2 (m, 3)) of the pieces."""
        fog = self.fog
        x, w = _GL[order]
        half = 0.5 * (pb - pa)
        sn = (0.5 * (pa + pb))[:, None] + half[:, None] * x[None, :]        # (m, order)
        # layer quantities at the nodes (linear in s inside a piece; t uses the uncut piece length)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(plen[:, None] > 0, (sn - pa[:, None]) / np.where(plen > 0, plen, 1.0)[:, None], 0.0)
        an = a_a[:, None] + t * (a_b - a_a)[:, None]
        cn = c_a[:, None, :] + t[..., None] * (c_b - c_a)[:, None, :]
        tau_n = tau_s[:, None] + 0.5 * (sn - pa[:, None]) * (a_a[:, None] + an)
        ff = self._fog_f(sn)
        rate = self._fog_rate(sn, ff)
        att = np.exp(-tau_n - sg[:, None] * (sn - s0[:, None]))               # T_layers * cloud
        w1 = ff * att
        i1p = half * (w1 @ w)
        src = (w1 * an)[..., None] * cn
        if fog is not None:
            src = src + (rate * att)[..., None] * fog["color"]
        i2p = half[:, None] * np.einsum("mok,o->mk", src, w)
        return i1p, i2p
