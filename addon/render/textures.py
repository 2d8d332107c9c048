"""3D density textures looked up in OBJECT space, values in [0, 1].

Two kinds of texture, both ending up as a regular float32 grid sampled trilinearly:

``noise`` -- tileable Perlin-Worley noise baked ONCE into a periodic n^3 grid.

    The tile.  The base octave has ``P = 4`` gradient-lattice cells per tile, so one tile spans
    ``4 / frequency`` object units along each axis.  Octave ``k`` uses ``L_k = round(4 *
    lacunarity**k)`` lattice cells per tile (at least 1), so every octave is exactly periodic over
    the tile; a non-integer effective lacunarity is therefore rounded per octave (lacunarity 2.0
    gives 4, 8, 16, ... exactly; 1.7 gives 4, 7, 12, 20, ...).  Octaves whose lattice would be
    finer than ``resolution / 2`` cells per tile cannot be represented by the grid (they would
    only alias) and are skipped.

    The value.  ``perlin`` = fBm of periodic gradient (Perlin, quintic fade) noise, octave
    weights ``gain**k``, rescaled to [0, 1] over the tile.  ``worley`` = inverted periodic
    cellular noise ``1 - F1`` (one jittered feature point per cell, F1 in cell units) summed over
    the first ``min(octaves, 3)`` lattices with the Nubis weights 0.625 / 0.25 / 0.125
    (renormalised).  They are combined as in Schneider's Nubis / Horizon Zero Dawn clouds:
    ``perlin_worley = remap(perlin, 0, 1, worley, 1) = worley + perlin * (1 - worley)``.

    The remap to [0, 1].  The baked grid is histogram-equalised: it is mapped through a
    piecewise-linear approximation (256 quantiles) of its own cumulative distribution, then
    clipped to [0, 1].  The mapping is monotonic, so the shapes are kept, and the spread is
    roughly uniform: the fraction of the tile where the value exceeds ``c`` is ~``1 - c``, which
    makes a threshold directly a coverage control.  (The mean is therefore ~0.5.)

    Lookup: ``t(X) = tile((X + offset) * frequency / 4)`` with tile coordinates in [0, 1) per
    axis; grid value ``[i, j, k]`` sits at tile coordinate ``(i, j, k) / n``.  Baking is
    deterministic from ``np.random.default_rng(seed)``, fully vectorised (the Perlin part is a
    separable tensor product -> three matrix products per gradient component), and cached in a
    small module-level LRU keyed by the parameters that change the grid (not frequency or offset,
    which only change the lookup).

``grid`` -- a ``.npy`` file (relative to ``base_dir``) holding a 3D array in [0, 1].

    A tile spans ``-size/2 ... +size/2`` around the object-space origin; value ``[i, j, k]`` sits
    at the cell centre ``-size/2 + (i + 1/2) * size / n`` along each axis.  Lookups are trilinear
    between cell centres; ``wrap = "repeat"`` wraps periodically, ``"clamp"`` holds the edge
    cells beyond the outermost centres.
"""

from collections import OrderedDict
import os
import weakref

import numpy as np

from .errors import SceneError

__all__ = [
    "Texture",
    "make_texture",
    "bake_noise",
    "trilinear",
    "TILE_CELLS",
    "clear_cache",
]

TILE_CELLS = 4          # base-octave lattice cells per noise tile
_CACHE_SIZE = 8
_CHUNK = 1 << 14        # points per sampling chunk (keeps temporaries in cache)
_noise_cache = OrderedDict()


_prepared_cache = {}     # (id(grid), wrap) -> (weak reference to the grid, prepared tables)


def clear_cache():
    _noise_cache.clear()
    _prepared_cache.clear()


def _prepared(grid, wrap):
    """The dict of tables prepared from a read-only grid for one wrap mode, shared by every
    texture of that grid while the grid lives (a writeable grid gets a dict of its own)."""
    if grid.flags.writeable:
        return {}
    key = (id(grid), wrap)
    hit = _prepared_cache.get(key)
    if hit is not None and hit[0]() is grid:
        return hit[1]
    prep = {}
    _prepared_cache[key] = (weakref.ref(grid, lambda _r, k=key: _prepared_cache.pop(k, None)),
                            prep)
    return prep


# --------------------------------------------------------------------------- sampling


def _pad(grid, wrap):
    """grid padded by one cell at the high end of each axis: wrapped (repeat) or edge (clamp).

    For clamp only axes of length 1 are padded (so that i0 + 1 is always valid)."""
    if wrap == "repeat":
        return np.pad(grid, ((0, 1), (0, 1), (0, 1)), mode="wrap")
    return np.pad(grid, tuple((0, 1 if s == 1 else 0) for s in grid.shape), mode="edge")


def _pack_corners(padded):
    """(cells, 8) float32: the 8 corner values of every interpolation cell, x-major order.

    Interpolation cell (i, j, k) spans padded[i:i+2, j:j+2, k:k+2]; its row is
    [v000, v001, v010, v011, v100, v101, v110, v111] (index bits dx, dy, dz)."""
    c0, c1, c2 = (s - 1 for s in padded.shape)
    packed = np.empty((c0, c1, c2, 8), dtype=np.float32)
    for ci, (dx, dy, dz) in enumerate(np.ndindex(2, 2, 2)):
        packed[..., ci] = padded[dx:dx + c0, dy:dy + c1, dz:dz + c2]
    return packed.reshape(-1, 8)


class Texture:
    """A float32 grid looked up trilinearly at grid-index coordinates ``g = X * scale + bias``.

    Grid value ``[i, j, k]`` sits at ``g = (i, j, k)``.  ``wrap = "repeat"``: periodic with period
    ``grid.shape``; ``"clamp"``: coordinates are clamped to ``[0, n - 1]`` (edge cells held).

    ``sample(points)`` -- points (n, 3) in object space -> (n,) float32 in [0, 1].
    ``cell_size`` -- object-space size of one grid cell (smallest axis).
    ``value_range`` -- (min, max) of the grid values.
    """

    # corner tables of more than this many bytes are not built (8 floats per cell); sampling
    # then gathers the 8 corners from the padded grid instead (about 2x slower)
    PACK_LIMIT_BYTES = 160 * 2 ** 20

    def __init__(self, grid, scale=1.0, bias=0.0, wrap="repeat", kind="grid"):
        grid = np.ascontiguousarray(grid, dtype=np.float32)
        if grid.ndim != 3 or grid.size == 0:
            raise ValueError("texture grid must be a non-empty 3D array")
        if wrap not in ("repeat", "clamp"):
            raise ValueError(f"wrap must be 'repeat' or 'clamp', not {wrap!r}")
        self.kind = kind
        self.grid = grid
        self.shape = grid.shape
        self.wrap = wrap
        self.scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,)).copy()
        self.bias = np.broadcast_to(np.asarray(bias, dtype=np.float64), (3,)).copy()
        if not np.all(np.isfinite(self.scale)) or np.any(self.scale == 0):
            raise ValueError("texture scale must be finite and non-zero")
        with np.errstate(over="ignore"):       # a denormal scale: cells of infinite size
            self.cell_size = float(np.min(1.0 / np.abs(self.scale)))
        # what depends on the grid alone is prepared once per grid: a read-only grid (a baked
        # noise tile, reused from the bake cache) shares it with every texture made from it, so
        # a re-render (viewport, animation) does not rebuild it (a 64^3 tile: ~3 ms here, and
        # the renderer's step estimate from its second differences, ~9 ms, in ``derived``)
        prep = _prepared(grid, wrap)
        tables = prep.get("tables")
        if tables is None:
            padded = _pad(grid, wrap)
            cells = tuple(s - 1 for s in padded.shape)               # interpolation cells per axis
            small = 8 * 4 * int(np.prod(cells)) <= self.PACK_LIMIT_BYTES
            tables = ((float(grid.min()), float(grid.max())), cells, padded.shape,
                      _pack_corners(padded) if small else None,
                      None if small else padded.reshape(-1))
            prep["tables"] = tables               # one store: other threads see all or none
        self.value_range, self._cells, self._pshape, self._packed, self._flat = tables
        #: values derived from the grid alone by users of the texture, shared like the above
        self.derived = prep.setdefault("derived", {})
        self._n = np.asarray(self.shape, dtype=np.float64)
        # per-dtype constants; repeat works in tile units u = g / n (frac then times n)
        self._const = {}
        for dt in (np.float32, np.float64):
            if wrap == "repeat":
                s_ = self.scale / self._n
                b_ = np.mod(self.bias / self._n, 1.0)
            else:
                s_, b_ = self.scale, self.bias
            col = (lambda x: np.asarray(x, dtype=dt).reshape(3, 1))
            self._const[dt] = (col(s_), col(b_), col(self._n), col(np.asarray(self._cells) - 1),
                               col(np.maximum(self._n - 1, 0)))

    def sample(self, points):
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must have shape (n, 3), not {points.shape}")
        if points.dtype != np.float32:
            points = points.astype(np.float64, copy=False)
        out = np.empty(points.shape[0], dtype=np.float32)
        for a in range(0, points.shape[0], _CHUNK):
            self._sample_chunk(points[a:a + _CHUNK], out[a:a + _CHUNK])
        return out

    def _sample_chunk(self, c, out):
        # work in (3, k) layout: per-axis constants of shape (3, 1) keep numpy's inner loops long
        s_, b_, nf, imax, gmax = self._const[c.dtype.type]
        u = np.empty((3, c.shape[0]), dtype=c.dtype)
        np.multiply(c.T, s_, out=u)
        u += b_
        if self.wrap == "repeat":
            u -= np.floor(u)                 # tile coordinate in [0, 1]
            u *= nf                          # grid coordinate in [0, n]
        else:
            np.clip(u, 0, gmax, out=u)
        fl = np.floor(u)
        np.minimum(fl, imax, out=fl)         # g == n (rounding) / clamp edge -> last cell, f = 1
        u -= fl                              # fractional part in [0, 1]
        ft = u.astype(np.float32, copy=False)
        c1, c2 = self._cells[1], self._cells[2]
        if self._packed is not None:
            idx = (np.array([c1 * c2, c2, 1], dtype=fl.dtype) @ fl).astype(np.intp)
            v = np.take(self._packed, idx, axis=0).T.copy()          # (8, k)
        else:
            p1, p2 = self._pshape[1], self._pshape[2]
            idx = (np.array([p1 * p2, p2, 1.0]) @ fl.astype(np.float64)).astype(np.intp)
            v = np.empty((8, idx.shape[0]), dtype=np.float32)
            for ci, (dx, dy, dz) in enumerate(np.ndindex(2, 2, 2)):
                np.take(self._flat, idx + (dx * p1 * p2 + dy * p2 + dz), out=v[ci])
        lo, hi = v[:4], v[4:]                # along x
        hi -= lo
        hi *= ft[0]
        lo += hi
        lo, hi = lo[:2], lo[2:]              # along y
        hi -= lo
        hi *= ft[1]
        lo += hi
        np.subtract(lo[1], lo[0], out=out)   # along z
        out *= ft[2]
        out += lo[0]

    def __repr__(self):
        return (f"Texture({self.kind}, shape={self.shape}, wrap={self.wrap}, "
                f"cell_size={self.cell_size:.4g})")


def trilinear(grid, coords, wrap="repeat"):
    """Trilinear lookup of a 3D grid at continuous index coordinates (m, 3): value
    ``grid[i, j, k]`` sits at (i, j, k); "repeat" is periodic, "clamp" holds the edges."""
    return Texture(grid, 1.0, 0.0, wrap).sample(coords)


# --------------------------------------------------------------------------- noise baking


def _fade(t):
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def _perlin_matrices(n, cells):
    """(n, cells) matrices K, A of the separable Perlin kernel along one axis.

    Sample i sits at lattice coordinate u = i * cells / n.  Lattice point c contributes with
    weight K(u - c) = 1 - fade(|u - c|) (|u - c| < 1, periodic) and the gradient term uses
    A(t) = t * K(t), so that  noise = sum_c g_c . (A_x K_y K_z, K_x A_y K_z, K_x K_y A_z).
    """
    u = np.arange(n, dtype=np.float64) * cells / n
    c0 = np.floor(u).astype(np.intp)
    t = u - c0
    K = np.zeros((n, cells))
    A = np.zeros((n, cells))
    rows = np.arange(n)
    for dc, tt in ((0, t), (1, t - 1.0)):
        col = (c0 + dc) % cells
        k = 1.0 - _fade(np.abs(tt))
        np.add.at(K, (rows, col), k)
        np.add.at(A, (rows, col), tt * k)
    return K, A


def _perlin_periodic(n, cells, rng):
    """Periodic 3D gradient noise with ``cells`` lattice cells per tile on an n^3 grid."""
    g = rng.standard_normal((3, cells, cells, cells))
    g /= np.maximum(np.sqrt((g * g).sum(axis=0)), 1e-12)
    K, A = _perlin_matrices(n, cells)
    out = np.zeros((n, n, n))
    for comp in range(3):
        mats = [K, K, K]
        mats[comp] = A
        # out[i,j,k] += sum_{abc} G[a,b,c] M0[i,a] M1[j,b] M2[k,c]
        t = np.tensordot(mats[0], g[comp], axes=(1, 0))            # (i, b, c)
        t = np.tensordot(t, mats[1], axes=(1, 1))                   # (i, c, j)
        t = np.tensordot(t, mats[2], axes=(1, 1))                   # (i, j, k)
        out += t
    return out


def _worley_periodic(n, cells, rng):
    """Periodic inverted cellular noise 1 - F1 (F1 in cell units, clipped to [0, 1])."""
    feat = rng.random((cells, cells, cells, 3))          # feature point per cell, in-cell coords
    u = np.arange(n, dtype=np.float64) * cells / n
    cell = np.floor(u).astype(np.intp)
    t = (u - cell).astype(np.float32)
    best = None
    if n % cells == 0:
        # block layout (cells, m, cells, m, cells, m): one broadcast add per offset
        m = n // cells
        tl = t[:m]
        best = np.full((cells, m, cells, m, cells, m), np.inf, dtype=np.float32)
        for ox in (-1, 0, 1):
            for oy in (-1, 0, 1):
                for oz in (-1, 0, 1):
                    fr = np.roll(feat, shift=(-ox, -oy, -oz), axis=(0, 1, 2)).astype(np.float32)
                    fr6 = fr[:, None, :, None, :, None, :]            # (W,1,W,1,W,1,3)
                    dx = tl[:, None, None, None, None] - (ox + fr6[..., 0])   # (W,m,W,1,W,1)
                    dy = tl[:, None, None] - (oy + fr6[..., 1])               # (W,1,W,m,W,1)
                    dz = tl - (oz + fr6[..., 2])                              # (W,1,W,1,W,m)
                    dx2 = dx * dx
                    dy2 = dy * dy
                    dz2 = dz * dz
                    d = dx2 + dy2
                    d = d + dz2
                    np.minimum(best, d, out=best)
        best = best.reshape(n, n, n)
    else:
        best = np.full((n, n, n), np.inf, dtype=np.float32)
        f32 = feat.astype(np.float32)
        for ox in (-1, 0, 1):
            cx = (cell + ox) % cells
            for oy in (-1, 0, 1):
                cy = (cell + oy) % cells
                for oz in (-1, 0, 1):
                    cz = (cell + oz) % cells
                    fx = f32[..., 0][np.ix_(cx, cy, cz)]
                    fy = f32[..., 1][np.ix_(cx, cy, cz)]
                    fz = f32[..., 2][np.ix_(cx, cy, cz)]
                    dx = t[:, None, None] - ox - fx
                    dy = t[None, :, None] - oy - fy
                    dz = t[None, None, :] - oz - fz
                    d = dx * dx + dy * dy + dz * dz
                    np.minimum(best, d, out=best)
    f1 = np.sqrt(best, out=best)
    return 1.0 - np.clip(f1, 0.0, 1.0)


def _equalize(v, levels=256):
    """Map v through a piecewise-linear approximation of its CDF -> roughly uniform on [0, 1]."""
    flat = v.reshape(-1)
    step = max(1, flat.size // (1 << 18))           # quantiles of a strided subsample suffice
    q = np.quantile(flat[::step].astype(np.float64), np.linspace(0.0, 1.0, levels + 1))
    # make the knots strictly increasing so np.interp is a proper monotonic map
    q = q + np.arange(q.size) * (1e-9 * max(1.0, float(q[-1] - q[0])))
    out = np.interp(flat, q, np.linspace(0.0, 1.0, levels + 1))
    return np.clip(out, 0.0, 1.0).reshape(v.shape)


def octave_cells(octaves, lacunarity, resolution=None):
    """Lattice cells per tile of each noise octave: round(4 * lacunarity**k), >= 1."""
    cells = []
    for k in range(int(octaves)):
        c = max(1, int(round(TILE_CELLS * float(lacunarity) ** k)))
        if resolution is not None and c > resolution // 2 and k > 0:
            break
        cells.append(c)
    return cells


def bake_noise(seed=0, octaves=4, gain=0.5, lacunarity=2.0, resolution=64):
    """Bake the periodic Perlin-Worley tile (resolution^3 float32, values in [0, 1]).  Cached."""
    key = (int(seed), int(octaves), float(gain), float(lacunarity), int(resolution))
    hit = _noise_cache.get(key)
    if hit is not None:
        _noise_cache.move_to_end(key)
        return hit
    n = int(resolution)
    if n < 2:
        raise ValueError("noise resolution must be >= 2")
    rng = np.random.default_rng(int(seed))
    cells = octave_cells(octaves, lacunarity, n)
    fbm = np.zeros((n, n, n))
    for k, c in enumerate(cells):
        fbm += float(gain) ** k * _perlin_periodic(n, c, rng)
    lo, hi = fbm.min(), fbm.max()
    perlin = (fbm - lo) / (hi - lo) if hi > lo else np.full_like(fbm, 0.5)
    weights = (0.625, 0.25, 0.125)[:min(len(cells), 3)]
    worley = np.zeros((n, n, n), dtype=np.float32)
    for w, c in zip(weights, cells):
        worley += np.float32(w) * _worley_periodic(n, c, rng)
    worley /= np.float32(sum(weights))
    pw = worley + perlin * (1.0 - worley)          # remap(perlin, 0, 1, worley, 1)
    grid = _equalize(pw).astype(np.float32)
    grid.setflags(write=False)
    _noise_cache[key] = grid
    while len(_noise_cache) > _CACHE_SIZE:
        _noise_cache.popitem(last=False)
    return grid


# --------------------------------------------------------------------------- factory


def _noise_texture(spec):
    freq = float(spec.get("frequency", 1.0))
    n = int(spec.get("resolution", 64))
    grid = bake_noise(spec.get("seed", 0), spec.get("octaves", 4), spec.get("gain", 0.5),
                      spec.get("lacunarity", 2.0), n)
    offset = np.asarray(spec.get("offset", (0.0, 0.0, 0.0)), dtype=np.float64)
    stretch = np.asarray(spec.get("stretch", (1.0, 1.0, 1.0)), dtype=np.float64)
    # grid cells per object unit, per axis: the noise's features are `stretch` times longer
    # along each object axis (fibres, streaks)
    scale = n * freq / TILE_CELLS / stretch
    return Texture(grid, scale, offset * scale, "repeat", kind="noise")


def load_grid(path):
    """Load and check a .npy density grid; raises SceneError('texture.file', ...)."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise SceneError("texture.file", f"cannot read grid file {str(path)!r}: {exc}") from None
    if not isinstance(arr, np.ndarray) or arr.ndim != 3 or arr.size == 0:
        raise SceneError("texture.file",
                         f"{str(path)!r} must hold a non-empty 3D array, got shape "
                         f"{getattr(arr, 'shape', None)}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
            or arr.dtype == np.bool_):
        raise SceneError("texture.file", f"{str(path)!r} has non-numeric dtype {arr.dtype}")
    arr = arr.astype(np.float32)
    if not np.all(np.isfinite(arr)):
        raise SceneError("texture.file", f"{str(path)!r} contains NaN or infinite values")
    lo, hi = float(arr.min()), float(arr.max())
    if lo < 0.0 or hi > 1.0:
        raise SceneError("texture.file",
                         f"{str(path)!r} values must lie in [0, 1], found [{lo:g}, {hi:g}]")
    return arr


def _grid_texture(spec, base_dir):
    rel = spec.get("file")
    if not rel:
        raise SceneError("texture.file", "a grid texture needs a file")
    path = os.path.join(os.fspath(base_dir), rel) if base_dir is not None else rel
    arr = load_grid(path)
    size = np.broadcast_to(np.asarray(spec.get("size", (1.0, 1.0, 1.0)), dtype=np.float64),
                           (3,))
    if not np.all(size > 0):
        raise SceneError("texture.size", "size must be positive")
    shape = np.asarray(arr.shape, dtype=np.float64)
    scale = shape / size
    bias = shape / 2.0 - 0.5                       # centre of cell i at -size/2 + (i + 1/2) size/n
    return Texture(arr, scale, bias, spec.get("wrap", "repeat"), kind="grid")


def make_texture(spec, base_dir=None):
    """Build a Texture from a normalized texture spec (see the module docstring)."""
    kind = spec.get("type")
    if kind == "noise":
        return _noise_texture(spec)
    if kind == "grid":
        return _grid_texture(spec, base_dir)
    raise SceneError("texture.type", f"unknown texture type {kind!r}")
