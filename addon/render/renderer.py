"""render_scene: the seed's pipeline, from a normalized scene description to image arrays.

1. compile the objects (objects.py) and the camera (camera.py);
2. recursive object-space subdivision with perspective (subdivision.py): leaf cells, each with the
   objects it may contain and their live perturbations;
3. per batch of screen tiles, front to back in waves of leaf cells: along-ray refinement and exact
   compositing (zscan.py); rays whose transmittance fell below epsilon stop.
"""

import math
import time

import numpy as np

from .camera import Camera
from .errors import RenderCancelled
from .objects import compile_scene
from .subdivision import subdivide
from . import zscan

RAYS_PER_BATCH = 16384
LEAVES_PER_WAVE = 2


class RenderResult:
    def __init__(self, rgba, depth, transmittance, stats):
        self.rgba = rgba
        self.depth = depth
        self.transmittance = transmittance
        self.stats = stats


def _hash_uniform(idx, seed):
    """Deterministic uniform numbers in [0, 1) from integer indices (a 64-bit mix)."""
    x = (np.asarray(idx, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)
         + np.uint64((seed * 0x632BE59BD9B4E019 + 0x85EBCA6B) & 0xFFFFFFFFFFFFFFFF))
    x ^= x >> np.uint64(30)
    x *= np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(27)
    x *= np.uint64(0x94D049BB133111EB)
    x ^= x >> np.uint64(31)
    return (x >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def _subpixel(spp):
    """Stratified sub-pixel offsets in [0, 1)^2 (an R2 lattice), centre for one sample."""
    if spp == 1:
        return np.array([[0.5, 0.5]])
    g = 1.32471795724474602596
    k = np.arange(spp) + 0.5
    return np.stack([(k / g) % 1.0, (k / (g * g)) % 1.0], axis=1)


class _Settings:
    def __init__(self, scene, cscene, camera):
        r = scene.get("render", {}) or {}
        self.spp = int(r.get("samples_per_pixel", 1))
        self.eps = float(r.get("transmittance_epsilon", 1e-3))
        self.tol = float(r.get("tolerance", 1e-3))
        self.max_step = r.get("max_step")
        self.jitter = bool(r.get("jitter", True))
        self.seed = int(r.get("seed", 0))
        self.leaf = int(r.get("leaf_tile", 8))
        self.background = np.asarray(scene.get("background", [0, 0, 0]), dtype=np.float64)
        self.film_transparent = bool(scene.get("film_transparent", False))
        amb = np.zeros(3)
        for light in scene.get("lights", []) or []:
            if light["type"] == "ambient":
                amb += np.asarray(light["color"], dtype=np.float64)
        self.ambient = amb
        self.steps = [self.object_step(o) for o in cscene.objects]

    def object_step(self, obj):
        """World step along rays for one object, from the tolerance.

        The step resolves the finest feature the object's density has: its texture grid cells
        (a quarter of a cell at tolerance 1e-3) and its soft edge band; it scales with
        sqrt(tolerance / 1e-3) since the midpoint rule's error is quadratic in the step."""
        scale = np.linalg.svd(obj.M[:3, :3], compute_uv=False)
        extent = float(np.min((obj.box[1] - obj.box[0]) * 1.0)) * float(scale.min())
        extent = extent if np.isfinite(extent) and extent > 0 else 1.0
        feat = extent / 32.0
        if obj.texture is not None:
            feat = min(feat, 0.5 * obj.texture.cell_size * float(scale.min()))
        if obj.edge > 0:
            feat = min(feat, extent / 64.0)
        h = feat * math.sqrt(self.tol / 1e-3)
        if self.max_step:
            h = min(h, float(self.max_step))
        return max(h, extent * 1e-6)


def _tile_rays(camera, tiles_x0, tiles_y0, leaf, spp, offsets):
    """Rays of a list of leaf tiles: for each tile its pixels (cropped) x samples.

    Returns ray arrays and, per tile, the start and count of its rays."""
    W, H = camera.width, camera.height
    ox, oy = np.meshgrid(np.arange(leaf), np.arange(leaf))
    ox, oy = ox.ravel(), oy.ravel()
    px = tiles_x0[:, None] + ox[None, :]
    py = tiles_y0[:, None] + oy[None, :]
    valid = (px < W) & (py < H)
    count = valid.sum(axis=1) * spp
    px, py = px[valid], py[valid]
    pix = py * W + px
    pix = np.repeat(pix, spp)
    sidx = np.tile(np.arange(spp), len(px))
    x = np.repeat(px, spp) + offsets[sidx, 0]
    y = np.repeat(py, spp) + offsets[sidx, 1]
    start = np.cumsum(count) - count
    return pix, sidx, x, y, start, count


def render_scene(scene, base_dir=None, progress=None, cancel=None, width=None, height=None):
    """Render a normalized scene description. See docs/architecture.md."""
    t_start = time.perf_counter()
    cam_spec = scene["camera"]
    camera = Camera(cam_spec, width, height)
    cscene = compile_scene(scene, base_dir)
    st = _Settings(scene, cscene, camera)
    stats = dict(rays=0, samples=0, interval_evals=0, cells_visited=0, cells_culled=0,
                 perturbations_pruned=0, leaves=0, terminated_rays=0)
    W, H = camera.width, camera.height
    npx = W * H
    rgb_acc = np.zeros((npx, 3))
    T_acc = np.zeros(npx)
    depth_acc = np.full(npx, np.inf)

    def check_cancel():
        if cancel is not None and cancel():
            raise RenderCancelled("render cancelled")

    check_cancel()
    leaves = subdivide(camera, cscene, leaf=st.leaf, stats=stats)
    check_cancel()
    offsets = _subpixel(st.spp)

    # tiles that hold leaves; leaves ordered by tile, then front to back
    leaf = st.leaf
    ntx = (W + leaf - 1) // leaf
    nl = len(leaves.x0)
    if nl:
        ltile = (leaves.y0 // leaf) * ntx + (leaves.x0 // leaf)
        order = np.lexsort((leaves.t0, ltile))
        ltile_sorted = ltile[order]
        tiles, tstart, tcount = np.unique(ltile_sorted, return_index=True, return_counts=True)
        rank_sorted = np.arange(nl) - np.repeat(tstart, tcount)
        rank = np.empty(nl, dtype=np.int64)
        rank[order] = rank_sorted
        tile_of_leaf = np.searchsorted(tiles, ltile)
        # pairs of each leaf
        pair_order = np.argsort(leaves.pair_cell, kind="stable")
    else:
        tiles = np.zeros(0, dtype=np.int64)
    per_tile = leaf * leaf * st.spp
    tiles_per_batch = max(1, RAYS_PER_BATCH // per_tile)
    nbatches = max(1, (len(tiles) + tiles_per_batch - 1) // tiles_per_batch)

    rays_done_mask = np.zeros(npx, dtype=bool)
    for bi in range(nbatches):
        check_cancel()
        btiles = tiles[bi * tiles_per_batch:(bi + 1) * tiles_per_batch]
        if len(btiles) == 0:
            break
        tx0 = (btiles % ntx) * leaf
        ty0 = (btiles // ntx) * leaf
        pix, sidx, x, y, rstart, rcount = _tile_rays(camera, tx0, ty0, leaf, st.spp, offsets)
        origins, dirs = camera.rays(x, y)
        dlen = np.linalg.norm(dirs, axis=1)
        n = len(pix)
        stats["rays"] += n
        jit = _hash_uniform(pix * st.spp + sidx, st.seed) if st.jitter else np.full(n, 0.5)
        film = zscan.Film(n, dlen)
        # leaves of this batch
        in_batch = np.isin(tile_of_leaf, np.arange(bi * tiles_per_batch,
                                                   bi * tiles_per_batch + len(btiles)))
        bleaves = np.nonzero(in_batch)[0]
        btile_local = tile_of_leaf[bleaves] - bi * tiles_per_batch
        # pairs and perturbations of the batch's leaves
        pmask = in_batch[leaves.pair_cell]
        bpairs = np.nonzero(pmask)[0]
        coeffs = {}
        for oi in np.unique(leaves.pair_obj[bpairs]):
            obj = cscene.objects[oi]
            tsel = np.isin(leaves.trip_pair, bpairs[leaves.pair_obj[bpairs] == oi])
            perts = np.unique(leaves.trip_pert[tsel]) if obj.npert else np.zeros(0, np.int64)
            coeffs[oi] = zscan.RayCoefficients(obj, origins, dirs, perts)
        max_rank = int(rank[bleaves].max()) + 1 if len(bleaves) else 0
        for w0 in range(0, max_rank, LEAVES_PER_WAVE):
            check_cancel()
            wl = bleaves[(rank[bleaves] >= w0) & (rank[bleaves] < w0 + LEAVES_PER_WAVE)]
            alive = ~film.done & (film.T > st.eps)
            if not np.any(alive):
                break
            wp = bpairs[np.isin(leaves.pair_cell[bpairs], wl)]
            pieces = []
            hits = []
            for oi in np.unique(leaves.pair_obj[wp]):
                obj = cscene.objects[oi]
                rc = coeffs[oi]
                opairs = wp[leaves.pair_obj[wp] == oi]
                cell = leaves.pair_cell[opairs]
                tl = tile_of_leaf[cell] - bi * tiles_per_batch
                cnt = rcount[tl]
                r = np.repeat(rstart[tl], cnt) + (np.arange(cnt.sum()) -
                                                  np.repeat(np.cumsum(cnt) - cnt, cnt))
                ta = np.repeat(leaves.t0[cell], cnt)
                tb = np.repeat(leaves.t1[cell], cnt)
                keep = alive[r]
                r, ta, tb = r[keep], ta[keep], tb[keep]
                ta = np.maximum(ta, rc.clip0[r])
                tb = np.minimum(tb, rc.clip1[r])
                ok = tb > ta
                r, ta, tb = r[ok], ta[ok], tb[ok]
                if len(r) == 0:
                    continue
                tm = rc.tm[r]
                sampled = obj.texture is not None and obj.kind == "volume"
                parts = zscan.refine(rc, obj, r, ta - tm, tb - tm, dlen, st.steps[oi], sampled,
                                     jit, stats)
                for (pr, u0, u1, shape, us) in parts:
                    t0 = u0 + rc.tm[pr]
                    t1 = u1 + rc.tm[pr]
                    if obj.kind == "surface":
                        hp = origins[pr] + t0[:, None] * dirs[pr]
                        tex = obj.texture_value(obj.to_object(hp)) if obj.texture else None
                        col = obj.color(tex if tex is not None else np.ones(len(pr))) \
                            if callable(obj.color) else np.broadcast_to(obj.color, (len(pr), 3))
                        hits.append((pr, t0, np.asarray(col, dtype=np.float64)))
                        continue
                    sigma, j = _volume_source(obj, st, pr, t0, t1, shape, us, rc, origins, dirs,
                                              stats)
                    pieces.append((pr, t0, t1, sigma, j))
            if pieces:
                pr = np.concatenate([p[0] for p in pieces])
                pa = np.concatenate([p[1] for p in pieces])
                pb = np.concatenate([p[2] for p in pieces])
                ps = np.concatenate([p[3] for p in pieces])
                pj = np.concatenate([p[4] for p in pieces])
            else:
                pr = np.zeros(0, np.int64)
                pa = pb = ps = np.zeros(0)
                pj = np.zeros((0, 3))
            if hits:
                hr = np.concatenate([h[0] for h in hits])
                ht = np.concatenate([h[1] for h in hits])
                hc = np.concatenate([h[2] for h in hits])
                film.composite(pr, pa, pb, ps, pj, hr, ht, hc)
            else:
                film.composite(pr, pa, pb, ps, pj)
        stats["terminated_rays"] += int(np.sum((film.T <= st.eps) & ~film.done))
        # accumulate into pixels
        np.add.at(rgb_acc, pix, film.rgb)
        np.add.at(T_acc, pix, film.T)
        np.minimum.at(depth_acc, pix, film.depth)
        rays_done_mask[pix] = True
        if progress is not None:
            progress((bi + 1) / nbatches)

    # pixels no leaf touched see straight through
    untouched = ~rays_done_mask
    T_acc[untouched] = st.spp
    rgb = rgb_acc / st.spp
    T = T_acc / st.spp
    if not st.film_transparent:
        rgb = rgb + T[:, None] * st.background
    alpha = 1.0 - T
    rgba = np.concatenate([rgb, alpha[:, None]], axis=1).reshape(H, W, 4).astype(np.float32)
    depth = np.where(np.isfinite(depth_acc), depth_acc, 1e10).reshape(H, W).astype(np.float32)
    stats["seconds"] = time.perf_counter() - t_start
    if progress is not None:
        progress(1.0)
    return RenderResult(rgba, depth, T.reshape(H, W).astype(np.float32), stats)


def _volume_source(obj, st, pr, t0, t1, shape, us, rc, origins, dirs, stats):
    """Extinction and source (per world length) of volume pieces.

    sigma = sigma0 s(F) tau(t); j = emission s tau + albedo(t) sigma S, with S the in-scattered
    radiance (ambient light here: uniform incident radiance, isotropic, unshadowed)."""
    m = len(pr)
    if us is None:
        dens = np.ones(m)
        tex = None
    else:
        pts_obj = rc.o[pr] + (us + rc.tm[pr])[:, None] * rc.d[pr]
        tex = obj.texture_value(pts_obj)
        stats["samples"] += m
        dens = np.ones(m) if shape is None else np.asarray(shape, dtype=np.float64)
        if tex is not None:
            dens = dens * obj.tau(tex.astype(np.float64))
    sigma = obj.sigma0 * dens
    if callable(obj.albedo):
        alb = obj.albedo(tex if tex is not None else np.ones(m))
    else:
        alb = np.broadcast_to(obj.albedo, (m, 3))
    j = obj.emission[None, :] * dens[:, None] + alb * (sigma[:, None] * st.ambient[None, :])
    return sigma, j
