"""Recursive object-space subdivision with perspective.

The view frustum is cut into cells: a square screen tile (pixels) times a depth range.  Each cell is
a convex hexahedron whose side faces pass through the eye, so every linear function's range over it
is attained at its eight corners.  For each object a cell may contain, F is bounded over the cell
by interval arithmetic on the principal-axes forms of its quadrics (exact squares, exact linear
ranges, R = max(Q, 0)^3 monotone); a cell where F > 0 for every object is culled, and a
perturbation whose support cannot reach a cell (max Q_i <= 0 there) is dropped for that cell and
all of its children.

Cells are processed breadth first, all cells of a level at once (numpy), and split either on the
screen (2 x 2) or in depth (2), whichever is larger in world units, until the tiles reach the leaf
size and the cells are about as deep as they are wide (voxels grow with depth, as in the seed).
Cells whose objects are all entirely inside are not split in depth: their content is known.
The root cells' first depth splits, which every cell deeper than wide takes, are made at once
before any bound (each level's numpy calls cost about a millisecond).
Depth ranges start at the near plane, so no cell crosses the eye plane.
"""

import math

import numpy as np

from .quadrics import transform


class Leaves:
    """Leaf cells: screen tiles x depth ranges, the objects in each, and their live perturbations.

    Arrays: x0, y0, x1, y1 (pixel rectangles, cropped to the image), t0, t1 (depth range);
    pair_cell, pair_obj, pair_lo, pair_hi (the objects each leaf may contain, with F's bounds over
    the leaf); trip_pair, trip_pert (the perturbations live in each pair)."""


ROOT_TILES = 256
ROOT_TRIPLES = 4096
ROOT_CELLS = 1024


def tile_owner(tx, ty, n):
    """The worker (of n) whose share leaf tile (tx, ty) is in: the tiles taken diagonally,
    (tx + ty) % n (a checkerboard for two).  Neighbouring tiles hold about the same work, so
    the shares even out where a cloud covers a few rows of tiles unevenly."""
    return (tx + ty) % n


def _in_share(x0, y0, size, leaf, share):
    """Whether cells (x0, y0, size) stay in worker share[0]'s share of share[1]: those wider
    than a leaf tile (their leaves may be anyone's) and the tiles tile_owner gives it."""
    return (size > leaf) | (tile_owner(x0 // leaf, y0 // leaf, share[1]) == share[0])


def _cell_world_lengths(camera, size, t0, t1):
    lateral = camera.lateral_size(size, 0.5 * (t0 + t1))
    return lateral, (t1 - t0)


def _depth_mid(camera, t0, t1):
    """Where cells [t0, t1] split in depth: at the geometric mean when the range is wide
    (perspective), else the middle."""
    geo = camera.perspective & (t1 > 1.5 * t0) & (t0 > 0)
    return np.where(geo, np.sqrt(np.maximum(t0 * t1, 0.0)), 0.5 * (t0 + t1))


def subdivide(camera, cscene, leaf=8, max_levels=48, stats=None, min_depth=0.0, cancel=None,
              share=None):
    """Leaf cells of the scene. min_depth: cells are not split in depth below this world length
    (the marched Z-scan steps through cells anyway); cancel() is polled once a level.
    share=(k, n): only the leaves of the leaf tiles tile_owner gives worker k of n (a worker
    process's share, parallel.py): a cell is dropped once it is one tile wide and another's
    (leaves are one tile wide, and a cell's leaves depend on it alone, so the shares' leaves
    are exactly the whole render's)."""
    W, H = camera.width, camera.height
    objs = cscene.objects
    stats = stats if stats is not None else {}
    empty = Leaves()
    for name in ("x0", "y0", "x1", "y1", "pair_cell", "pair_obj", "trip_pair", "trip_pert"):
        setattr(empty, name, np.zeros(0, dtype=np.int64))
    for name in ("t0", "t1", "pair_lo", "pair_hi"):
        setattr(empty, name, np.zeros(0))
    stats.setdefault("cells_visited", 0)
    stats.setdefault("cells_culled", 0)
    stats.setdefault("perturbations_pruned", 0)
    if not objs:
        return empty

    # depth range of the scene: the objects' boxes projected on the view axis
    corners = np.concatenate([o.world_corners() for o in objs])
    _, _, tc = camera.project(corners)
    t_lo = max(camera.near, float(tc.min()))
    t_hi = min(camera.far, float(tc.max()))
    if not t_hi > t_lo:
        return empty

    # root tiles: leaf * 2^k pixels, about 8 tiles across the larger dimension, or finer while
    # there are at most ROOT_TILES of them and ROOT_TRIPLES perturbation-cell pairs: each level
    # costs its numpy calls (about 1 ms) whatever its cells, and a root level of a few hundred
    # cells costs less than the levels it saves; with many perturbations the coarse levels'
    # pruning pays for itself (a worker's share of the 320x180 target cloud, 12 bulges: 15 root
    # tiles 6.98 ms, 240 5.60 ms; 1280x720 26.1 -> 19.3 ms; the cloud of 1000 bulges: 15 root
    # tiles 25.6 ms, 60 29.9 ms)
    def tiles(k):
        size = leaf << k
        return -(-W // size) * -(-H // size)
    npert = np.array([o.npert for o in objs])
    pair_limit = ROOT_TRIPLES / max(1, int(npert.sum()))     # root cells the pairs allow
    k = max(0, int(math.ceil(math.log2(max(W, H) / (leaf * 8.0)))))
    limit = min(ROOT_TILES, pair_limit)
    while k > 0 and tiles(k - 1) <= limit:
        k -= 1
    root = leaf * (1 << k)
    xs = np.arange(0, W, root)
    ys = np.arange(0, H, root)
    gx, gy = np.meshgrid(xs, ys)
    x0 = gx.ravel().astype(np.int64)
    y0 = gy.ravel().astype(np.int64)
    size = np.full(x0.shape, root, dtype=np.int64)
    t0 = np.full(x0.shape, t_lo)
    t1 = np.full(x0.shape, t_hi)
    dlevel = np.zeros(len(x0), dtype=np.int64)
    # the root cells' first depth splits at once: a cell deeper than wide (and than min_depth)
    # is split in depth at the next level unless it is culled or all its objects fill it, so
    # such splits are made before any bound is computed while the cells number at most
    # ROOT_CELLS and ROOT_TRIPLES perturbation-cell pairs (each level costs about 1 ms of numpy
    # calls: the wispy shell's share went through 5 levels of 120 to 346 cells).  A culled
    # cell's slices are culled in their turn; a filled one's slices are leaves the march merges
    # again along depth (_marched_volumes).  Counted over the whole render's root cells, not a
    # worker's share of them, so that the shares' cells stay exactly the whole render's: the
    # budget is twice that, each of two workers' half
    cap = 2 * min(ROOT_CELLS, pair_limit)
    while True:
        lateral, depth = _cell_world_lengths(camera, size, t0, t1)
        want = depth > np.maximum(lateral, min_depth)
        nw = int(want.sum())
        if nw == 0 or len(x0) + nw > cap:
            break
        nch = np.where(want, 2, 1)
        parent = np.repeat(np.arange(len(x0)), nch)
        second = np.zeros(len(parent), dtype=bool)
        second[1:] = parent[1:] == parent[:-1]
        pt0, pt1 = t0[parent], t1[parent]
        mid = _depth_mid(camera, pt0, pt1)
        split = want[parent]
        t0 = np.where(split & second, mid, pt0)
        t1 = np.where(split & ~second, mid, pt1)
        x0, y0, size = x0[parent], y0[parent], size[parent]
        dlevel = dlevel[parent] + split
    if share is not None:
        mine = _in_share(x0, y0, size, leaf, share)
        x0, y0, size, t0, t1, dlevel = x0[mine], y0[mine], size[mine], t0[mine], t1[mine], \
            dlevel[mine]
    C = len(x0)
    # pairs: every object in every root cell; triples: every perturbation of each pair
    pair_cell = np.repeat(np.arange(C), len(objs))
    pair_obj = np.tile(np.arange(len(objs)), C)
    trip_pair = np.repeat(np.arange(len(pair_cell)), npert[pair_obj])
    cnt = npert[pair_obj]
    trip_pert = np.arange(len(trip_pair)) - np.repeat(np.cumsum(cnt) - cnt, cnt)

    cam_to_obj = [o.Minv @ camera.camera_to_world for o in objs]
    edge = np.array([o.edge for o in objs])
    leaves = []
    for level in range(max_levels):
        C = len(x0)
        if C == 0:
            break
        if cancel is not None:
            cancel()
        x1 = np.minimum(x0 + size, W)
        y1 = np.minimum(y0 + size, H)
        cc = camera.cell_corners(x0, y0, x1, y1, t0, t1)           # (C, 8, 3) camera space
        stats["cells_visited"] += C
        P = len(pair_cell)
        lo = np.zeros(P)
        hi = np.zeros(P)
        alive = np.ones(P, dtype=bool)
        for oi, o in enumerate(objs):
            sel = np.nonzero(pair_obj == oi)[0]
            if len(sel) == 0:
                continue
            M = cam_to_obj[oi]
            co = transform(cc[pair_cell[sel]], M[:3, :3], M[:3, 3])   # (n, 8, 3) object space
            cmin = co.min(axis=1)
            cmax = co.max(axis=1)
            outside = np.any((cmax < o.box[0]) | (cmin > o.box[1]), axis=1)
            blo, bhi = o.forms.cell_range(lambda: co, index=np.zeros(len(sel), dtype=np.int64),
                                          box=(cmin, cmax))
            lo[sel], hi[sel] = blo, bhi
            alive[sel] &= ~outside
            if o.npert:
                local = np.full(P, -1, dtype=np.int64)
                local[sel] = np.arange(len(sel))
                tsel = np.nonzero(local[trip_pair] >= 0)[0]
                if len(tsel):
                    # a cell whose box misses a perturbation's support box holds none of it:
                    # such triples die without the exact bound (which, being conservative, may
                    # keep some of them); the others cost that bound
                    slo, shi, _ = o._support_boxes()
                    tc, tk = local[trip_pair[tsel]], trip_pert[tsel]
                    # axis by axis on the survivors (one-column gathers; most fail on the first)
                    at = np.arange(len(tsel))
                    for ax in range(3):
                        ok = (cmax[:, ax][tc] >= slo[:, ax][tk]) & (cmin[:, ax][tc] <= shi[:, ax][tk])
                        tc, tk, at = tc[ok], tk[ok], at[ok]
                    dead = np.zeros(len(trip_pair), dtype=bool)
                    dead[tsel] = True
                    tsel = tsel[at]
                    if len(tsel):
                        tcell = local[trip_pair[tsel]]
                        qlo, qhi = o.pforms.cell_range(lambda: co[tcell], index=trip_pert[tsel],
                                                       box=(cmin[tcell], cmax[tcell]))
                        f = o.amp[trip_pert[tsel]]
                        r_lo = np.maximum(qlo, 0.0) ** 3
                        r_hi = np.maximum(qhi, 0.0) ** 3
                        c_lo = np.where(f >= 0, f * r_lo, f * r_hi)
                        c_hi = np.where(f >= 0, f * r_hi, f * r_lo)
                        tp = trip_pair[tsel]
                        lo += np.bincount(tp, weights=c_lo, minlength=P)
                        hi += np.bincount(tp, weights=c_hi, minlength=P)
                        dead[tsel] = qhi <= 0
                    stats["perturbations_pruned"] += int(dead.sum())
                    trip_pair, trip_pert = trip_pair[~dead], trip_pert[~dead]
        alive &= lo <= 0
        # drop dead pairs (and their triples)
        newidx = np.cumsum(alive) - 1
        tkeep = alive[trip_pair]
        trip_pair, trip_pert = newidx[trip_pair[tkeep]], trip_pert[tkeep]
        pair_cell, pair_obj = pair_cell[alive], pair_obj[alive]
        lo, hi = lo[alive], hi[alive]
        live_cell = np.bincount(pair_cell, minlength=C) > 0
        stats["cells_culled"] += int(C - live_cell.sum())

        # split decisions
        full_pair = hi <= -edge[pair_obj]
        all_full = np.bincount(pair_cell, weights=(~full_pair).astype(float), minlength=C) == 0
        lateral, depth = _cell_world_lengths(camera, size, t0, t1)
        can_depth = (dlevel < 40) & ~all_full
        wants_depth = can_depth & (depth > np.maximum(lateral, min_depth))
        split_screen = live_cell & (size > leaf) & ((lateral >= depth) | ~wants_depth)
        split_depth = live_cell & ~split_screen & wants_depth
        is_leaf = live_cell & ~split_screen & ~split_depth
        if level == max_levels - 1:
            is_leaf = live_cell
            split_screen[:] = False
            split_depth[:] = False

        # emit leaves
        if np.any(is_leaf):
            lc = np.nonzero(is_leaf)[0]
            lmap = np.full(C, -1, dtype=np.int64)
            lmap[lc] = np.arange(len(lc))
            pm = lmap[pair_cell] >= 0
            pidx = np.full(len(pair_cell), -1, dtype=np.int64)
            pidx[pm] = np.arange(pm.sum())
            tm = pm[trip_pair]
            leaves.append(dict(
                x0=x0[lc], y0=y0[lc], x1=x1[lc], y1=y1[lc], t0=t0[lc], t1=t1[lc],
                size=size[lc],
                pair_cell=lmap[pair_cell[pm]], pair_obj=pair_obj[pm],
                pair_lo=lo[pm], pair_hi=hi[pm],
                trip_pair=pidx[trip_pair[tm]], trip_pert=trip_pert[tm]))

        # children
        nch = np.where(split_screen, 4, np.where(split_depth, 2, 0))
        if nch.sum() == 0:
            break
        parent = np.repeat(np.arange(C), nch)
        which = np.arange(len(parent)) - np.repeat(np.cumsum(nch) - nch, nch)
        ss = split_screen[parent]
        half = size[parent] // 2
        cx0 = x0[parent] + np.where(ss, (which % 2) * half, 0)
        cy0 = y0[parent] + np.where(ss, (which // 2) * half, 0)
        csize = np.where(ss, half, size[parent])
        pt0, pt1 = t0[parent], t1[parent]
        mid = _depth_mid(camera, pt0, pt1)
        ct0 = np.where(ss, pt0, np.where(which == 0, pt0, mid))
        ct1 = np.where(ss, pt1, np.where(which == 0, mid, pt1))
        cdl = dlevel[parent] + np.where(ss, 0, 1)
        inside = (cx0 < W) & (cy0 < H)
        if share is not None:
            inside &= _in_share(cx0, cy0, csize, leaf, share)
        child_ids = np.full(len(parent), -1, dtype=np.int64)
        child_ids[inside] = np.arange(inside.sum())
        parent, which = parent[inside], which[inside]
        x0, y0, size, t0, t1, dlevel = cx0[inside], cy0[inside], csize[inside], ct0[inside], \
            ct1[inside], cdl[inside]
        # replicate pairs and triples into the children
        nc = len(parent)
        cstart = np.searchsorted(parent, np.arange(C))          # first child of each parent
        ccount = np.bincount(parent, minlength=C)
        pc_count = ccount[pair_cell]
        new_pair_src = np.repeat(np.arange(len(pair_cell)), pc_count)
        offs = np.arange(len(new_pair_src)) - np.repeat(np.cumsum(pc_count) - pc_count, pc_count)
        new_pair_cell = cstart[pair_cell[new_pair_src]] + offs
        # triples: each triple of pair p goes to every copy of p
        # copies of pair p occupy a contiguous block starting at pstart[p]
        pstart = np.cumsum(pc_count) - pc_count
        tr_count = pc_count[trip_pair]
        new_trip_src = np.repeat(np.arange(len(trip_pair)), tr_count)
        toffs = np.arange(len(new_trip_src)) - np.repeat(np.cumsum(tr_count) - tr_count, tr_count)
        new_trip_pair = pstart[trip_pair[new_trip_src]] + toffs
        new_trip_pert = trip_pert[new_trip_src]
        pair_cell, pair_obj = new_pair_cell, pair_obj[new_pair_src]
        trip_pair, trip_pert = new_trip_pair, new_trip_pert
        assert len(pair_cell) == 0 or pair_cell.max() < nc

    if not leaves:
        return empty
    out = Leaves()
    offs_c = 0
    offs_p = 0
    acc = {k: [] for k in leaves[0]}
    for L in leaves:
        for k, v in L.items():
            if k == "pair_cell":
                v = v + offs_c
            elif k == "trip_pair":
                v = v + offs_p
            acc[k].append(v)
        offs_c += len(L["x0"])
        offs_p += len(L["pair_cell"])
    for k, v in acc.items():
        setattr(out, k, np.concatenate(v))
    stats["leaves"] = len(out.x0)
    return out
