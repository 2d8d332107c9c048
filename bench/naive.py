"""Naive baseline and brute-force integrator: uniform-step vectorised numpy ray marching.

Same scene, same lighting model as docs/lighting.md (single scattering):

    L = sum_k T_k * f(s_k) * J_k / sigma_k * (1 - exp(-sigma_k h))  +  sum_k T_k e^{-sigma_k h/2} dG_k
        + T(D) * (G(D) - G(s1)) + G(s0) + T(D) f(D) background
    J = sum_objects albedo * sigma_o * (ambient + sum_suns sum_k b^k p(cos; c^k g) E T_sun(X)^(a^k))
    (k = 0 only unless render.multiple_scattering is on: Wrenninge octaves, docs/lighting.md)

* camera rays: uniform steps of (about) ``step`` world units between the entry into and the exit
  from the volumes' bounding box (the only culling: a ray/box slab test), midpoint samples, each
  step composited exactly for its constant sigma;
* sun transmittance: **per sample** a march toward the sun with uniform steps of ``shadow_step``
  (default = ``step``) until the box is left, optical depth by the midpoint rule;
* no subdivision, no perturbation pruning (every perturbation is evaluated at every point), no
  early termination (rays run to the end of the box whatever their transmittance); the shadow march
  is skipped only at samples where sigma = 0 (their source is zero anyway);
* the density is the scene's own definition (``fclouds.objects``: F, soft edge, bounds, texture
  lookup), the phase function is written out here (Henyey-Greenstein, dual lobe);
* atmosphere (fog / layers): f(s) and the cumulative in-scatter G(s) of the empty atmosphere are
  taken from ``fclouds.atmosphere`` (analytic, tested to 1e-6) at the step ends.

Point lights, ambient occlusion, soft suns (angle > 0), surfaces and emission are not supported
(none of the benchmark scenes has them): ``render`` raises NotImplementedError.

    render(scene, step, shadow_step=None, crop=None) -> rgba (h, w, 4) float64 (premultiplied linear,
    alpha = 1 - T of the volumes), ``crop = (x0, y0, x1, y1)`` pixel box (default the whole image).
"""

import math
import time

import numpy as np

from fclouds.atmosphere import Atmosphere
from fclouds.camera import Camera
from fclouds.objects import compile_scene

POINTS_PER_CHUNK = 400_000


def hg(c, g):
    g = max(min(g, 0.999), -0.999)
    den = 1.0 + g * g - 2.0 * g * c
    return (1.0 - g * g) / (4.0 * math.pi * den * np.sqrt(den))


def _slab(o, d, lo, hi):
    """Entry/exit distances of rays (unit d) through the box [lo, hi]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (lo - o) * inv
        t1 = (hi - o) * inv
    t0 = np.where(np.isnan(t0), -np.inf, t0)
    t1 = np.where(np.isnan(t1), np.inf, t1)
    a = np.max(np.minimum(t0, t1), axis=1)
    b = np.min(np.maximum(t0, t1), axis=1)
    return a, b


class Naive:
    def __init__(self, scene, base_dir=None):
        self.scene = scene
        self.cs = compile_scene(scene, base_dir)
        if self.cs.surfaces:
            raise NotImplementedError("naive: surfaces")
        self.vols = self.cs.volumes
        for o in self.vols:
            if np.any(o.emission > 0):
                raise NotImplementedError("naive: emission")
        self.cam = Camera(scene["camera"])
        self.ambient = np.zeros(3)
        self.suns = []
        for li in scene.get("lights", []):
            if li["type"] == "ambient":
                if li.get("occlusion"):
                    raise NotImplementedError("naive: ambient occlusion")
                self.ambient += np.asarray(li["color"], float)
            elif li["type"] == "sun":
                if li.get("angle", 0.0) > 0:
                    raise NotImplementedError("naive: soft sun")
                d = np.asarray(li["direction"], float)
                self.suns.append((d / np.linalg.norm(d),
                                  float(li["irradiance"]) * np.asarray(li["color"], float)))
            else:
                raise NotImplementedError(f"naive: {li['type']} light")
        ms = (scene.get("render") or {}).get("multiple_scattering") or {}
        n_oct = max(int(ms.get("octaves", 1) or 1), 1)
        ka, kb, kc = (float(ms.get(k, 0.5)) for k in ("a", "b", "c"))
        # Wrenninge octaves (docs/lighting.md): T^(a^k), contribution b^k, eccentricity c^k
        self.octaves = [(ka ** k, kb ** k, kc ** k) for k in range(n_oct)]
        self.box = self.cs.world_box(("volume",))
        self.atm = Atmosphere(scene.get("atmosphere"))
        self.bg = np.asarray(scene.get("background", [0, 0, 0]), float)
        self.evaluations = 0
        # brute-force checks of dense media (bench/speed_vs_error.py): skip the shadow march of
        # samples behind an optical depth of 25 from the eye (their weight is < 1.4e-11) and stop
        # shadow marches past an optical depth of 25; the naive baseline keeps it off
        self.cutoff = False

    # density ----------------------------------------------------------------------------------
    def sigma_parts(self, pw):
        """Per volume: (sigma (n,), albedo (n,3)) at world points."""
        out = []
        for o in self.vols:
            p = o.to_object(pw)
            lo, hi = o.box
            m = np.all((p >= lo) & (p <= hi), axis=1)
            sig = np.zeros(len(pw))
            alb = np.broadcast_to(np.ones(3), (len(pw), 3))
            if np.any(m):
                pm = p[m]
                sig[m] = o.sigma(pm)
                self.evaluations += int(m.sum())
            if callable(o.albedo):
                t = np.ones(len(pw))
                if o.texture is not None and np.any(m):
                    t[m] = o.texture_value(p[m])
                alb = o.albedo(t)
            else:
                alb = np.broadcast_to(o.albedo, (len(pw), 3))
            out.append((sig, alb))
        return out

    def sigma_total(self, pw):
        s = np.zeros(len(pw))
        for o in self.vols:
            p = o.to_object(pw)
            lo, hi = o.box
            m = np.all((p >= lo) & (p <= hi), axis=1)
            if np.any(m):
                s[m] += o.sigma(p[m])
                self.evaluations += int(m.sum())
        return s

    def sun_tau(self, pw, sun_dir, h):
        """Optical depth from points toward the sun: uniform midpoint march to the box exit."""
        lo, hi = self.box
        towards = np.broadcast_to(-sun_dir, pw.shape)
        _, b = _slab(pw, towards, lo, hi)
        L = np.maximum(b, 0.0)
        n = np.maximum(np.ceil(L / h).astype(np.int64), 1)
        hh = L / n
        tau = np.zeros(len(pw))
        nmax = int(n.max()) if len(n) else 0
        if self.cutoff:
            # blocks of steps; points whose optical depth passed 25 stop
            live = np.arange(len(pw))
            for k0 in range(0, nmax, 64):
                live = live[(n[live] > k0) & (tau[live] < 25.0)]
                if len(live) == 0:
                    break
                k = np.arange(k0, min(k0 + 64, nmax)) + 0.5
                for a in range(0, len(live), max(1, POINTS_PER_CHUNK // 64)):
                    ids = live[a:a + POINTS_PER_CHUNK // 64]
                    r, c = np.nonzero(k[None, :] < n[ids, None])
                    q = pw[ids[r]] - ((k[c] * hh[ids[r]])[:, None]) * sun_dir[None, :]
                    np.add.at(tau, ids[r], self.sigma_total(q) * hh[ids[r]])
            return tau
        per = max(1, POINTS_PER_CHUNK // max(nmax, 1))
        k = np.arange(nmax) + 0.5
        for a in range(0, len(pw), per):
            sl = slice(a, a + per)
            valid = k[None, :] < n[sl, None]
            r, c = np.nonzero(valid)
            q = pw[sl][r] - ((k[c] * hh[sl][r])[:, None]) * sun_dir[None, :]
            s = self.sigma_total(q)
            np.add.at(tau, a + r, s * hh[sl][r])
        return tau

    # render -----------------------------------------------------------------------------------
    def render(self, step, shadow_step=None, crop=None, rays_per_batch=None):
        cam = self.cam
        W, H = cam.width, cam.height
        x0, y0, x1, y1 = crop if crop is not None else (0, 0, W, H)
        py, px = np.mgrid[y0:y1, x0:x1]
        px, py = px.ravel(), py.ravel()
        o_all, d_all = cam.rays(px + 0.5, py + 0.5)
        dlen = np.linalg.norm(d_all, axis=1)
        u_all = d_all / dlen[:, None]
        s_near, s_far = cam.near * dlen, cam.far * dlen
        n = len(px)
        rgb = np.zeros((n, 3))
        T = np.ones(n)
        hs = shadow_step or step
        if self.box is not None:
            a, b = _slab(o_all, u_all, *self.box)
            a = np.maximum(a, s_near)
            b = np.minimum(b, s_far)
        else:
            a = b = np.zeros(n)
        hit = b > a
        atm = self.atm if self.atm.active else None
        # atmosphere: cumulative in-scatter G(s) and transmittance f(s) of the empty atmosphere
        if atm is not None:
            zero = np.zeros(n)
            G_far = atm.inscatter(o_all, u_all, zero, s_far)
            f_far = atm.transmittance(o_all, u_all, s_far)
        else:
            G_far, f_far = np.zeros((n, 3)), np.ones(n)
        rows = np.nonzero(hit)[0]
        if len(rows):
            L = b[rows] - a[rows]
            nst = np.maximum(np.ceil(L / step).astype(np.int64), 1)
            per = rays_per_batch or max(1, POINTS_PER_CHUNK // 4 // int(max(np.median(nst), 1)))
            for i in range(0, len(rows), per):
                self._march(rows[i:i + per], a, b, nst[i:i + per], o_all, u_all, hs, rgb, T, atm,
                            G_far)
        # beyond the box: the rest of the atmosphere, then the background
        if atm is not None:
            nohit = np.nonzero(~hit)[0]
            rgb[nohit] += G_far[nohit]
        rgb += (T * f_far)[:, None] * self.bg
        out = np.concatenate([rgb, (1.0 - T)[:, None]], axis=1)
        return out.reshape(y1 - y0, x1 - x0, 4)

    def _march(self, rr, a, b, nst, o_all, u_all, hs, rgb, T, atm, G_far):
        m = len(rr)
        kmax = int(nst.max())
        h = (b[rr] - a[rr]) / nst
        k = np.arange(kmax)
        valid = k[None, :] < nst[:, None]
        s_lo = a[rr, None] + k[None, :] * h[:, None]
        s_mid = s_lo + 0.5 * h[:, None]
        r, c = np.nonzero(valid)
        o, u = o_all[rr], u_all[rr]
        pw = o[r] + s_mid[r, c, None] * u[r]
        parts = self.sigma_parts(pw)
        sig = sum(p[0] for p in parts)
        J = np.zeros((len(r), 3))
        lit = sig > 0
        if self.cutoff:
            sgm = np.zeros((m, kmax))
            sgm[r, c] = sig * h[r]
            before = (np.cumsum(sgm, axis=1) - sgm)[r, c]
            lit &= before < 25.0
        li = np.nonzero(lit)[0]
        S_sun = []
        for sd, E in self.suns:
            tau = np.zeros(len(r))
            if len(li):
                tau[li] = self.sun_tau(pw[li], sd, hs)
            cos = -(u[r] @ sd)
            S_sun.append((cos, tau, E))
        for oi, (so, alb) in enumerate(parts):
            g, g2, bl = self.vols[oi].phase
            S = np.broadcast_to(self.ambient, (len(r), 3)).copy()
            for cos, tau, E in S_sun:
                acc = np.zeros(len(r))
                for oa, ob, oc in self.octaves:
                    p = (1.0 - bl) * hg(cos, oc * g) + (bl * hg(cos, oc * g2) if bl else 0.0)
                    acc += ob * p * np.exp(-oa * tau)
                S += acc[:, None] * E
            J += alb * (so[:, None] * S)
        sg = np.zeros((m, kmax))
        sg[r, c] = sig
        tau_step = sg * h[:, None]
        Tb = np.exp(-np.concatenate([np.zeros((m, 1)), np.cumsum(tau_step, axis=1)], axis=1))
        T_before = Tb[:, :-1]
        # exact for constant sigma over the step: (1 - e^{-sigma h}) / sigma, -> h as sigma -> 0
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(tau_step > 1e-12, -np.expm1(-tau_step) / np.where(sg > 0, sg, 1.0),
                         h[:, None])
        Jg = np.zeros((m, kmax, 3))
        Jg[r, c] = J
        wt = T_before * w
        if atm is not None:
            f_mid = np.ones((m, kmax))
            f_mid[r, c] = atm.transmittance(o[r], u[r], s_mid[r, c])
            wt = wt * f_mid
            # in-scatter of the atmosphere over each step, attenuated by the cloud to its middle
            s_edges = np.concatenate([s_lo, (s_lo[:, -1] + h)[:, None]], axis=1)
            s_edges = np.minimum(s_edges, b[rr, None])
            rr_e = np.repeat(np.arange(m), kmax + 1)
            zero = np.zeros(len(rr_e))
            G = atm.inscatter(o[rr_e], u[rr_e], zero, s_edges.ravel()).reshape(m, kmax + 1, 3)
            dG = np.diff(G, axis=1) * valid[..., None]
            rgb[rr] += np.sum((T_before * np.exp(-0.5 * tau_step))[..., None] * dG, axis=1)
            rgb[rr] += G[:, 0]                                        # before the box
            rgb[rr] += Tb[:, -1, None] * (G_far[rr] - G[np.arange(m), nst])   # behind it
        rgb[rr] += np.sum(wt[..., None] * Jg, axis=1)
        T[rr] = Tb[:, -1]


def render(scene, step, shadow_step=None, crop=None, base_dir=None):
    return Naive(scene, base_dir).render(step, shadow_step, crop)


if __name__ == "__main__":
    import argparse
    import sys
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
    import scenes
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", choices=sorted(scenes.SCENES))
    ap.add_argument("--step", type=float, default=0.05)
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=90)
    args = ap.parse_args()
    sc_ = scenes.SCENES[args.scene](args.width, args.height)
    t = time.perf_counter()
    nv = Naive(sc_, scenes.BASE_DIR)
    img = nv.render(args.step)
    print(f"{args.scene} {args.width}x{args.height} step {args.step}: {time.perf_counter() - t:.2f} s, "
          f"{nv.evaluations} density evaluations, mean rgb {img[..., :3].mean():.5f}")
