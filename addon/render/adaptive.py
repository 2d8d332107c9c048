"""Adaptive pixels: a loose tolerance traces every second pixel first, the rest where needed.

At the loose tolerances of previews most of an image is smooth at the scale of a pixel: a
cloud's inside varies over many pixels, the sky not at all.  With one ray a pixel and a
tolerance of ``MIN_TOLERANCE`` or more the renderer traces, tile by tile, a lattice of pixels
first -- the even columns and rows of each leaf tile and its last column and row, so that a tile
depends on no other -- and every other pixel of the tile lies between two lattice pixels (an odd
column or row) or four (both).  Such a pixel is traced too where its lattice neighbours
disagree by more than ``theta(tolerance)`` (2 x the tolerance, at most 0.25):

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
(a thread of cloud along an odd column) is lost, as it would be at half the resolution.  An
occluder's depths (the host renderer's geometry, known for every pixel before any ray) guide
it: a pixel whose occluder depth is apart from one of its neighbours' (one has geometry and the
other not, or theirs differ by theta / 10) is traced, so no edge of the geometry, however thin,
is interpolated across.  Off for several samples a pixel and for scenes with opaque surfaces of
their own (a thin one between lattice pixels would be lost); ``render.adaptive_pixels`` false
turns it off.
"""

import numpy as np

__all__ = ["MIN_TOLERANCE", "theta", "lattice", "refine_and_fill"]

#: the loosest tolerance that traces every pixel
MIN_TOLERANCE = 0.02


def theta(tol):
    """The relative disagreement between lattice neighbours above which a pixel is traced."""
    return float(min(2.0 * tol, 0.25))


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


def refine_and_fill(V, lat, tiles_x0, tiles_y0, leaf, W, H, th, guide=None):
    """From the lattice's values V ((5, tiles * leaf * leaf), channels first: r, g, b, T,
    depth; pixels row-major within each tile; only lattice pixels read) -> trace, the
    (tiles, leaf * leaf) pixels to trace as well; every other valid pixel of V is set to its
    neighbours' mean (in place).
    guide (optional, same layout, one value a pixel known before tracing: the depth where an
    occluder ends each ray, inf where none): a pixel whose value is apart from one of its
    neighbours' is traced too (an occluder's edge, however thin, is never interpolated
    across)."""
    nt = len(tiles_x0)
    trace = np.zeros((nt, leaf * leaf), dtype=bool)
    if leaf < 3 or nt == 0:
        return trace
    w, h = _extent(tiles_x0, tiles_y0, leaf, W, H)
    lx, ly = _lattice_1d(w, leaf), _lattice_1d(h, leaf)
    ox = ~lx & (np.arange(leaf)[None, :] < w[:, None])      # odd columns inside the tile
    oy = ~ly & (np.arange(leaf)[None, :] < h[:, None])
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
