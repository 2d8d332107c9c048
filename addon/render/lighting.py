"""Lights, phase functions and light transmittance (issue 3).

Conventions (see ``docs/lighting.md`` for the derivations and the Cycles mapping):

* Directions are unit vectors.  A sun's ``direction`` is the direction its light TRAVELS (Blender's
  sun shines along its local -Z).  Camera rays ``ray_dirs`` travel from the eye into the scene.
* Phase functions take ``cos_theta = dot(light travel direction, -ray_dir)`` -- the cosine between
  the direction the light travels before scattering and the direction it travels after it (toward
  the eye).  ``g > 0`` scatters forward: looking toward the sun through a cloud is brighter.  They
  are normalized over the sphere: ``Int p dOmega = 1`` (same as Cycles' Henyey-Greenstein).
* Units match Cycles: a sun of ``irradiance`` E (= Blender Sun Strength) gives irradiance E [W/m^2]
  on a surface facing it; a point light of ``power`` P (= Blender Power) has radiant intensity
  P / (4 pi) [W/sr], i.e. irradiance P / (4 pi d^2) at distance d; an ambient light of ``color`` C is
  a uniform environment of radiance C (= a Blender World background of colour C, strength 1).
* The volume source is ``j = emission + albedo * sigma * S`` with ``S = inscatter(...)``:
  ``S = sum_lights p(theta) E_light T_light(X) + ambient (x occlusion)``.

Light transmittance comes from grids built once per render (``LightRig.__init__``):

* sun: a grid aligned with the sun (axes u, v across, w along the light), optical depth accumulated
  along w with the trapezoid rule, looked up trilinearly; soft suns (``angle`` > 0) average 7 such
  grids over the sun's disk (a degree-3 exact disk rule) when the blur is larger than a cell;
* point: a perspective ("frustum") grid with rays from the light as one grid axis (one frustum when
  the light is well outside the volumes' box, else a cube map of six), accumulated along the rays;
* ambient occlusion: the same as a sun shining straight down (-Z): transmittance toward the zenith.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import RenderCancelled
from .indexing import ranges
from .quadrics import box_corners, box_span, frame, transform

__all__ = ["hg", "phase", "LightRig", "ramp_color", "grid_spacing", "MAX_G"]

MAX_G = 0.999               # |g| is clamped to this (|g| = 1 is a Dirac)
_GROUP = 1 << 16            # density evaluations per call while building grids (cache-sized)
#: the largest optical depth the grids hold (exp(-1e4) = 0: no light), also where opaque objects
#: block a column or a shadow ray
TAU_CAP = 1e4
# entry tables (dense media, see _Grid._fine_lookup): a column whose optical depth rises by more
# than fine_dtau across one cell (entry_threshold(tolerance)) gets a table from where it enters
_FINE_M = 24                # intervals of a table
_FINE_SAT = 16.0            # a table may end once this optical depth is reached (T ~ 1e-7)
_FINE_CELLS = 4.0           # a table spans at most this many cells
_FINE_SCAN = 12             # scan points over the 3 cells searched for the entry
_FINE_BISECT = 20           # bisection steps on the entry (3 cells / 12 / 2^20)
_FINE_ENTRY_TAU = 1e-4      # optical depth an entry's bisected bracket may hide at most
_FINE_SPREAD = 6.0          # entries of the 4 columns further apart than this (cells): not one surface
#: fields of an entry-table cell's record (rows of _Grid.fine["recT"], float32: field by field,
#: one column a cell): the bounds of its
#: interpolated entry and deepest table end (lo, hi), its corners' deepest table step (dkmax),
#: per corner whether it has a table (mask), its optical depth at the entry (pre), the
#: correction beyond the tables (offset), its table row (tab, int32 bits), and its entry,
#: the entry's second differences and its table step (packed: 4 fields x 4 corners)
_REC = {"lo": 0, "hi": 1, "dkmax": 2, "mask": slice(4, 8), "pre": slice(8, 12),
        "offset": slice(12, 16), "tab": slice(16, 20), "packed": slice(20, 36)}
_REC_WIDTH = 36
_DISK7 = None


def _corner_sum(w, v):
    """sum over the four corners (first axis) of w * v, (4, n) arrays: (w0 v0 + w1 v1) + (w2 v2
    + w3 v3)."""
    return (w[0] * v[0] + w[1] * v[1]) + (w[2] * v[2] + w[3] * v[3])


def hg(cos_theta, g):
    """Henyey-Greenstein phase function, normalized: Int_sphere hg dOmega = 1, mean cosine = g.

    cos_theta = dot(light travel direction before scattering, direction after scattering)."""
    g = np.clip(np.asarray(g, dtype=np.float64), -MAX_G, MAX_G)
    c = np.asarray(cos_theta, dtype=np.float64)
    denom = 1.0 + g * g - 2.0 * g * c
    return (1.0 - g * g) / (4.0 * math.pi * denom * np.sqrt(denom))


def phase(cos_theta, g, g2=0.0, blend=0.0):
    """Dual-lobe Henyey-Greenstein: (1 - blend) HG(g) + blend HG(g2)."""
    blend = np.asarray(blend, dtype=np.float64)
    p = hg(cos_theta, g)
    if np.any(blend != 0):
        p = (1.0 - blend) * p + blend * hg(cos_theta, g2)
    return p


def ramp_color(spec, t=None):
    """A colour or a ``{"ramp": [[t, rgb], ...]}`` evaluated at texture values t -> (n,3) or (3,).

    Between stops the colour is linear in t, outside it is the nearest stop's colour."""
    if isinstance(spec, dict) and "ramp" in spec:
        stops = spec["ramp"]
        ts = np.array([float(s[0]) for s in stops])
        cs = np.array([s[1] for s in stops], dtype=np.float64).reshape(-1, 3)
        t = np.zeros(1) if t is None else np.asarray(t, dtype=np.float64)
        return np.stack([np.interp(t, ts, cs[:, k]) for k in range(3)], axis=-1)
    c = np.asarray(spec, dtype=np.float64)
    if t is None:
        return c
    return np.broadcast_to(c, np.shape(t) + (3,)).copy()


def _disk_rule(half_angle):
    """7 directions offsets (radius, angle) and weights, exact for cubic polynomials over a disk."""
    r = math.sqrt(2.0 / 3.0) * half_angle
    pts = [(0.0, 0.0, 0.25)] + [(r, k * math.pi / 3.0, 0.125) for k in range(6)]
    return pts


def entry_threshold(tol):
    """The rise of optical depth across one light-grid cell above which a column gets an entry
    table, from the light tolerance (the renderer passes 10 x render.tolerance): trilinear
    interpolation errs by up to half of it next to a boundary the light enters through.  0.5 at
    light tolerance 0.1, scaling with its square root, within [0.1, 2]."""
    return float(np.clip(0.5 * math.sqrt(max(tol, 0.0) / 0.1), 0.1, 2.0))


def grid_spacing(bounds, quality):
    """(across, along) light-grid spacing in world units from the quality settings.

    across = 0.02 * L * sqrt(tol / 0.01) with L the half of the smallest box extent (the measured
    prototype figure: 0.02 object units kept a 2 x 1.5 x 1 cumulus under 1 % error), never finer
    than half the pixel footprint, then coarsened until the grid has at most ``light_grid_nodes``
    nodes; along = 1.5 x across (each cell is integrated with 2 sub-steps along the light).
    ``shadow_feature`` (world units, optional): the finest feature of a medium that is optically
    thick at its own scale (a dense medium's texture cells); the spacing resolves it."""
    q = quality or {}
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    ext = np.maximum(hi - lo, 1e-9)
    tol = float(q.get("light_tolerance", q.get("tolerance", 0.01)))
    tol = min(max(tol, 1e-3), 0.25)
    h = 0.02 * (0.5 * float(ext.min())) * math.sqrt(tol / 0.01)
    feat = q.get("shadow_feature")
    if feat:
        # a medium optically thick at the scale of its texture casts shadows that sharp: the
        # grid resolves them (0.85 of the feature at light tolerance 0.1; measured on the
        # benchmark's storm cloud, docs/lighting.md)
        h = min(h, 0.85 * float(feat) * math.sqrt(tol / 0.1))
    fp = q.get("pixel_footprint")
    if fp:
        h = max(h, 0.5 * float(fp))
    max_nodes = float(q.get("light_grid_nodes", 6e6))
    diag = float(np.linalg.norm(ext))
    # nodes of a sun-aligned box of the diagonal's size at worst: (diag/h)^2 * diag/(1.25 h)
    vol_nodes = lambda hh: (ext.prod() + 3 * hh * diag * diag) / (1.5 * hh ** 3)  # noqa: E731
    while vol_nodes(h) > max_nodes:
        h *= 1.1
    return h, 1.5 * h


class _Grid:
    """Optical depth on a grid whose third axis follows the light; clamped trilinear lookup."""

    tau = None

    _quads = None

    def _quad_table(self):
        """For every node (i, j, k) the four values tau[i, j|j+1, k|k+1] side by side (float32),
        so a trilinear lookup is two gathers of four values instead of eight single ones.
        Built when the grid is (``_accumulate``), in place: render threads only read it."""
        if self._quads is None:
            t = np.asarray(self.tau, dtype=np.float32)
            q = np.empty(t.shape + (4,), dtype=np.float32)
            # slab by slab of the first axis (each slab's writes stay in cache: the storm
            # cloud's 5.6 M nodes 37 -> 21 ms once its memory is mapped)
            for i in range(t.shape[0]):
                ti, qi = t[i], q[i]
                qi[..., 0] = ti
                qi[:, :-1, 1] = ti[:, 1:]
                qi[:, -1, 1] = ti[:, -1]
                qi[:-1, :, 2] = ti[1:, :]
                qi[-1, :, 2] = ti[-1, :]
                qi[:-1, :, 3] = qi[1:, :, 1]
                qi[-1, :, 3] = qi[-1, :, 1]
            self._quads = q.reshape(-1, 4)
        return self._quads

    fine = None

    @property
    def all_grids(self):
        """The grids a lookup of this one reads: itself (_GridGroup: its members)."""
        return [self]

    @property
    def nodes(self):
        return int(np.prod(self.shape))
    #: (cells) lookups whose four columns' entry tables enter further apart than this along the
    #: light are flagged untrusted (spread 1: the exact shadow rays take them); None: never.
    #: LightRig sets it for media with a hard edge (quality "entry_exact_cells")
    entry_exact_cells = None

    def _lookup(self, fi, fj, fk, spread=False):
        """Optical depth at grid coordinates (float32); with spread, also how far apart the
        transmittances of the lookup's four columns are at its depth (max - min of exp(-tau)
        over them: large where the light's silhouette crosses the cell, a terminator or a
        shadow's edge, which no interpolation between the columns resolves)."""
        nu, nv, nw = self.tau.shape
        q = self._quad_table()
        fi = np.clip(np.asarray(fi, dtype=np.float32), 0.0, nu - 1.0001)
        fj = np.clip(np.asarray(fj, dtype=np.float32), 0.0, nv - 1.0001)
        fk = np.clip(np.asarray(fk, dtype=np.float32), 0.0, nw - 1.0001)
        i0 = fi.astype(np.int32)
        j0 = fj.astype(np.int32)
        k0 = fk.astype(np.int32)
        tx, ty, tz = fi - i0, fj - j0, fk - k0
        idx = np.int64 if nu * nv * nw >= 2 ** 31 else np.int32
        base = (i0.astype(idx) * nv + j0) * nw + k0
        out = None
        tmin = tmax = None
        for di, wx in ((0, 1 - tx), (1, tx)):
            c = np.take(q, base + di * nv * nw, axis=0)
            lo = c[:, 0] + tz * (c[:, 1] - c[:, 0])
            hi = c[:, 2] + tz * (c[:, 3] - c[:, 2])
            v = wx * (lo + ty * (hi - lo))
            out = v if out is None else out + v
            if spread:
                a, b = np.minimum(lo, hi), np.maximum(lo, hi)
                tmin = a if tmin is None else np.minimum(tmin, a)
                tmax = b if tmax is None else np.maximum(tmax, b)
        spr = np.exp(-tmin) - np.exp(-tmax) if spread else None
        if self.fine is not None:
            self._fine_lookup(i0, j0, tx, ty, fk, out, spr)
        return (out, spr) if spread else out

    # entry tables ----------------------------------------------------------------------------
    def _coarse(self, col, x):
        """tau of columns col (flat index) at fractional node positions x, linear, clamped (float32)."""
        nw = self.shape[2]
        tf = self.tau.reshape(-1, nw)
        x = np.clip(x, 0.0, nw - 1.0001)
        k = x.astype(np.int64)
        f = x - k
        a = tf[col, k]
        return a + f * (tf[col, k + 1] - a)

    def _fine_lookup(self, i0, j0, tx, ty, fk, out, spread=None):
        """Replace the trilinear value where a lookup's four columns hold entry tables.

        Trilinear interpolation of tau across a boundary the light enters a dense medium through
        is wrong by up to half a cell's optical depth (tau rises by sigma h within one cell).  A
        column's table gives tau at depths d below its own entry point e_c; at a point the entry
        is interpolated between the four columns (e = sum w_c e_c: the entry surface, bilinear
        plus second differences between columns) and each column is read at the same depth
        below its own entry, tau = sum_c w_c tau_c(e_c + (fk - e)).  Exact for a plane boundary
        into a homogeneous medium.  Only cells whose four columns have tables or no medium at
        all (tau = 0 at any depth), with entries close enough to be one surface (decided when
        the tables are built), are handled; elsewhere the trilinear value stays."""
        F = self.fine
        nu, nv, nw = self.shape
        cell = i0.astype(np.int64) * nv + j0
        row = F["qrow"][cell]
        S = np.nonzero(row >= 0)[0]
        if len(S) == 0:
            return
        f32 = np.float32
        one = f32(1.0)
        M = _FINE_M
        tab = F["table"]
        # the lookups' cells' records, one gather (_REC), as (field, lookup): corners along the
        # first axis and lookups along the second, so that every operation below runs its inner
        # loop over the lookups (on (n, 4) arrays numpy looped over the four corners of each:
        # the dense target's fine lookups 23 -> 14 ms a render)
        rec = np.take(F["recT"], row[S], axis=1)
        txs, tys = tx[S], ty[S]
        # bilinear weights of the corners that have tables
        mask = rec[_REC["mask"]]
        ux, uy = one - txs, one - tys
        w = np.empty_like(mask)
        np.multiply(mask[0], ux * uy, out=w[0])
        np.multiply(mask[1], ux * tys, out=w[1])
        np.multiply(mask[2], txs * uy, out=w[2])
        np.multiply(mask[3], txs * tys, out=w[3])
        # Every lookup takes one of three values (computed for all: subsets of these rows cost
        # more than the arithmetic they would save).  Before the entry the columns hold at most
        # what they hold at it (the trilinear value mixes in the node behind the boundary);
        # beyond every table, the trilinear value with the tables' correction of the coarse
        # quadrature across the entry cell; between, the tables.  The cell's bounds on the
        # interpolated entry and on the deepest table end decide first, the interpolated
        # entry where they do not
        fks = fk[S]
        before = fks < rec[_REC["lo"]]
        beyond = fks > rec[_REC["hi"]]
        undecided = ~(before | beyond)
        # (4 fields, 4 corners, n): e, eii, ejj, dk
        P = rec[_REC["packed"]].reshape(4, 4, -1)
        e = P[0]
        m = mask > 0
        if spread is not None and self.entry_exact_cells is not None:
            # the entry surface interpolated between columns whose entries lie far apart (a
            # surface the light grazes) can be wrong by more than a cell near it: such lookups
            # are flagged as untrusted (spread 1), for the exact shadow rays
            e_hi = np.where(m, e, -np.inf).max(axis=0)
            e_lo = np.where(m, e, np.inf).min(axis=0)
            far = ((e_hi - e_lo) > self.entry_exact_cells) & undecided
            if np.any(far):
                spread[S[far]] = 1.0
        wsum = np.maximum((w[0] + w[1]) + (w[2] + w[3]), f32(1e-30))
        cx = f32(0.5) * txs * (one - txs)
        cy = f32(0.5) * tys * (one - tys)
        curv = (cx * _corner_sum(w, P[1]) + cy * _corner_sum(w, P[2])) / wsum
        ebar = _corner_sum(w, e) / wsum - curv
        d = fks - ebar
        dk = P[3]
        before |= undecided & (d < 0)
        beyond |= undecided & (d > M * rec[_REC["dkmax"]])
        use = ~(before | beyond)
        j = np.ascontiguousarray(rec[_REC["tab"]]).view(np.int32)   # (4, n) table rows
        x = d / dk
        xm = np.clip(x, f32(0.0), f32(M - 1e-3))
        k = xm.astype(np.int32)
        base = j * (M + 1) + k
        t0 = np.take(tab, base)
        slope = np.take(tab, base + 1) - t0
        tau = t0 + (xm - k) * slope
        # a corner whose table ends before this depth: the coarse column at the same depth below
        # its entry, shifted to meet the table's end
        c, r = np.nonzero(m & (x > M) & use)
        if len(r):
            col = cell[S[r]] + np.array([0, 1, nv, nv + 1])[c]
            tau[c, r] = self._coarse(col, (e[c, r] + d[r]).astype(np.float64)) + \
                F["offset"][j[c, r]]
        o_s = out[S]
        val = np.minimum(_corner_sum(w, tau), TAU_CAP)
        if before.any():
            val = np.where(before, np.minimum(o_s, _corner_sum(w, rec[_REC["pre"]])), val)
        if beyond.any():
            val = np.where(beyond, o_s + _corner_sum(w, rec[_REC["offset"]]), val)
        out[S] = val
        if spread is not None:
            # the columns read at the same depth below their own entries (a corner without
            # medium: optical depth 0), their transmittances' spread from the least and the
            # greatest optical depth (exp is monotone: two exponentials a lookup, not four);
            # those flagged untrusted above stay so, and lookups before the entry or beyond the
            # tables keep the trilinear columns' spread
            c0, c1, c2, c3 = np.where(m, tau, f32(0.0))
            lo = np.minimum(np.minimum(c0, c1), np.minimum(c2, c3))
            hi = np.maximum(np.maximum(c0, c1), np.maximum(c2, c3))
            # and at least what the entry's curvature between the columns moves the optical
            # depth by (the entry surface's second differences, ebar's correction, times the
            # tables' slope there): where the surface bends within a cell (a cloud of many small
            # bulges) the interpolated entry is that far off the true one, though the columns
            # read below their own entries agree.  The cloud of 1000 bulges' lit layer read
            # tau 0.002-0.005 too deep there with a spread of 0, so no tolerance sent those
            # lookups along their shadow rays: its 1e-5 reference was 2.4e-4 off the one made
            # with this (a crop of it 4.4e-4 off brute force, 3e-5 now); 1-2 % more exact rays
            # on the dense target and the storm
            dtau = np.abs(_corner_sum(w, slope * (curv / dk)))
            spr_t = np.maximum(np.exp(-lo) - np.exp(-hi), np.exp(-val) * -np.expm1(-dtau))
            sp = spread[S]
            spread[S] = np.where(use & (sp < 1.0), spr_t, sp)

    def _build_fine(self, dens, col_o, col_d, t0, ht, cancel, fine_dtau, threads=1, share=None,
                    lines=None):
        """Entry tables for the columns where tau rises steeply (see _fine_lookup): the entry is
        the first point with density > 0 in the three cells up to the first steep cell's end (a
        scan, then bisection), the table tau at _FINE_M + 1 depths from there (midpoint rule)
        over at most _FINE_CELLS cells, ending early where tau saturates.
        share (k, n, exchange): worker k of n makes its n-th of the tables (_accumulate).
        lines (along, t_lo, t_hi, opaque_max) (optional): the density's sampler along lines
        (_line_sigma) with every column's range holding its medium; dens samples points
        without."""
        nu, nv, nw = self.shape
        tf = self.tau.reshape(-1, nw)
        dt = np.diff(tf, axis=1)
        self.fine_evaluated = 0
        if fine_dtau is None:
            return
        steep = dt > fine_dtau
        # steep where the light enters: the first steep cell is the first (or second) cell with
        # any medium.  A steep rise deeper inside (a texture's peak) lies in continuous medium,
        # where trilinear interpolation is second order
        first = np.argmax(dt > 0, axis=1)
        steep_col = steep.any(axis=1) & (np.argmax(steep, axis=1) <= first + 1)
        if not steep_col.any():
            return
        # the steep columns and their neighbours that hold any medium: a lookup next to a steep
        # column reads all four of its columns from tables (or from columns with nothing in them)
        nonempty = tf[:, -1] > 0
        sc2 = steep_col.reshape(nu, nv)
        dil = sc2.copy()
        dil[1:] |= sc2[:-1]
        dil[:-1] |= sc2[1:]
        dil2 = dil.copy()
        dil2[:, 1:] |= dil[:, :-1]
        dil2[:, :-1] |= dil[:, 1:]
        fc = np.nonzero(dil2.reshape(-1) & nonempty)[0]
        # first steep cell (nodes ks, ks + 1), or the first with any medium in the neighbours
        ks = np.where(steep_col[fc], np.argmax(steep[fc], axis=1), np.argmax(dt[fc] > 0, axis=1))
        klo = np.maximum(ks - 2, 0)
        # the columns in one group per thread, of at least 4096 columns (in several threads
        # only the calling thread polls cancel, between groups)
        parts = max(1, min(threads, len(fc) // 4096))

        def stop():
            return parts <= 1 and cancel is not None and cancel()

        def tables(g0, g1):
            """Entries and tables of the columns fc[g0:g1] (those with a genuine entry)."""
            fcp, ksp, klop = fc[g0:g1], ks[g0:g1], klo[g0:g1]
            co, cd = col_o[fcp], col_d[fcp]
            s_lo = t0 + klop * ht
            s_hi = t0 + (ksp + 1) * ht
            cnt = 0
            sampler = opaque_max = None
            if lines is not None:
                along, t_lo, t_hi, opaque_max = lines
                sampler = along(co, cd, t_lo[fcp], t_hi[fcp])
            nrm = np.linalg.norm(cd, axis=1)         # world length per unit t of each column

            def sig_rows(t, rows=None):
                """sig at t (columns, k) of the group's columns rows (all of them by default):
                each column's k points, in calls of about _GROUP points (whole columns)."""
                nonlocal cnt
                rows = np.arange(len(co)) if rows is None else rows
                nc, k = t.shape
                out = np.empty((nc, k))
                step = max(1, _GROUP // k)
                for c0 in range(0, nc, step):
                    if stop():
                        raise RenderCancelled()
                    c1 = min(nc, c0 + step)
                    rr = rows[c0:c1]
                    if sampler is None or opaque_max is not None:
                        pts = (co[rr][:, None, :]
                               + t[c0:c1, :, None] * cd[rr][:, None, :]).reshape(-1, 3)
                    if sampler is None:
                        out[c0:c1] = dens(pts).reshape(c1 - c0, k)
                        continue
                    sig = sampler(rr, t[c0:c1])
                    if opaque_max is not None:
                        sig = opaque_max(sig.reshape(-1), pts).reshape(c1 - c0, k)
                    out[c0:c1] = sig
                cnt += t.size
                return out

            grid = s_lo[:, None] + (s_hi - s_lo)[:, None] * (np.arange(_FINE_SCAN + 1) / _FINE_SCAN)
            sg = sig_rows(grid)
            pos = sg > 0
            found = pos.any(axis=1)
            m1 = np.argmax(pos, axis=1)
            b = grid[np.arange(len(fcp)), m1]
            a = grid[np.arange(len(fcp)), np.maximum(m1 - 1, 0)]
            # the bracket's inside end's extinction times its length bounds the optical depth
            # an entry anywhere in it may miss (a soft edge's extinction rises from 0 at the
            # entry: quadratic convergence, a hard edge's linear); a column is refined until
            # that is below _FINE_ENTRY_TAU
            sb = sg[np.arange(len(fcp)), m1] * nrm
            need = np.nonzero(found & (m1 > 0))[0]
            for _ in range(_FINE_BISECT):
                need = need[sb[need] * (b[need] - a[need]) > _FINE_ENTRY_TAU]
                if len(need) == 0:
                    break
                if stop():
                    raise RenderCancelled()
                mid = 0.5 * (a[need] + b[need])
                sm = sig_rows(mid[:, None], need)[:, 0]
                inside = sm > 0
                b[need] = np.where(inside, mid, b[need])
                sb[need] = np.where(inside, sm * nrm[need], sb[need])
                a[need] = np.where(inside, a[need], mid)
            # a genuine entry: no medium at the start of the window (else the steep rise lies
            # inside the medium and the shift model does not apply: such columns keep trilinear
            # lookups)
            keep = np.nonzero(found & (m1 > 0))[0]
            fcp, klop, e = fcp[keep], klop[keep], b[keep]
            tau_pre = tf[fcp, klop].astype(np.float64)
            # window: to the node after tau saturates, at most _FINE_CELLS cells
            sat = tf[fcp] >= (tau_pre + _FINE_SAT)[:, None]
            ksat = np.where(sat.any(axis=1), np.argmax(sat, axis=1), nw - 1)
            D = np.clip(t0 + (ksat + 1) * ht - e, 0.25 * ht, _FINE_CELLS * ht)
            dl = D / _FINE_M
            ds = dl * nrm[keep]
            # tau summed interval after interval from tau_pre (midpoint rule: exact for an
            # extinction linear across an interval, a soft edge's ramp or a hard edge's
            # constant from the entry on; two samples an interval moved the side-lit spheres'
            # and the dense target's errors by under 1 % of themselves for twice the samples)
            table = np.empty((len(fcp), _FINE_M + 1))
            table[:, 0] = tau_pre
            table[:, 1:] = sig_rows(e[:, None] + (np.arange(_FINE_M) + 0.5)[None, :] * dl[:, None],
                                    keep) * ds[:, None]
            np.cumsum(table, axis=1, out=table)
            np.minimum(table, TAU_CAP, out=table)
            return fcp, e, table, dl, cnt

        if share is None:
            cuts = np.linspace(0, len(fc), parts + 1).astype(np.int64)
            res = _run_pieces(tables, list(zip(cuts[:-1], cuts[1:])), parts, cancel)
        else:
            # a worker's n-th of the tables, traded with the others' (as the columns' rows)
            k, n, exchange = share
            cuts = np.linspace(0, len(fc), n + 1).astype(np.int64)
            res = exchange(tables(cuts[k], cuts[k + 1]))
        fc = np.concatenate([r[0] for r in res])
        e = np.concatenate([r[1] for r in res])
        table = np.concatenate([r[2] for r in res])
        dl = np.concatenate([r[3] for r in res])
        cnt = sum(r[4] for r in res)
        if len(fc) == 0:
            # no steep column has a genuine entry (every one starts inside the medium: a point
            # light inside a dense cloud): no tables, trilinear lookups everywhere
            self.fine_evaluated = cnt
            return
        ek = (e - t0) / ht
        dk = dl / ht
        index = np.full(nu * nv, -1, dtype=np.int64)
        index[fc] = np.arange(len(fc))
        offset = table[:, -1] - self._coarse(fc, ek + _FINE_M * dk)
        # second differences of the entry across columns (0 where a neighbour has no table or
        # the three entries are not one surface)
        E = np.full(nu * nv, np.nan)
        E[fc] = ek
        E = E.reshape(nu, nv)
        second = []
        for ax in (0, 1):
            d2 = np.full((nu, nv), np.nan)
            if ax == 0:
                d2[1:-1] = E[:-2] - 2 * E[1:-1] + E[2:]
                spread = np.abs(E[:-2] - E[2:])
                d2[1:-1][~(spread <= _FINE_SPREAD)] = np.nan
            else:
                d2[:, 1:-1] = E[:, :-2] - 2 * E[:, 1:-1] + E[:, 2:]
                spread = np.abs(E[:, :-2] - E[:, 2:])
                d2[:, 1:-1][~(spread <= _FINE_SPREAD)] = np.nan
            d2 = d2.reshape(-1)[fc]
            second.append(np.where(np.isfinite(d2), d2, 0.0))
        # quad[i * nv + j]: one of the columns (i|i+1, j|j+1) is steep
        has = sc2
        quad = has.copy()
        quad[:-1] |= has[1:]
        quad[:, :-1] |= quad[:, 1:].copy()
        quad[-1, :] = False
        quad[:, -1] = False
        # per such cell: the tables of its four corners (i|i+1, j|j+1), handled when every corner
        # has a table or no medium and the entries are within _FINE_SPREAD cells of each other
        qc = np.nonzero(quad.reshape(-1))[0]
        corner = qc[:, None] + np.array([0, 1, nv, nv + 1])[None, :]
        qidx = index[corner]
        ok = np.all((qidx >= 0) | ~nonempty[corner], axis=1) & np.any(qidx >= 0, axis=1)
        ee = np.where(qidx >= 0, ek[np.maximum(qidx, 0)], np.nan)
        with np.errstate(invalid="ignore"):
            spread = np.nanmax(np.where(qidx >= 0, ee, -np.inf), axis=1) - \
                np.nanmin(np.where(qidx >= 0, ee, np.inf), axis=1)
        ok &= spread <= _FINE_SPREAD
        qrow = np.full(nu * nv, -1, dtype=np.int64)
        qrow[qc[ok]] = np.arange(int(ok.sum()))
        # per handled cell and corner: table row, mask, (e, eii, ejj, dk), offset (empty corners:
        # mask 0, dk 1)
        qi = qidx[ok]
        qm = qi >= 0
        qj = np.maximum(qi, 0)
        packed = np.stack([ek, second[0], second[1], dk], axis=1)[qj]
        packed[~qm] = (0.0, 0.0, 0.0, 1.0)
        qdkmax = np.where(qm, dk[qj], 0.0).max(axis=1)
        # bounds of the interpolated entry over a cell (a convex combination of the corners'
        # entries, minus at most 1/8 of their second differences along each axis) and of the
        # deepest table end below it
        ec = np.where(qm, packed[..., 0], np.nan)
        curv = 0.125 * (np.abs(np.where(qm, packed[..., 1], 0.0)).max(axis=1)
                        + np.abs(np.where(qm, packed[..., 2], 0.0)).max(axis=1))
        with np.errstate(invalid="ignore"):
            lo_e = np.nanmin(ec, axis=1) - curv
            hi_e = np.nanmax(ec, axis=1) + curv
        # per handled cell one float32 record (a lookup gathers one column of its transposed
        # copy, not ten arrays' rows): _REC's fields, the table rows' int32 bits in their
        # float32 slots
        rec = np.zeros((len(qi), _REC_WIDTH), dtype=np.float32)
        rec[:, _REC["lo"]] = (lo_e - 1e-3).astype(np.float32)
        rec[:, _REC["dkmax"]] = qdkmax.astype(np.float32)
        rec[:, _REC["hi"]] = (hi_e + _FINE_M * rec[:, _REC["dkmax"]] + 1e-3).astype(np.float32)
        rec[:, _REC["mask"]] = qm
        rec[:, _REC["pre"]] = np.where(qm, table[qj, 0], 0.0)
        rec[:, _REC["offset"]] = np.where(qm, offset[qj], 0.0)
        rec[:, _REC["tab"]] = qj.astype(np.int32).view(np.float32)
        # each field's four corners side by side: e, eii, ejj, dk
        rec[:, _REC["packed"]] = np.swapaxes(packed, 1, 2).reshape(len(qi), 16)
        self.fine = {"table": table.astype(np.float32).reshape(-1), "offset": offset,
                     "qrow": qrow, "recT": np.ascontiguousarray(rec.T)}
        self.fine_evaluated = cnt

    def _accumulate(self, density, opaque, col_o, col_d, t0, ht, box, cancel, substeps=2,
                    fine_dtau=None, span=None, threads=1, occluder=None, light_t=None,
                    share=None):
        """tau[i,j,k] = Int sigma along column (i,j) up to node k, the column being the line
        X = col_o + t col_d (t = t0 + k ht, col_o/col_d (nu*nv, 3)).  Composite midpoint rule with
        `substeps` samples per cell (a sharp edge inside a cell errs by <= sigma h / (2 substeps));
        only the samples inside the box, and inside span(col_o, col_d) -> (t_lo, t_hi) (where the
        medium can be along each column) when given, are evaluated.  The samples go to the
        density in groups of whole columns, `threads` groups at a time.  occluder(origins, dirs,
        dist) -> bool: whether opaque objects block those segments (dirs unit); each column's
        light, from where it enters the box back toward the light (at t = light_t, or at
        infinity), is tested with it: opaque objects outside the box (which the samples do not
        reach) shadow the whole column."""
        nu, nv, nw = self.shape
        lo, hi = box
        tmin, tmax = box_span(col_o, col_d, lo, hi)    # t-range of every column in the box
        blocked = None
        if occluder is not None:
            bc = np.nonzero(tmax > tmin)[0]
            dn = np.linalg.norm(col_d[bc], axis=1)
            start = col_o[bc] + tmin[bc, None] * col_d[bc]
            dist = np.full(len(bc), np.inf) if light_t is None else (tmin[bc] - light_t) * dn
            blocked = bc[occluder(start, -col_d[bc] / dn[:, None], dist)]
        if span is not None:
            s0, s1 = span(col_o, col_d)
            tmin, tmax = np.maximum(tmin, s0), np.minimum(tmax, s1)
        cols = np.nonzero(tmax > tmin)[0]
        tau = np.zeros((nu * nv, nw), dtype=np.float32)

        def opaque_max(sig, pts):
            """sig with opaque surfaces at pts as an effectively infinite extinction."""
            return np.where(np.asarray(opaque(pts), dtype=bool), 1e30, sig)

        def dens(pts):
            """sigma at points, opaque surfaces as an effectively infinite one."""
            sig = np.asarray(density(pts), dtype=np.float64)
            return sig if opaque is None else opaque_max(sig, pts)

        along = _line_sigma(density)

        co, cd, cmin, cmax = col_o[cols], col_d[cols], tmin[cols], tmax[cols]
        ds = ht * np.linalg.norm(cd, axis=1) / substeps
        offs = (np.arange(substeps) + 0.5) / substeps
        # sample m = (k - 1) substeps + j of a column lies at t0 + (k - 1 + offs[j]) ht and adds
        # to node k onwards; each column's samples inside [cmin, cmax] (a range of m, one wider
        # each side than the estimate, filtered exactly below)
        ms = (nw - 1) * substeps
        with np.errstate(invalid="ignore"):
            m0 = np.clip(np.floor((cmin - t0) / ht * substeps - 0.5) - 1, 0, ms).astype(np.int64)
            m1 = np.clip(np.ceil((cmax - t0) / ht * substeps - 0.5) + 2, 0, ms).astype(np.int64)
        cnt = np.maximum(m1 - m0, 0)
        # groups of whole columns, about _GROUP samples each (2^18 ran slower: out of cache), or
        # one per thread when that is fewer (large calls let the threads run side by side)
        total = int(cnt.sum())
        if total < 4 * _GROUP:
            # side by side, small groups run slower than one after the other (their numpy
            # calls are short: the threads queue for the GIL), and the render's own threads
            # start while the grids are built
            threads = 1
        # (in a worker's share of the build, at least one group per worker)
        size = max(4096, min(_GROUP, -(-total // max(1, threads * (share[1] if share else 1)))))
        cum = np.cumsum(cnt)
        cuts = np.searchsorted(cum, np.arange(size, total, size), side="left") + 1
        bounds = np.unique(np.concatenate([[0], cuts, [len(cols)]]))

        def group(g0, g1):
            c = np.arange(g0, g1)
            n = cnt[c]
            ci = np.repeat(c, n)
            m = ranges(m0[c], m0[c] + n)
            k = m // substeps + 1
            t = t0 + (k - 1 + offs[m % substeps]) * ht
            ok = (t >= cmin[ci]) & (t <= cmax[ci])
            ci, k, t = ci[ok], k[ok], t[ok]
            if along is not None:
                # along the group's columns from their own coefficients (_line_sigma)
                v = along(co[g0:g1], cd[g0:g1], cmin[g0:g1], cmax[g0:g1])(ci - g0, t)
                if opaque is not None:
                    v = opaque_max(v, co[ci] + t[:, None] * cd[ci])
                v *= ds[ci]
            else:
                v = dens(co[ci] + t[:, None] * cd[ci]) * ds[ci]
            node = np.bincount((ci - g0) * nw + k, weights=v, minlength=(g1 - g0) * nw)
            tau[cols[g0:g1]] = np.minimum(np.cumsum(node.reshape(g1 - g0, nw), axis=1), TAU_CAP)
            return len(t)

        pieces = list(zip(bounds[:-1], bounds[1:]))
        if share is None:
            evaluated = sum(_run_pieces(group, pieces, threads, cancel))
        else:
            # worker k of n (parallel.py) builds the columns of its n-th of the samples; the
            # workers trade their columns' rows (exchange: one round, every worker's part in
            # worker order), so each ends with the whole grid (a column's rows do not depend on
            # who computes them, nor on the groups it is computed in)
            k, n, exchange = share
            cut = np.searchsorted(bounds, np.searchsorted(cum, total * np.arange(1, n) / n,
                                                          side="right"))
            lims = np.concatenate([[0], np.minimum(cut, len(bounds) - 1), [len(bounds) - 1]])
            mine = pieces[lims[k]:lims[k + 1]]
            done = sum(_run_pieces(group, mine, threads, cancel))
            c0, c1 = bounds[lims[k]], bounds[lims[k + 1]]
            evaluated = 0
            for (p0, p1, rows, cnt_) in exchange((c0, c1, tau[cols[c0:c1]], done)):
                tau[cols[p0:p1]] = rows
                evaluated += cnt_
        if blocked is not None and len(blocked):
            tau[blocked] = TAU_CAP
        self.tau = tau.reshape(nu, nv, nw)
        self._build_fine(dens, col_o, col_d, t0, ht, cancel, fine_dtau, threads, share,
                         lines=None if along is None else
                         (along, tmin, tmax, None if opaque is None else opaque_max))
        self.evaluated = evaluated + self.fine_evaluated
        self._quad_table()


def _line_sigma(density):
    """density's sampler along lines, when it has one: density.along(origins, dirs, t_lo, t_hi)
    -> sampler(rows, t), the extinction at origins[rows] + t dirs[rows] (zero outside each
    line's [t_lo, t_hi], which must hold all its medium: zscan.LineSigma); None: points only."""
    return getattr(density, "along", None)


def marched_optical_depth(steps_tau, points, dirs, dist, h, box, rest=None, steps=8, cap=_FINE_SAT,
                          max_chunks=64):
    """Optical depth along segments points + t dirs, t in [0, dist] (dirs unit, dist may be
    inf), in steps of h, for media no line integral holds exactly (textured):
    steps_tau(i, edges) -> (a, k) the optical depths of rays i (a,) over the steps between
    edges (a, k + 1) (t values; zscan.step_optical_depths).  Chunks of `steps` steps from the
    point toward the light, each ray's march ending where it leaves box (lo, hi), passes dist,
    or holds `cap` (no light then: exp(-16) ~ 1e-7); after each chunk rest(points) ->
    (tau, trusted) of the light's grid at the chunk's end: where trusted (the grid's columns
    agree there) the rest of the way is the grid's.  A shadow ray of a dense medium thus
    integrates the stretch near its point, where the terminator or the texture's own shadows
    are sharper than the grid's cells, and reads the grid beyond (LightRig.exact)."""
    points = np.asarray(points, dtype=np.float64)
    dirs = np.asarray(dirs, dtype=np.float64)
    n = len(points)
    tau = np.zeros(n)
    if n == 0:
        return tau
    lo, hi = box
    _, t_out = box_span(points, dirs, lo, hi)
    t_end = np.minimum(np.asarray(dist, dtype=np.float64), np.maximum(t_out, 0.0))
    pos = np.zeros(n)
    act = np.nonzero(t_end > 0)[0]
    kk = np.arange(steps + 1) * h
    for _ in range(max_chunks):
        if len(act) == 0:
            return tau
        p0 = pos[act]
        edges = np.minimum(p0[:, None] + kk[None, :], t_end[act, None])          # (a, steps + 1)
        tau[act] += steps_tau(act, edges).sum(axis=1)
        pos[act] = p0 + steps * h
        act = act[(pos[act] < t_end[act]) & (tau[act] < cap)]
        if rest is not None and len(act):
            rt, trusted = rest(points[act] + pos[act, None] * dirs[act])
            tau[act[trusted]] += rt[trusted]
            act = act[~trusted]
    if rest is not None and len(act):            # chunks run out: the grid for what is left
        tau[act] += rest(points[act] + pos[act, None] * dirs[act])[0]
    return tau


def _run_pieces(fn, pieces, threads, cancel):
    """fn(*piece) for every piece, in `threads` threads when there are several pieces (numpy
    releases the GIL in its loops); cancel() is polled by the calling thread in between."""
    if threads <= 1 or len(pieces) <= 1:
        out = []
        for pc in pieces:
            if cancel is not None and cancel():
                raise RenderCancelled()
            out.append(fn(*pc))
        return out
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
    with ThreadPoolExecutor(threads) as pool:
        futs = [pool.submit(fn, *pc) for pc in pieces]
        pending = set(futs)
        while pending:
            _, pending = wait(pending, timeout=0.05, return_when=FIRST_COMPLETED)
            if pending and cancel is not None and cancel():
                for f in pending:
                    f.cancel()
                raise RenderCancelled()
        return [f.result() for f in futs]


class DirectionalGrid(_Grid):
    """Sun-aligned optical-depth grid over a box, for light travelling along `direction`."""

    def __init__(self, density, bounds, direction, h_across, h_along, opaque=None, cancel=None, max_nodes=6e6,
                 fine_dtau=None, span=None, threads=1, occluder=None, share=None):
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        self.u, self.v, self.w = frame(direction)
        R = np.stack([self.u, self.v, self.w])               # world -> frame
        c = box_corners(lo, hi) @ R.T
        cmin, cmax = c.min(0), c.max(0)
        h = np.array([h_across, h_across, h_along], dtype=np.float64)
        for _ in range(200):
            n = np.maximum(np.ceil((cmax - cmin + 2 * h) / h).astype(int) + 1, 2)
            if float(np.prod(n.astype(float))) <= max_nodes:
                break
            h = h * 1.1
        cmin = cmin - h                                       # one empty cell of padding each side
        cmax = cmax + h
        self.shape = tuple(int(x) for x in n)
        self.h = h
        self.origin = cmin
        self.R = R
        ii, jj = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        cu = cmin[0] + ii.reshape(-1) * h[0]
        cv = cmin[1] + jj.reshape(-1) * h[1]
        col_o = cu[:, None] * self.u + cv[:, None] * self.v
        col_d = np.broadcast_to(self.w, col_o.shape)
        self._accumulate(density, opaque, col_o, col_d, cmin[2], h[2], (lo, hi), cancel,
                         fine_dtau=fine_dtau, span=span, threads=threads, occluder=occluder,
                         share=share)

    def ray_frame(self, origins, dirs):
        """Grid coordinates of ray origins and the grid-space step per unit t (float32).
        (Not cached on the grid: batches of rays run in several threads.)"""
        if not hasattr(self, "_to_grid"):
            self._to_grid = (self.R.T / self.h, self.origin / self.h)
        M, off = self._to_grid
        og = (transform(np.asarray(origins, dtype=np.float64), M.T) - off).astype(np.float32)
        dg = transform(np.asarray(dirs, dtype=np.float64), M.T).astype(np.float32)
        return og, dg

    def lookup_rays(self, cache, origins, dirs, r, t, spread=False):
        """tau (float32) at origins[r] + t dirs[r], from grid coordinates stepped along the
        rays (their frame kept in cache, a dict for one batch of rays); with spread, also the
        lookups' spread (_Grid._lookup)."""
        fk = ("frame", id(self))
        if fk not in cache:
            cache[fk] = self.ray_frame(origins, dirs)
        og, dg = cache[fk]
        f = np.take(og, r, axis=0) + t.astype(np.float32)[:, None] * np.take(dg, r, axis=0)
        return self._lookup(f[:, 0], f[:, 1], f[:, 2], spread=spread)

    def optical_depth(self, points, spread=False):
        """tau at points; with spread, also the lookups' spread (_Grid._lookup)."""
        # grid coordinates in one float64 product (exact far from the origin), then float32
        if not hasattr(self, "_to_grid"):
            self._to_grid = (self.R.T / self.h, self.origin / self.h)
        M, off = self._to_grid
        f = (transform(np.asarray(points, dtype=np.float64), M.T) - off).astype(np.float32)
        if spread:
            tau, spr = self._lookup(f[:, 0], f[:, 1], f[:, 2], spread=True)
            return tau.astype(np.float64), spr
        return self._lookup(f[:, 0], f[:, 1], f[:, 2]).astype(np.float64)


class PerspectiveGrid(_Grid):
    """Optical depth from a point light on a frustum grid: X = L + d (w + a u + b v)."""

    def __init__(self, density, bounds, light, axis, arange, brange, drange, h_across, h_along,
                 opaque=None, cancel=None, max_nodes=6e6, fine_dtau=None, span=None, threads=1,
                 occluder=None, share=None):
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        self.L = np.asarray(light, dtype=np.float64)
        self.u, self.v, self.w = frame(axis)
        self.R = np.stack([self.u, self.v, self.w])
        d0, d1 = drange
        d0 = max(d0 - h_along, 0.0)
        d1 = d1 + h_along
        # angular spacing: h_across at the far side of the volumes
        da = h_across / max(d1, 1e-12)
        for _ in range(200):
            a0, a1 = arange[0] - da, arange[1] + da
            b0, b1 = brange[0] - da, brange[1] + da
            na = max(int(math.ceil((a1 - a0) / da)) + 1, 2)
            nb = max(int(math.ceil((b1 - b0) / da)) + 1, 2)
            nd = max(int(math.ceil((d1 - d0) / h_along)) + 1, 2)
            if na * nb * nd <= max_nodes:
                break
            da, h_along = da * 1.1, h_along * 1.1
        self.shape = (na, nb, nd)
        self.origin = np.array([a0, b0, d0])
        self.h = np.array([(a1 - a0) / (na - 1), (b1 - b0) / (nb - 1), (d1 - d0) / (nd - 1)])
        o, h = self.origin, self.h
        ii, jj = np.meshgrid(np.arange(na), np.arange(nb), indexing="ij")
        a = o[0] + ii.reshape(-1) * h[0]
        b = o[1] + jj.reshape(-1) * h[1]
        col_d = self.w + a[:, None] * self.u + b[:, None] * self.v
        col_o = np.broadcast_to(self.L, col_d.shape)
        self._accumulate(density, opaque, col_o, col_d, o[2], h[2], (lo, hi), cancel,
                         fine_dtau=fine_dtau, span=span, threads=threads, occluder=occluder,
                         light_t=0.0, share=share)

    def local(self, points):
        p = transform(np.asarray(points, dtype=np.float64) - self.L, self.R)
        return p

    def optical_depth(self, points, p=None, spread=False):
        """tau at points; with spread, also the lookups' spread (_Grid._lookup)."""
        p = self.local(points) if p is None else p
        d = p[:, 2]
        ok = d > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.where(ok, p[:, 0] / np.where(ok, d, 1.0), 0.0)
            b = np.where(ok, p[:, 1] / np.where(ok, d, 1.0), 0.0)
        fi = (a - self.origin[0]) / self.h[0]
        fj = (b - self.origin[1]) / self.h[1]
        fk = (d - self.origin[2]) / self.h[2]
        out = self._lookup(fi, fj, fk, spread=spread)
        out, spr = out if spread else (out, None)
        out = out.astype(np.float64)
        # outside the frustum's (a, b) range no volume lies between the point and the light
        nu, nv, _ = self.shape
        outside = (fi < 0) | (fi > nu - 1) | (fj < 0) | (fj > nv - 1) | ~ok
        out[outside] = 0.0
        if spread:
            spr[outside] = 0.0
            return out, spr
        return out


class _GridGroup:
    """Grids looked up as one (a point light's cube map, the clusters' grids of a light):
    their count of nodes and of density evaluations from ``all_grids``."""

    @property
    def evaluated(self):
        return sum(g.evaluated for g in self.all_grids)

    @property
    def nodes(self):
        return sum(g.nodes for g in self.all_grids)


class _PointShadow(_GridGroup):
    """Point-light optical depth: one frustum, or a cube map of six when the light is near/inside."""

    def __init__(self, density, bounds, light, h_across, h_along, opaque=None, cancel=None, max_nodes=6e6,
                 fine_dtau=None, span=None, threads=1, occluder=None, share=None):
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        L = np.asarray(light, dtype=np.float64)
        corners = box_corners(lo, hi) - L
        centre = 0.5 * (lo + hi) - L
        self.grids, self.faces = [], None
        dist = np.linalg.norm(centre)
        if dist > 0:
            u, v, w = frame(centre / dist)
            p = corners @ np.stack([u, v, w]).T
            if np.all(p[:, 2] > 0):
                a, b = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
                if max(np.abs(a).max(), np.abs(b).max()) <= 1.5:
                    self.grids = [PerspectiveGrid(density, bounds, L, w, (a.min(), a.max()),
                                                  (b.min(), b.max()), (p[:, 2].min(), p[:, 2].max()),
                                                  h_across, h_along, opaque, cancel, max_nodes,
                                                  fine_dtau, span, threads, occluder, share=share)]
                    return
        # cube map: face (axis, sign); a, b in [-1, 1]
        self.faces = []
        for ax in range(3):
            for sign in (1.0, -1.0):
                dmax = float((sign * corners[:, ax]).max())
                if dmax <= 0:
                    continue
                axis = np.zeros(3)
                axis[ax] = sign
                g = PerspectiveGrid(density, bounds, L, axis, (-1.0, 1.0), (-1.0, 1.0), (0.0, dmax),
                                    h_across, h_along, opaque, cancel, max_nodes / 3, fine_dtau,
                                    span, threads, occluder, share=share)
                self.faces.append((ax, sign, g))
        self.L = L

    @property
    def all_grids(self):
        """Its frustum grid, or the cube map's face grids."""
        return self.grids if self.faces is None else [f[2] for f in self.faces]

    def optical_depth(self, points, spread=False):
        """tau at points; with spread, (tau, spread) as PerspectiveGrid.optical_depth."""
        if self.faces is None:
            return self.grids[0].optical_depth(points, spread=spread)
        q = np.asarray(points, dtype=np.float64) - self.L
        dom = np.argmax(np.abs(q), axis=1)
        sgn = np.sign(q[np.arange(len(q)), dom])
        out = np.zeros(len(q))
        spr = np.zeros(len(q), dtype=np.float32) if spread else None
        for ax, sign, g in self.faces:
            m = (dom == ax) & (sgn == sign)
            if np.any(m):
                if spread:
                    out[m], spr[m] = g.optical_depth(points[m], spread=True)
                else:
                    out[m] = g.optical_depth(points[m])
        return (out, spr) if spread else out


#: volumes' boxes share a light grid when they overlap, or come within 5 % of their diagonals
#: of each other, or lie within CLUSTER_GAP of their larger diagonal of each other and the
#: merged box's grid is no coarser than 1.1 x the coarser of theirs or of its own spacing
#: without a node budget (a row of clouds each near the next does not end in one grid whose
#: budget spreads its nodes over the whole row).  Clouds further apart get a grid each,
#: as fine as each would have alone: one grid over the box of them all spread its nodes over
#: the air between them (two target clouds 200 units apart erred 2.84 % at tolerance 0.02
#: where one alone errs 0.1 %, 2000 apart 16 %; 20 apart, 4.1 M nodes instead of 2 x 0.15 M)
CLUSTER_GAP = 2.0
MAX_CLUSTERS = 8            # at most this many grids a light (each lookup reads every one)


def volume_clusters(boxes, quality=None):
    """Disjoint boxes [(lo, hi)] covering the given boxes (world, finite) for the light grids
    (quality: grid_spacing's), merged as CLUSTER_GAP says, the nearest pair first, then the
    nearest pairs whatever their spacing until at most MAX_CLUSTERS; None when one is left."""
    free = dict(quality or {}, light_grid_nodes=float("inf"))

    def spacing(lo, hi, q=quality):
        return grid_spacing((lo, hi), q)[0]

    cl = []
    for lo, hi in boxes:
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        cl.append((lo, hi, spacing(lo, hi)))
    if len(cl) < 2:
        return None
    while len(cl) > 1:
        best = None
        for i in range(len(cl)):
            for j in range(i + 1, len(cl)):
                (la, ha, sa), (lb, hb, sb) = cl[i], cl[j]
                gap = float(np.max(np.maximum(np.maximum(la - hb, lb - ha), 0.0)))
                da, db = float(np.linalg.norm(ha - la)), float(np.linalg.norm(hb - lb))
                rel = gap / max(da, db, 1e-300)
                if best is None or rel < best[0]:
                    best = (rel, i, j, gap <= 0.05 * (da + db))
        rel, i, j, near = best
        (la, ha, sa), (lb, hb, sb) = cl[i], cl[j]
        lo, hi = np.minimum(la, lb), np.maximum(ha, hb)
        su = spacing(lo, hi)
        if not near and len(cl) <= MAX_CLUSTERS and (
                rel > CLUSTER_GAP or su > 1.1 * max(sa, sb, spacing(lo, hi, free))):
            break
        cl = [c for k, c in enumerate(cl) if k not in (i, j)] + [(lo, hi, su)]
    return [(lo, hi) for lo, hi, _ in cl] if len(cl) > 1 else None


class _GridSum(_GridGroup):
    """One light's optical depth from the grids of disjoint boxes (volume_clusters), summed:
    each holds the medium inside its own box, and a lookup outside a grid reads what its box
    casts there (its empty border columns beside it, nothing before it along the light, the
    whole column's depth behind it: the lookups clamp).  The spread of a sum's lookup is the
    largest of its grids'."""

    def __init__(self, grids):
        self.members = list(grids)
        self.w = getattr(self.members[0], "w", None)       # a sun's direction (all the same)

    @property
    def all_grids(self):
        return [g for m in self.members for g in m.all_grids]

    @staticmethod
    def _sum(parts, spread):
        if not spread:
            return sum(parts[1:], parts[0])
        tau, spr = parts[0]
        for t, sp in parts[1:]:
            tau = tau + t
            spr = np.maximum(spr, sp)
        return tau, spr

    def optical_depth(self, points, spread=False):
        return self._sum([m.optical_depth(points, spread=spread) for m in self.members], spread)

    def lookup_rays(self, cache, origins, dirs, r, t, spread=False):
        return self._sum([m.lookup_rays(cache, origins, dirs, r, t, spread=spread)
                          for m in self.members], spread)


class LightRig:
    """All lights of a scene with their precomputed transmittance.

    lights: normalized ``scene["lights"]``; density(points (n,3) float64) -> sigma (n,) (sum over all
    volumes, world units); bounds_world: (min (3,), max (3,)) of all volumes (None = no volumes: no
    shadows); quality: {"tolerance", "pixel_footprint", optional "light_grid_nodes" (default 6e6),
    "multiple_scattering": {"octaves", "a", "b", "c"}}; opaque(points) -> bool (n,) optional
    (surfaces that cast shadows onto volumes and each other); occluder(origins, dirs, dist) ->
    bool (n,) optional: whether opaque objects block segments (the light from outside the grids'
    box: _Grid._accumulate); cancel() -> bool polled while building; share (k, n, exchange):
    worker k of n builds its part of each grid's columns and exchange(part) -> every worker's
    part (parallel.py) completes it.
    """

    #: exact(points (n, 3), dirs (n, 3) unit toward the light, dist (n,), rest) -> optical depth
    #: (n,) along those segments without the grid's lateral interpolation (the renderer sets it
    #: for media dense at the grid's scale: zscan.line_optical_depth where every medium
    #: integrates exactly along lines, marched_optical_depth for textured media, which may end
    #: its march where rest(points) -> (tau, trusted), the light's grid, is trusted); None:
    #: grids only
    exact = None

    def __init__(self, lights, density, bounds_world, quality=None, opaque=None, cancel=None,
                 span=None, occluder=None, share=None, clusters=None):
        import time
        t0 = time.perf_counter()
        q = dict(quality or {})
        self.lights = list(lights or [])
        self.quality = q
        ms = q.get("multiple_scattering") or {}
        n_oct = int(ms.get("octaves", 1) or 1)
        a, b, c = (float(ms.get(k, 0.5)) for k in ("a", "b", "c"))
        self.octaves = [(a ** k, b ** k, c ** k) for k in range(max(n_oct, 1))]
        self.max_nodes = float(q.get("light_grid_nodes", 6e6))
        tol_l = float(q.get("light_tolerance", q.get("tolerance", 0.01)))
        # a sun lookup whose four columns' transmittances differ by more than this at its depth
        # (the light's silhouette, a terminator or a shadow's edge crosses its cell) takes the
        # exact optical depth, when there is one (``exact``): half the light tolerance, within
        # [0.01, 0.2].  The dense target cloud (sigma0 200) at render tolerance 0.01 (light
        # 0.1): 1.5 % off its reference with the grid alone, 0.4 % at 0.05, 0.3 % at 0.02
        # (docs/lighting.md)
        self.exact_spread = float(np.clip(0.5 * tol_l, 0.01, 0.2))
        self.fine_dtau = entry_threshold(tol_l)
        self.has_volume = bounds_world is not None and density is not None
        if self.has_volume:
            lo, hi = (np.asarray(x, dtype=np.float64) for x in bounds_world)
            self.bounds = (lo, hi)
            # volumes far apart (volume_clusters): each light's grids one per cluster's box,
            # spaced for that box, the node budget shared; the rig's spacing is the coarsest
            self._boxes = list(clusters) if clusters is not None and len(clusters) > 1 \
                else [self.bounds]
            sp = self.spacings(q)
            self.clusters = sp if len(sp) > 1 else None
            self.h_across = max(c[1] for c in sp)
            self.h_along = max(c[2] for c in sp)
        else:
            self.bounds = None
            self.h_across = self.h_along = None
            self.clusters = None
        self.entries = []          # per light: dict(kind, ...)
        self.ambient = np.zeros(3)
        self.ambient_occluded = np.zeros(3)
        self._ao_grid = None
        # grids are built `threads` column groups at a time; span(origins, dirs) -> (t_lo, t_hi)
        # bounds where the density can be non-zero along lines (None: anywhere in the bounds)
        build = {"span": span, "threads": max(1, int(q.get("threads", 1) or 1)),
                 "occluder": occluder, "share": share}
        nodes = evaluated = 0
        for li in self.lights:
            t = li["type"]
            if t == "ambient":
                col = np.asarray(li["color"], dtype=np.float64)
                if li.get("occlusion") and self.has_volume:
                    self.ambient_occluded = self.ambient_occluded + col
                else:
                    self.ambient = self.ambient + col
                self.entries.append({"kind": "ambient", "occlusion": bool(li.get("occlusion"))})
            elif t == "sun":
                d = np.asarray(li["direction"], dtype=np.float64)
                d = d / np.linalg.norm(d)
                e = {"kind": "sun", "dir": d,
                     "E": float(li.get("irradiance", 1.0)) * np.asarray(li.get("color", [1, 1, 1]), float),
                     "grids": []}
                if self.has_volume:
                    half = 0.5 * float(li.get("angle", 0.0))
                    ext = float(np.linalg.norm(self.bounds[1] - self.bounds[0]))
                    rule = [(0.0, 0.0, 1.0)]
                    if half * ext > 0.5 * self.h_across:
                        rule = _disk_rule(half)
                    u, v, _ = frame(d)
                    for r, phi, wgt in rule:
                        dd = d * math.cos(r) + math.sin(r) * (math.cos(phi) * u + math.sin(phi) * v)
                        # a soft sun's grids share the node budget
                        g = self._grids(lambda b, ha, hl, mx, dd=dd: DirectionalGrid(
                            density, b, dd, ha, hl, opaque, cancel, mx, self.fine_dtau, **build),
                            self.max_nodes / len(rule))
                        e["grids"].append((wgt, g))
                        nodes += g.nodes
                        evaluated += g.evaluated
                self.entries.append(e)
            elif t == "point":
                P = float(li.get("power", 1000.0))
                e = {"kind": "point", "pos": np.asarray(li["position"], dtype=np.float64),
                     "I": P / (4.0 * math.pi) * np.asarray(li.get("color", [1, 1, 1]), float),
                     "radius": float(li.get("radius", 0.0)), "shadow": None}
                if self.has_volume:
                    e["shadow"] = self._grids(lambda b, ha, hl, mx, pos=e["pos"]: _PointShadow(
                        density, b, pos, ha, hl, opaque, cancel, mx, self.fine_dtau, **build),
                        self.max_nodes)
                    nodes += e["shadow"].nodes
                    evaluated += e["shadow"].evaluated
                self.entries.append(e)
            else:
                raise ValueError(f"unknown light type {t!r}")
        if np.any(self.ambient_occluded > 0):
            self._ao_grid = self._grids(lambda b, ha, hl, mx: DirectionalGrid(
                density, b, (0.0, 0.0, -1.0), ha, hl, opaque, cancel, mx, self.fine_dtau, **build),
                self.max_nodes)
            nodes += self._ao_grid.nodes
            evaluated += self._ao_grid.evaluated
        eec = q.get("entry_exact_cells")
        if eec is not None:
            for g in self._all_grids():
                g.entry_exact_cells = float(eec)
        self.stats = {"light_grid_nodes": nodes, "light_grid_density_evaluations": evaluated,
                      "light_grid_spacing": self.h_across, "light_build_seconds": time.perf_counter() - t0}

    # ---------------------------------------------------------------- helpers
    def shadow_directions(self):
        """The directions the volumes' shadow rays run along: each sun's, each point light's from
        the volumes' box centre, the occluded sky's straight up; none without volumes."""
        if not self.has_volume:
            return []
        centre = 0.5 * (self.bounds[0] + self.bounds[1])
        out = []
        for e in self.entries:
            if e["kind"] == "sun":
                out.append(e["dir"])
            elif e["kind"] == "point" and np.linalg.norm(e["pos"] - centre) > 0:
                out.append(e["pos"] - centre)
            elif e["kind"] == "ambient" and e["occlusion"]:
                out.append(np.array([0.0, 0.0, 1.0]))
        return out

    def _all_grids(self):
        """Every grid the rig looks up: the suns', the point lights', the occluded sky's."""
        for e in self.entries:
            for _, g in e.get("grids", []):
                yield from g.all_grids
            if e.get("shadow") is not None:
                yield from e["shadow"].all_grids
        if self._ao_grid is not None:
            yield from self._ao_grid.all_grids

    def spacings(self, quality):
        """(box, h_across, h_along) of each box the grids span (the volumes', or each
        cluster's) at the given quality (grid_spacing's), the node budget shared among them."""
        q = dict(quality, light_grid_nodes=float(quality.get("light_grid_nodes", 6e6))
                 / len(self._boxes))
        return [(b, *grid_spacing(b, q)) for b in self._boxes]

    def _grids(self, make, max_nodes):
        """make(bounds, h_across, h_along, max_nodes) over the volumes' box, or one over each
        cluster's box (their budgets its share of max_nodes), summed (_GridSum)."""
        if self.clusters is None:
            return make(self.bounds, self.h_across, self.h_along, max_nodes)
        return _GridSum([make(b, ha, hl, max_nodes / len(self.clusters))
                         for b, ha, hl in self.clusters])

    def _exact_where_spread(self, tau, spr, points_of, dirs_of, dist_of, cache, grid=None,
                            weight=None):
        """tau (in place) with the lookups whose columns' transmittances spread by more than
        ``exact_spread`` replaced by ``exact`` along their shadow rays: points_of(ex),
        dirs_of(ex) (unit, toward the light), dist_of(ex) give those of lookups ex; cache (a
        dict or None) counts them; grid: the light's grid (or _PointShadow), which ``exact``
        may read beyond where it trusts it (_trusted_rest).  weight (optional, per lookup, at
        most 1): how much the point counts in the image, the camera's transmittance to it; the
        spread is weighed by it (a lookup behind most of a ray's opacity adds little of its
        error to the pixel)."""
        if weight is not None:
            spr = spr * weight
        ex = np.flatnonzero(spr > self.exact_spread)
        if len(ex):
            tau[ex] = self.exact(points_of(ex), dirs_of(ex), dist_of(ex),
                                 None if grid is None else self._trusted_rest(grid))
            if cache is not None:
                cache["exact_shadow_rays"] = cache.get("exact_shadow_rays", 0) + len(ex)
        return tau

    def _trusted_rest(self, grid):
        """rest(points) -> (tau, trusted) of ``exact``: grid's optical depth at points, trusted
        where its columns' transmittances spread by no more than ``exact_spread``."""
        def rest(points):
            tau, spr = grid.optical_depth(points, spread=True)
            return tau, spr <= self.exact_spread
        return rest

    @staticmethod
    def _sun_rays(g):
        """dirs_of, dist_of of _exact_where_spread for sun grid g."""
        return (lambda ex: np.broadcast_to(-g.w, (len(ex), 3)),
                lambda ex: np.full(len(ex), np.inf))

    def _grid_tau(self, g, points, dirs_of, dist_of, cache, weight=None):
        """Optical depth at points from g (a grid or _PointShadow: optical_depth(points,
        spread)), exact where its columns spread when ``exact`` is set (_exact_where_spread,
        weight its)."""
        if self.exact is None:
            return g.optical_depth(points)
        tau, spr = g.optical_depth(points, spread=True)
        return self._exact_where_spread(tau, spr, lambda ex: points[ex], dirs_of, dist_of, cache,
                                        grid=g, weight=weight)

    def _ao_tau(self, points, cache=None, weight=None):
        """The ambient occlusion grid's optical depth at points (the sky straight above)."""
        return self._grid_tau(self._ao_grid, points, *self._sun_rays(self._ao_grid), cache,
                              weight)

    def _sun_tau(self, e, points, cache=None, weight=None):
        """(weight, tau) per grid of sun e at points."""
        return [(w, self._grid_tau(g, points, *self._sun_rays(g), cache, weight))
                for w, g in e["grids"]]

    def _point_geometry(self, e, points):
        """Travel direction (n,3), irradiance factor 1/(...) (n,) for volumes, distance (n,)."""
        dv = points - e["pos"]
        d2 = np.einsum("ij,ij->i", dv, dv)
        d = np.sqrt(d2)
        dirs = dv / np.maximum(d, 1e-300)[:, None]
        r = e["radius"]
        # Cycles 4.2 point light of radius r = a disk of radius r facing the point, radiance
        # P/(4 pi^2 r^2): irradiance (solid angle) = P/(2 pi) / (sqrt(d^2+r^2) (sqrt(d^2+r^2) + d))
        q = np.sqrt(d2 + r * r)
        inv = 2.0 / np.maximum(q * (q + d), 1e-300)      # -> 1/d^2 for r = 0
        return dirs, inv, d

    def transmittance_to_lights(self, points, cache=None):
        """One (n,) array per light in input order: T toward the light (ambient: occlusion or 1);
        exact where the grids' columns spread when ``exact`` is set (cache counts those)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = []
        for e in self.entries:
            if e["kind"] == "sun":
                if not e["grids"]:
                    out.append(np.ones(len(points)))
                else:
                    out.append(sum(w * np.exp(-t) for w, t in self._sun_tau(e, points, cache)))
            elif e["kind"] == "point":
                if e["shadow"] is None:
                    out.append(np.ones(len(points)))
                else:
                    dirs, _, dist = self._point_geometry(e, points)
                    out.append(np.exp(-self._point_tau(e, points, dirs, dist, cache)))
            else:
                if e["occlusion"] and self._ao_grid is not None:
                    out.append(np.exp(-self._ao_tau(points, cache)))
                else:
                    out.append(np.ones(len(points)))
        return out

    def _point_tau(self, e, points, dirs, dist, cache=None, weight=None):
        """Optical depth from points toward point light e (dirs: from the light to the points,
        dist: how far), from its shadow grids (_grid_tau)."""
        if e["shadow"] is None:
            return np.zeros(len(points))
        return self._grid_tau(e["shadow"], points, lambda ex: -dirs[ex], lambda ex: dist[ex],
                              cache, weight)

    def inscatter(self, points, ray_dirs, g=0.0, g2=0.0, blend=0.0, cache=None, weight=None):
        """S (n,3) such that the volume source is j = emission + albedo * sigma * S (cache: as
        inscatter_rays', for its counts; weight: each point's weight in the image, as
        _exact_where_spread's)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        rd = np.broadcast_to(np.asarray(ray_dirs, dtype=np.float64).reshape(-1, 3), (n, 3))
        g = np.broadcast_to(np.asarray(g, dtype=np.float64), (n,))
        g2 = np.broadcast_to(np.asarray(g2, dtype=np.float64), (n,))
        blend = np.broadcast_to(np.asarray(blend, dtype=np.float64), (n,))
        S = np.zeros((n, 3))
        S += self.ambient
        if self._ao_grid is not None:
            S += np.exp(-self._ao_tau(points, cache, weight))[:, None] * self.ambient_occluded
        for e in self.entries:
            if e["kind"] == "sun":
                cos = -(rd @ e["dir"])
                taus = self._sun_tau(e, points, cache, weight) if e["grids"] else [(1.0, np.zeros(n))]
                acc = np.zeros(n)
                for ka, kb, kc in self.octaves:
                    T = sum(w * np.exp(-ka * t) for w, t in taus)
                    acc += kb * phase(cos, kc * g, kc * g2, blend) * T
                S += acc[:, None] * e["E"]
            elif e["kind"] == "point":
                dirs, inv, dist = self._point_geometry(e, points)
                cos = -np.einsum("ij,ij->i", rd, dirs)
                tau = self._point_tau(e, points, dirs, dist, cache, weight)
                acc = np.zeros(n)
                for ka, kb, kc in self.octaves:
                    acc += kb * phase(cos, kc * g, kc * g2, blend) * np.exp(-ka * tau)
                S += (acc * inv)[:, None] * e["I"]
        return S

    def inscatter_rays(self, origins, dirs, udirs, r, t, g=0.0, g2=0.0, blend=0.0, cache=None,
                       weight=None):
        """inscatter at the points origins[r] + t dirs[r] of a batch of rays, seen along
        udirs[r] (unit): the same S, computed faster where it can be.  For a sun the phase is
        constant along a ray, and its grids are looked up at coordinates stepped along each ray
        (grid-space origin + t x grid-space direction, float32); other lights take points.
        cache: a dict owned by the caller for one batch of rays (grid frames, per-ray phases);
        weight: each point's weight in the image (_exact_where_spread)."""
        cache = {} if cache is None else cache
        r = np.asarray(r)
        t = np.asarray(t, dtype=np.float64)
        m = len(r)
        S = np.zeros((m, 3), dtype=np.float32)
        S += self.ambient.astype(np.float32)
        pts = None
        for e in self.entries:
            if e["kind"] == "ambient":
                continue
            if e["kind"] == "sun":
                ck = ("cos", id(e))
                if ck not in cache:
                    cache[ck] = -(udirs @ e["dir"])          # (n,): per ray
                cos = cache[ck]
                if e["grids"]:
                    taus = []
                    for w, grid in e["grids"]:
                        if self.exact is None:
                            taus.append((w, grid.lookup_rays(cache, origins, dirs, r, t)))
                            continue
                        tau, spr = grid.lookup_rays(cache, origins, dirs, r, t, spread=True)

                        def points_of(ex):
                            re = np.take(r, ex)
                            return (np.take(origins, re, axis=0)
                                    + np.take(t, ex)[:, None] * np.take(dirs, re, axis=0))
                        taus.append((w, self._exact_where_spread(tau, spr, points_of,
                                                                 *self._sun_rays(grid), cache,
                                                                 grid=grid, weight=weight)))
                else:
                    taus = [(1.0, np.zeros(m))]
                acc = np.zeros(m, dtype=np.float32)
                for ka, kb, kc in self.octaves:
                    pk = ("phase", id(e), kc * g, kc * g2, blend)      # per ray, for the batch
                    if pk not in cache:
                        cache[pk] = phase(cos, kc * g, kc * g2, blend).astype(np.float32)
                    ph = np.take(cache[pk], r)
                    T = sum(np.float32(w) * np.exp(np.float32(-ka) * np.asarray(tt, dtype=np.float32))
                            for w, tt in taus)
                    acc += np.float32(kb) * ph * T
                S += acc[:, None] * e["E"].astype(np.float32)
            else:
                if pts is None:
                    pts = np.take(origins, r, axis=0) + t[:, None] * np.take(dirs, r, axis=0)
                one = LightRig.__new__(LightRig)
                one.__dict__.update(self.__dict__)
                one.entries = [e]
                one.ambient = np.zeros(3)
                one._ao_grid = None
                S += one.inscatter(pts, np.take(udirs, r, axis=0), g, g2, blend,
                                   cache=cache, weight=weight).astype(np.float32)
        if self._ao_grid is not None:
            if pts is None:
                pts = np.take(origins, r, axis=0) + t[:, None] * np.take(dirs, r, axis=0)
            S += (np.exp(-self._ao_tau(pts, cache, weight))[:, None]
                  * self.ambient_occluded).astype(np.float32)
        return S

    def shade_surface(self, points, normals, view_dirs, material, color=None, visibility=None,
                      cache=None):
        """Radiance (n,3) leaving surface points toward the eye.

        visibility: optional list (one entry per light, None or (n,)) multiplying each light's
        transmittance, e.g. exact shadow rays against opaque surfaces.  cache: counts exact
        shadow rays through volumes (transmittance_to_lights).
        view_dirs: the camera ray directions (travelling from the eye to the surface), like
        ``ray_dirs`` of :meth:`inscatter`.  color: (n,3) resolved colour (ramps), else
        material["color"].  flat: the colour, unlit.  phong (normals are flipped toward the eye):
        ambient*colour*A + sum_lights (E T / pi) * (diffuse*colour*max(n.l,0) + specular*max(r.v,0)^shininess)
        where A is the ambient radiance (x occlusion), l the direction toward the light, r = reflect(-l, n),
        v = -view_dir; the 1/pi makes diffuse = 1 a Lambertian BSDF of albedo colour (Cycles' Diffuse).
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        if color is None:
            color = ramp_color(material.get("color", [1.0, 1.0, 1.0]), np.zeros(n))
        color = np.broadcast_to(np.asarray(color, dtype=np.float64), (n, 3))
        if material.get("shading", "flat") != "phong":
            return np.array(color)
        nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        v = -np.broadcast_to(np.asarray(view_dirs, dtype=np.float64).reshape(-1, 3), (n, 3))
        v = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)
        flip = np.einsum("ij,ij->i", nrm, v) < 0
        nrm = np.where(flip[:, None], -nrm, nrm)
        ka, kd = float(material.get("ambient", 0.1)), float(material.get("diffuse", 0.8))
        ks, shin = float(material.get("specular", 0.2)), float(material.get("shininess", 32.0))
        A = np.broadcast_to(self.ambient, (n, 3)).copy()
        if self._ao_grid is not None:
            A += np.exp(-self._ao_tau(points, cache))[:, None] * self.ambient_occluded
        out = ka * color * A
        Ts = self.transmittance_to_lights(points, cache)
        if visibility is not None:
            # per light, what the grids leave out (opaque occluders traced exactly by the caller)
            Ts = [T if v is None else T * v for T, v in zip(Ts, visibility)]
        for e, T in zip(self.entries, Ts):
            if e["kind"] == "sun":
                ldir = np.broadcast_to(-e["dir"], (n, 3))
                E = T[:, None] * e["E"]
            elif e["kind"] == "point":
                dirs, _, d = self._point_geometry(e, points)
                ldir = -dirs
                # a facing surface receives P / (4 pi (d^2 + r^2)) from Cycles 4.2's disk point light
                E = (T / np.maximum(d * d + e["radius"] ** 2, 1e-300))[:, None] * e["I"]
            else:
                continue
            ndl = np.einsum("ij,ij->i", nrm, ldir)
            lit = ndl > 0
            r = 2.0 * ndl[:, None] * nrm - ldir
            rv = np.maximum(np.einsum("ij,ij->i", r, v), 0.0)
            spec = np.where(lit, rv ** shin, 0.0)
            out = out + (E / math.pi) * (kd * color * np.maximum(ndl, 0.0)[:, None] + ks * spec[:, None])
        return out
