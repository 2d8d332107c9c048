"""Adaptive pixels: a loose tolerance traces every second pixel first, the rest where needed.

At the loose tolerances of previews most of an image is smooth at the scale of a pixel: a
cloud's inside varies over many pixels, the sky not at all.  With one ray a pixel and a
tolerance of ``MIN_TOLERANCE`` or more the renderer traces, tile by tile, a lattice of pixels
first -- the even columns and rows of each leaf tile and its last column and row, so that a tile
depends on no other -- and every other pixel of the tile lies between two lattice pixels (an odd
column or row) or four (both).  Such a pixel is traced too where its lattice neighbours
disagree by more than ``theta(tolerance)`` (2 x the tolerance, at most ``THETA_MAX``, 0.5):

* in colour, by more than theta times their mean brightness (at least a quarter of the mean
  brightness of the tile's lattice, so the dark sky over a dim cloud is not held to a
  relative bound of its own);
* in alpha (1 - T), by more than theta;
* in depth, where all of them have one (the pass is where a ray's T falls to 0.5) and theirs
  differ by more than theta / 2 of the nearest (a shell's front against its back; at theta / 10
  the smooth depth gradients of surfaces seen edge-on made two thirds of the wispy shell's
  second round).

Elsewhere it takes its neighbours' mean (the bilinear interpolation at its position), and a
depth where that mean's T is below 0.5: the mean of the neighbours' that have one (where T
hovers about 0.5, as over a thin shell, the neighbours straddle the contour without their
colour or alpha disagreeing; tracing those pixels was half of the wispy shell's second round).
On the benchmark's reference images (bench/: the converged 320 x 180 images) this interpolation
alone errs 0.07 / 0.16 / 0.20 % (target / demo / wispy) at theta 0.05 and 0.24 / 0.34 / 0.58 %
at 0.2, tracing 51 / 70 / 92 % and 43 / 42 / 42 % of the covered pixels (colour and alpha
tests).

What it cannot see: a feature narrower than two pixels that lies wholly between lattice pixels
(a thread of cloud along an odd column) is lost, as it would be at half the resolution.  Where
the scene's own structure is that small -- an object's box or a perturbation's support box
less than ``SMALL_FEATURE_PX`` (8) pixels wide or tall on screen: a thumbnail's whole cloud, a
far cloud's bulges -- the tiles it covers trace every pixel (``small_feature_tiles``; a 7 x 3
thumbnail lost its cloud without).  What stays at risk is finer detail inside larger
structures: texture cells, the thin rim of a shell seen edge-on.  An
occluder's depths (the host renderer's geometry, known for every pixel before any ray) guide
it: a pixel whose occluder depth is apart from one of its neighbours' (one has geometry and the
other not, or theirs differ by theta / 10) is traced, so no edge of the geometry, however thin,
is interpolated across.  Off for several samples a pixel and for scenes with opaque surfaces of
their own (a thin one between lattice pixels would be lost); ``render.adaptive_pixels`` false
turns it off.
"""

import numpy as np

from .quadrics import box_corners

__all__ = ["MIN_TOLERANCE", "THETA_MAX", "SMALL_FEATURE_PX", "theta", "lattice", "refine_and_fill",
           "small_feature_tiles"]

#: the loosest tolerance that traces every pixel
MIN_TOLERANCE = 0.02
#: the largest disagreement theta allows (0.25 until ce7e08d: at the loosest tolerances the
#: noise of long steps made lattice neighbours disagree, and more pixels were traced than at
#: tighter ones -- the cloud of 1000 bulges 8614 rays at tolerance 0.5 against 6715 at 0.1,
#: 8 % more time; at 0.5 every benchmark scene's error moved by 0.1 % or less, to 8.3 % at most)
THETA_MAX = 0.5
#: an object or perturbation support whose screen box is narrower than this (pixels) could fall
#: between lattice pixels: the tiles it covers trace every pixel
SMALL_FEATURE_PX = 8.0


def theta(tol):
    """The relative disagreement between lattice neighbours above which a pixel is traced."""
    return float(min(2.0 * tol, THETA_MAX))


def _extent(tiles_x0, tiles_y0, leaf, W, H):
    """Valid width and height of each tile (cropped at the image's right and bottom edges)."""
    return np.minimum(leaf, W - tiles_x0), np.minimum(leaf, H - tiles_y0)


def _lattice_1d(n, leaf):
    """(tiles, leaf) bool: the lattice coordinates of tiles n pixels wide."""
    o = np.arange(leaf)[None, :]
    return ((o % 2 == 0) | (o == n[:, None] - 1)) & (o < n[:, None])


def lattice(tiles_x0, tiles_y0, leaf, W, H):
    """(tiles, leaf * leaf) bool, row-major within each tile: the pixels traced first."""
    w, h = _extent(tiles_x0, tiles_y0, leaf, W, H)
    lx, ly = _lattice_1d(w, leaf), _lattice_1d(h, leaf)
    return (ly[:, :, None] & lx[:, None, :]).reshape(len(w), -1)


def small_feature_tiles(camera, objects, leaf, ntx, nty):
    """(nty * ntx,) bool: the leaf tiles a small feature covers -- an object's box or one of its
    perturbations' support boxes (bulges and dents: a bump or a hole) whose screen box is less
    than SMALL_FEATURE_PX wide or tall.  Whatever the image's colour says, such a feature could
    lie wholly between lattice pixels (at a thumbnail's size, the whole cloud), so those tiles
    trace every pixel.  Boxes reaching behind the camera are not small."""
    out = np.zeros((nty, ntx), dtype=bool)
    for o in objects:
        lo, hi = [np.asarray(o.box[0], float)], [np.asarray(o.box[1], float)]
        if o.npert:
            slo, shi, bounded = o._support_boxes()
            lo.append(slo[bounded])
            hi.append(shi[bounded])
        lo, hi = np.vstack(lo), np.vstack(hi)
        ok = np.all(np.isfinite(lo) & np.isfinite(hi) & (hi >= lo), axis=1)
        if o.bounds is not None:              # a feature only shows inside the clip box
            lo, hi = np.maximum(lo, o.bounds[0]), np.minimum(hi, o.bounds[1])
            ok &= np.all(hi >= lo, axis=1)
        lo, hi = lo[ok], hi[ok]
        if len(lo) == 0:
            continue
        c = box_corners(lo, hi).reshape(-1, 3) @ o.M[:3, :3].T + o.M[:3, 3]
        x, y, t = camera.project(c)
        x, y, t = (a.reshape(-1, 8) for a in (x, y, t))
        front = np.all(t > 0, axis=1) & np.all(np.isfinite(x) & np.isfinite(y), axis=1)
        x0, x1, y0, y1 = x.min(1), x.max(1), y.min(1), y.max(1)
        small = front & ((x1 - x0 < SMALL_FEATURE_PX) | (y1 - y0 < SMALL_FEATURE_PX)) \
            & (x1 >= 0) & (y1 >= 0) & (x0 <= ntx * leaf) & (y0 <= nty * leaf)
        if not small.any():
            continue
        # the tile rectangles the small features' screen boxes cover, marked through a 2D
        # difference array (each rectangle's corners, summed along both axes)
        def tile(v, n):
            return np.clip(np.floor(v[small] / leaf), 0, n - 1).astype(np.int64)
        tx0, tx1, ty0, ty1 = tile(x0, ntx), tile(x1, ntx) + 1, tile(y0, nty), tile(y1, nty) + 1
        d = np.zeros((nty + 1, ntx + 1), dtype=np.int64)
        for ys, xs, sign in ((ty0, tx0, 1), (ty0, tx1, -1), (ty1, tx0, -1), (ty1, tx1, 1)):
            np.add.at(d, (ys, xs), sign)
        out |= d.cumsum(axis=0).cumsum(axis=1)[:nty, :ntx] > 0
    return out.reshape(-1)


def _disagree(srcs, th, floor):
    """Whether source values (list of (5, n) arrays, channels first: r, g, b, T, depth)
    disagree."""
    hi, lo = srcs[0], srcs[0]
    for x in srcs[1:]:
        hi = np.maximum(hi, x)
        lo = np.minimum(lo, x)
    with np.errstate(invalid="ignore"):
        rng = hi - lo
    bright = sum(x[0] + x[1] + x[2] for x in srcs) * (1.0 / (3 * len(srcs)))
    out = np.maximum(np.maximum(rng[0], rng[1]), rng[2]) > th * np.maximum(bright, floor)
    out |= rng[3] > th
    every = np.isfinite(srcs[0][4])
    for x in srcs[1:]:
        every &= np.isfinite(x[4])
    with np.errstate(invalid="ignore"):
        out |= every & (rng[4] > (0.5 * th) * np.abs(lo[4]))
    return out


def _mean(srcs):
    """The sources' mean; its depth, as the depth pass is defined (where T falls to 0.5), only
    where its T is below 0.5: the mean of the sources' that have one."""
    v = sum(srcs) * (1.0 / len(srcs))
    d = np.zeros_like(v[4])
    n = np.zeros_like(v[4])
    for x in srcs:
        f = np.isfinite(x[4])
        d += np.where(f, x[4], 0.0)
        n += f
    with np.errstate(invalid="ignore", divide="ignore"):
        v[4] = np.where((v[3] < 0.5) & (n > 0), d / n, np.inf)
    return v


def _apart(a, b, th):
    """Whether known depths a, b (inf: none) differ: one has one and the other not, or
    theirs by more than theta / 10 of the nearer."""
    fa, fb = np.isfinite(a), np.isfinite(b)
    with np.errstate(invalid="ignore"):
        return (fa != fb) | (fa & fb & (np.abs(a - b) > (0.1 * th) * np.minimum(a, b)))


def refine_and_fill(V, lat, tiles_x0, tiles_y0, leaf, W, H, th, guide=None, full=None):
    """From the lattice's values V ((5, tiles * leaf * leaf), channels first: r, g, b, T,
    depth; pixels row-major within each tile; only lattice pixels read) -> trace, the
    (tiles, leaf * leaf) pixels to trace as well; every other valid pixel of V is set to its
    neighbours' mean (in place).
    guide (optional, same layout, one value a pixel known before tracing: the depth where an
    occluder ends each ray, inf where none): a pixel whose value is apart from one of its
    neighbours' is traced too (an occluder's edge, however thin, is never interpolated
    across).  full (optional, (tiles,) bool): tiles whose every pixel is traced already
    (small_feature_tiles): left as they are."""
    nt = len(tiles_x0)
    trace = np.zeros((nt, leaf * leaf), dtype=bool)
    if leaf < 3 or nt == 0:
        return trace
    w, h = _extent(tiles_x0, tiles_y0, leaf, W, H)
    lx, ly = _lattice_1d(w, leaf), _lattice_1d(h, leaf)
    ox = ~lx & (np.arange(leaf)[None, :] < w[:, None])      # odd columns inside the tile
    oy = ~ly & (np.arange(leaf)[None, :] < h[:, None])
    if full is not None:
        ox &= ~full[:, None]
        oy &= ~full[:, None]
    # the tile's lattice brightness: the floor of the colour test's scale
    L = lat.reshape(-1)
    li = np.flatnonzero(L)
    rgb = (V[0, li] + V[1, li] + V[2, li]) * (1.0 / 3.0)
    floor = 0.25 * np.bincount(li // (leaf * leaf), weights=rgb, minlength=nt) \
        / np.maximum(lat.sum(axis=1), 1)
    one, row = 1, leaf
    for mask, offs in (
            (ly[:, :, None] & ox[:, None, :], (-one, one)),                 # between columns
            (oy[:, :, None] & lx[:, None, :], (-row, row)),                 # between rows
            (oy[:, :, None] & ox[:, None, :], (-row - one, -row + one, row - one, row + one))):
        t, y, x = np.nonzero(mask)
        if len(t) == 0:
            continue
        at = (t * leaf + y) * leaf + x
        srcs = [V[:, at + o] for o in offs]
        tr = _disagree(srcs, th, floor[t])
        if guide is not None:
            for o in offs:
                tr |= _apart(guide[at], guide[at + o], th)
        trace.reshape(-1)[at[tr]] = True
        keep = ~tr
        V[:, at[keep]] = _mean([x_[:, keep] for x_ in srcs])
    return trace
