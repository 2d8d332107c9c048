"""render_scene: the seed's pipeline, from a normalized scene description to image arrays.

1. compile the objects (objects.py), the camera (camera.py), the lights' transmittance
   (lighting.py) and the atmosphere (atmosphere.py);
2. recursive object-space subdivision with perspective (subdivision.py): leaf cells, each with the
   objects it may contain and their live perturbations;
3. per batch of screen tiles: opaque surfaces' first hits, then the Z-scan of the volumes front to
   back (zscan.py), either
   * exact: when every volume is homogeneous with a hard edge and the light is ambient, F is
     refined along each ray and every piece is integrated in closed form; or
   * marched: otherwise, each ray steps through its leaf cells at the step the tolerance asks for,
     evaluating F only in cells that are not entirely inside, with boundary crossings of hard edges
     located inside each step; rays whose transmittance fell below epsilon stop.
"""

import math
import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait

import numpy as np

from .atmosphere import Atmosphere
from .camera import Camera
from .errors import RenderCancelled
from .indexing import ranges
from .lighting import TAU_CAP, volume_clusters
from .objects import compile_scene
from .subdivision import subdivide, tile_owner
from . import adaptive, brightness, parallel, quadrics as qd, softedge, zscan
from .allocator import reuse_freed_memory
from .blas import single_threaded_blas

SUPPORTED_LIGHTS = {"ambient", "sun", "point"}
BATCH_COUNTERS = ("rays", "samples", "interval_evals", "terminated_rays", "zero_samples", "pad_samples",
                  "spans_skipped", "exact_shadow_rays", "long_passes")
RAYS_PER_BATCH = 16384
PERT_COST = 16.0               # live perturbations that cost a sample as much as the rest of it
LEAVES_PER_WAVE = 2
STEPS_PER_PASS = 8
AUTO_LEAF_ADAPTIVE = 32         # render.leaf_tile "auto" where adaptive pixels trace (_Settings)
SHORT_PASS_ROWS = 2048          # rays whose steps end early get a half pass from this many
SKIP_MIN_PERTURBATIONS = 32     # live perturbations per ray from which empty spans are skipped
TAIL_PASSES = 4                 # a ray's passes before its passes get TAIL_WIDTH times longer
TAIL_WIDTH = 4
EXACT_MARCH_STEP = 1.0          # textured media's exact shadow rays: steps of this x the grid's along
#: ... x sqrt(tolerance / this) below it (the grid's spacing refines no further there), down to
#: a quarter of it
EXACT_MARCH_TOL = 4e-4
ENTRY_EXACT_CELLS = 1.0         # hard edges: lookups whose columns' entries differ by more: exact
#: below this render tolerance untextured media take exact shadow rays where the light grids'
#: lookups spread (the grids stop refining at light tolerance 0.01, and err about 0.2 % on the
#: cloud of 1000 bulges before that: see _build_rig)
FINE_EXACT_TOL = 4e-3
#: ... textured media below this one (their shadow rays are marched, several times the cost):
#: the grids' lateral interpolation of a texture's shadows left the demo cumulus 0.070 % off an
#: all-exact reference at tolerances 3e-4 and 1e-4 (see _build_rig)
FINE_EXACT_TOL_TEXTURED = 2e-3
#: ... and a lookup takes one where its columns' transmittances spread by more than this x the
#: render tolerance (weighted as LightRig's exact_spread; it never loosens that): the spread is
#: about as much as the interpolation can err by.  The side-lit sphere of sigma 20 at tolerance
#: 3e-4: 2.19x it with 30, 0.91x with 10, 0.83x with 3; of sigma 200 (dense: its shadows' edges
#: are sharper than a cell) 2.61x / 1.18x / 0.81x with 10 / 3 / 1 (at 1e-3 1.13x / 0.87x /
#: 0.47x), the storm cloud 0.36x / 0.24x with 3 / 1; the cloud of 1000 bulges, whose many
#: shadows' edges the grid's cells blur, 0.95x / 1.10x with 3 at 3e-4 / 1e-4, 0.67x / 0.60x
#: with 1 (6.0 -> 7.7 s, 14.7 -> 18.7 s), the target cloud 0.12x / 0.11x either way (0.6 -> 0.9
#: s, 1.5 -> 1.9 s with 1 instead of 10)
FINE_EXACT_SPREAD = 1.0
#: ... this x in a textured medium not dense at the grid's scale: its shadow rays are marched, at
#: several times the cost of the line integrals (the camera inside the demo cloud 17.9 -> 26.6
#: s at tolerance 1e-3 with 3 instead, for 0.16 -> 0.12x its tolerance)
FINE_EXACT_SPREAD_TEXTURED = 10.0
PERT_STEP_DIV = 12.0            # camera steps: at most this fraction of the perturbations' size
#: an untextured medium is a cloud of puffs when at least this fraction of its perturbations are
#: puffs of their own (objects.puff_fraction; the benchmark's cloud of 1000 bulges, merged into
#: one medium: 0.09): its steps are sized by the puffs' radius, its shadows take exact rays
PUFF_FRACTION = 0.25
#: an untextured medium whose soft band is thinner than a light-grid cell across takes exact
#: shadow rays where lookups spread when its shadow rays would carry at most this many
#: perturbations on average (objects.perturbations_per_chord toward the sun: 60 sharp lumps 11,
#: the benchmark's 100 bulges 11, its 1000 bulges 32 -- whose exact rays would cost 1.9x its
#: render at tolerance 0.01)
SHARP_EXACT_PERTS = 24
ENTRY_SUBSAMPLES = 4            # light samples in the step a hard-edged medium is entered in
ENTRY_MIN_TAU = 0.05            # ... where that step's inside part holds this optical depth
TAU_STEP_GROWTH = 2.5           # tau_step's growth from tolerance 0.003 to 0.01 (_Settings)
#: the render setting (private: set by render_scene, never in a scene file) that holds the
#: brightness Q of a dim image whose tolerance it holds (_for_brightness, _Settings.dim)
HELD_Q = "_held_brightness_q"
SHADOW_EDGE_SUBSTEPS = 16       # light samples across a step a hard shadow's edge crosses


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
        self.tol = float(r.get("tolerance", 1e-3))
        # a ray stops below epsilon, or below the tolerance where that is smaller: what the rays
        # leave out is at most epsilon of the light behind them, which a finer tolerance cannot
        # take (the target cloud at tolerance 1e-4 erred 1.41x it with epsilon 1e-3 against a
        # reference stopping at 1e-6, 0.23x with 1e-4; at 3e-4 0.51x, 0.23x with 7.5e-5)
        self.eps = min(float(r.get("transmittance_epsilon", 1e-3)), self.tol)
        self.max_step = r.get("max_step")
        self.jitter = bool(r.get("jitter", True))
        self.seed = int(r.get("seed", 0))
        self.multiple_scattering = r.get("multiple_scattering")
        self.parallel = r.get("parallel", "auto")
        self.adaptive_pixels = bool(r.get("adaptive_pixels", True))
        # adaptive pixels (adaptive.py) where the render can take them: one ray a pixel at a
        # loose tolerance, no opaque surfaces (a thin one between lattice pixels would be lost)
        self.adaptive_ok = (self.adaptive_pixels and self.tol >= adaptive.MIN_TOLERANCE
                            and self.spp == 1 and not cscene.surfaces)
        # leaf tiles: "auto" takes AUTO_LEAF_ADAPTIVE pixels where the rays are adaptive pixels'
        # and 16 where every pixel is traced.  A lattice of a third of the pixels leaves the
        # rays fewer and the cells' and passes' costs, per leaf and per call, more of the time:
        # 32-pixel tiles ran the benchmark's scenes 3-21 % faster at tolerances 0.02-0.2 (the
        # target cloud 320x180 at 0.1 / 0.2: 0.93x / 0.97x, paired medians of 40 in worker
        # processes; 1280x720 0.91x at 0.1; the cloud of 1000 bulges 0.79x-0.94x), errors the
        # same to 0.03 %; with every pixel traced (0.01) they cost up to 18 % more (the wider
        # tiles at the clouds' edges trace more empty pixels)
        lt = r.get("leaf_tile", "auto")
        self.leaf = (AUTO_LEAF_ADAPTIVE if self.adaptive_ok else 16) if lt == "auto" else int(lt)
        # the tolerance was held against a dim image (render_scene's pre-pass measured its
        # brightness Q above brightness.Q_MAX: _for_brightness sets this private setting)
        self.dim = r.get(HELD_Q) is not None
        self.background = np.asarray(scene.get("background", [0, 0, 0]), dtype=np.float64)
        self.film_transparent = bool(scene.get("film_transparent", False))
        lights = scene.get("lights", []) or []
        self.ambient = np.zeros(3)
        self.lit = False            # lights other than plain ambient: the source varies in space
        for light in lights:
            if light["type"] == "ambient" and not light.get("occlusion"):
                self.ambient += np.asarray(light["color"], dtype=np.float64)
            else:
                self.lit = True
        for o in cscene.objects:
            _average_fine_texture(o, self.object_step(o, textured=False))
        self.steps = [self.object_step(o) for o in cscene.objects]
        # lit media: at most this optical depth per step, applied per cell from the extinction
        # the cell can hold (the light's decay across a step is integrated as an exponential at
        # the rate between neighbouring samples, _sample_object; what is left grows with the
        # step's optical depth: 0.4 at tolerance 1e-3 kept the dense slab of
        # tests/test_render_lighting.py within 0.5 % up to sigma 2000)
        # and at most 2 up to tolerance 0.1 (growing as sqrt(tol / 0.1) beyond): across a step
        # holding more, the light's decay is more than one exponential follows (a dense sphere
        # lit from the side, tests/test_render_lighting.py, erred 12.5 % at tolerance 0.1 with
        # 4 a step, 2.2 % with 2); at the loosest tolerances the cap would only cost (it made
        # the sigma0 4 target 1.46x slower at tolerance 0.5, its error 2.6 % of the 50 % allowed).
        # Since the decay's exponent follows its curvature too and a shadow's edge is found
        # between samples wherever their light falls by half, that is TAU_STEP_GROWTH times as
        # much from tolerance 0.01 on (1x at 0.003 and finer, geometric in between): the dense
        # target (sigma0 200) 23 % faster at 0.01, 0.41 -> 0.46 % error; the side-lit spheres'
        # hardest case, the hard-edged sigma 200 one, 0.31 -> 0.54 % at 0.01 (1.05 % with 4x);
        # 3x made the dense target another 7 % faster but the sigma0 64 one err 0.81 % (0.49 %
        # with 2.5x, 0.28 % with 1x: the step the medium starts in, its extinction rising
        # more steeply than the linear ramp decay_factor_ramp models)
        grow = TAU_STEP_GROWTH ** min(max(math.log(self.tol / 0.003) / math.log(0.01 / 0.003),
                                          0.0), 1.0)
        self.tau_step = (grow * min(0.4 * math.sqrt(self.tol / 1e-3),
                                    2.0 * math.sqrt(max(self.tol, 0.1) / 0.1))
                         if self.lit else None)

    def object_step(self, obj, textured=True):
        """World step along rays for one object, from the tolerance (textured False: as if it
        had no texture).

        The step resolves the finest feature the object's density has: its texture grid cells
        (0.18 of a cell at tolerance 1e-3 on a full-contrast checkerboard, the hard-case suite's
        calibration; longer on smoother textures) and the light's variation (a 64th of the
        object); it scales with sqrt(tolerance / 1e-3), the midpoint rule's error being
        quadratic in it.  Not the soft edge's band: it is integrated over each step
        (softedge.pass_mean, exact where F is a quadratic along the ray), the steps where F is
        not that (small steep bulges) cut into sub-steps (_refine_soft_edge).  In lit media the
        step is also capped per cell by the optical depth it may hold (``tau_step``, see
        _marched_volumes)."""
        scale = np.linalg.svd(obj.M[:3, :3], compute_uv=False)
        ext = (obj.box[1] - obj.box[0]) * float(scale.min())
        extent = float(np.min(ext))
        extent = extent if np.isfinite(extent) and extent > 0 else 1.0
        feat = extent / 32.0
        if obj.texture is not None and textured:
            feat = min(feat, 0.18 * obj.texture.cell_size * float(scale.min())
                       * _texture_smoothness(obj.texture))
        if obj.edge > 0 or self.lit:
            feat = min(feat, extent / 64.0)
        # and a PERT_STEP_DIV-th of its perturbations' typical size: the light varies across
        # each bulge's shadow (the cloud of 1000 bulges, radii 0.23-0.54: steps 0.77x its 64th,
        # at tolerance 3e-4 / 1e-4 0.96x / 0.94x -> 0.67x / 0.60x; its time at 0.01 +15 %; the
        # benchmark's other clouds' bulges are large enough to leave their steps as they were);
        # in a cloud of puffs (PUFF_FRACTION), of the puffs' own radius (60 puffs of radius
        # 0.25-0.4 at tolerance 3e-3 / 1e-3 / 3e-4: 0.92x / 1.14x / 0.92x its tolerance with
        # steps by the bulges' supports, 0.69x / 0.59x / 0.91x by every bulge's feature size,
        # puff or not, 0.37x / 0.47x / 0.72x by the puffs')
        # -- of the features that matter: one too thin to hold an optical depth of the
        # tolerance (2 w sigma0 times the texture's largest factor, w its half-width) moves the
        # image by less than that, and its light by less still.  One bulge 1e-4 thin, 0.5 x 0.5
        # across, set a 40 x 30 image's steps to 8e-6: 7.8 M samples instead of 4.6 k, 3 s
        # instead of 0.05 s
        thick = obj.sigma0 * _texture_max(obj) * float(scale.max())
        least = self.tol / (2.0 * thick) if np.isfinite(thick) and thick > 0 else 0.0
        feat = min(feat, obj.perturbation_size(_puffy(obj), least) * float(scale.min())
                   / PERT_STEP_DIV)
        h = feat * math.sqrt(self.tol / 1e-3)
        if self.max_step:
            h = min(h, float(self.max_step))
        # at most 1e5 steps across the object's smallest extent, whatever max_step asks (a
        # 12 x 7 image of steps of 1e-6 of it did not finish in 30 s)
        return max(h, extent * 1e-5)


def _average_fine_texture(obj, h):
    """A repeating texture whose period is under an eighth of the steps the volume takes
    without it (world h): each step spans eight periods or more, so what a ray integrates is
    the texture's mean, which the volume takes as a constant factor (of its density, and its
    albedo ramp's mean weighted by the density) in place of the texture.  A noise frequency of
    2.2e8 had set steps of 1e-10 world units: a 12 x 7 image did not finish in 30 s."""
    tex = obj.texture
    if tex is None or obj.kind != "volume" or tex.wrap != "repeat":
        return
    scale = float(np.linalg.svd(obj.M[:3, :3], compute_uv=False).max())
    with np.errstate(over="ignore", divide="ignore"):
        period = float(np.max(np.asarray(tex.shape, dtype=np.float64) / np.abs(tex.scale))) * scale
    if not period <= h / 8.0:
        return
    g = np.asarray(tex.grid, dtype=np.float64).ravel()
    f = 1.0 - g if obj.inverse else g
    if callable(obj.albedo):
        w = float(f.sum())
        obj.albedo = (obj.albedo(g) * f[:, None]).sum(axis=0) / w if w > 0 else \
            obj.albedo(np.array([g.mean()]))[0]
    obj.sigma0 *= float(f.mean())
    obj.texture = None
    obj.inverse = False


def _percentile(a, q):
    """np.percentile(a, q) (its default, linear interpolation) by one partition: several times
    faster on the texture grids sized arrays it is used for (no float64 copy, no NaN scan)."""
    a = np.asarray(a).ravel()
    x = q / 100.0 * (a.size - 1)
    lo = int(math.floor(x))
    hi = min(lo + 1, a.size - 1)
    p = np.partition(a, [lo, hi] if hi != lo else lo)
    return float(p[lo] + (x - lo) * (p[hi] - p[lo]))


def _texture_smoothness(tex):
    """How much longer than on a full-contrast checkerboard the texture's steps may be.

    The midpoint rule errs by h^2 f''/24 per step; on the grid, f'' is the second difference per
    cell^2, which is 2 at most (a 0/1 checkerboard, the calibration case).  The step grows as
    sqrt(2 / q) with q the 99th percentile of the grid's |second differences|, within [1, 5]."""
    cached = tex.derived.get("smoothness")
    if cached is None:
        g = np.asarray(tex.grid, dtype=np.float32)
        q = 0.0
        for ax in range(g.ndim):
            if g.shape[ax] >= 3:
                d2 = np.abs(np.roll(g, 1, ax) - 2 * g + np.roll(g, -1, ax))
                q = max(q, _percentile(d2, 99))
        cached = float(np.clip(math.sqrt(2.0 / max(q, 1e-6)), 1.0, 5.0))
        tex.derived["smoothness"] = cached
    return cached


def _texture_max(obj):
    """The largest factor an object's texture puts on its density (1 without a texture)."""
    if obj.texture is None:
        return 1.0
    lo_t, hi_t = obj.texture.value_range
    return (1.0 - lo_t) if obj.inverse else hi_t


def _texture_mean(obj):
    """The mean factor an object's texture puts on its density (1 without a texture)."""
    if obj.texture is None:
        return 1.0
    d = obj.texture.derived
    if "mean" not in d:
        d["mean"] = float(np.mean(obj.texture.grid, dtype=np.float64))
    return (1.0 - d["mean"]) if obj.inverse else d["mean"]


def _puffy(obj):
    """Whether an untextured volume is a cloud of puffs (PUFF_FRACTION of its perturbations)."""
    return obj.texture is None and obj.puff_fraction() >= PUFF_FRACTION


def _sharp_shadows(obj, h_across, dirs, costly=False):
    """Whether an untextured soft-edged volume casts shadows sharper than the light grid resolves
    and can afford exact shadow rays: its band thinner than a grid cell across (h_across) and
    lines along every direction in dirs (toward the lights) carrying at most SHARP_EXACT_PERTS
    perturbations on average (fewer perturbations than that: no need to count), however many
    with costly."""
    if obj.texture is not None or obj.edge <= 0:
        return False
    if not costly and obj.npert > SHARP_EXACT_PERTS and any(
            obj.perturbations_per_chord(d) > SHARP_EXACT_PERTS for d in dirs):
        return False
    return obj.band_thickness() < h_across


def _shadow_feature(volumes):
    """The finest texture cell (world units) of the volumes whose texture is optically thick at
    that scale (sigma0 x largest texture factor x cell >= 1): their shadows are as sharp as the
    texture, and the light grids must resolve it.  None if there is none."""
    feat = None
    for o in volumes:
        if o.texture is None:
            continue
        cell = o.texture.cell_size * float(np.linalg.svd(o.M[:3, :3], compute_uv=False).min())
        if o.sigma0 * _texture_max(o) * cell >= 1.0:
            feat = cell if feat is None else min(feat, cell)
    return feat


def _meets_box(obj, origins, dirs):
    """Which rays meet the object's box ahead of their origin (undecidable cases count as
    meeting): against the world box around it where that is finite (no transform of the rays;
    a looser box only keeps a few more rays)."""
    lo, hi = obj.world_box()
    if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
        tn, tf = qd.box_span(origins, dirs, lo, hi)
    else:
        tn, tf = _object_box_span(obj, origins, dirs)
    return ~((tf < tn) | (tf < 0))


def _object_box_span(obj, origins, dirs):
    """Parameter range of world rays inside the object's own (object-space) box."""
    return qd.box_span(obj.to_object(origins), qd.transform(dirs, obj.Minv[:3, :3]), *obj.box)


# objects with more bulges than this bound their light-grid columns by their box: solving every
# column against every bulge would cost more than the samples it saves
SPAN_MAX_BULGES = 48


class _VolumeDensity:
    """The light grids' density: the scene's extinction at world points (sigma_world), and
    along(origins, dirs, t_lo, t_hi) -> zscan.LineSigma, the same along the grids' columns
    from each column's own quadric coefficients (lighting._line_sigma)."""

    def __init__(self, cscene):
        self.cscene = cscene

    def __call__(self, points):
        return self.cscene.sigma_world(points)

    def along(self, origins, dirs, t_lo, t_hi):
        return zscan.LineSigma(self.cscene.volumes, origins, dirs, t_lo, t_hi)


def _medium_span(objs):
    """span(origins, dirs) -> (t_lo, t_hi): a parameter range of each line holding every point
    where one of objs has F <= 0 within its bounds (clip box, base quadric's chord, bulges'
    chords, as the Z-scan's hull), the light grids sampling the density only there."""
    def span(origins, dirs):
        lo = np.full(len(origins), np.inf)
        hi = np.full(len(origins), -np.inf)
        for obj in objs:
            bulges = np.nonzero(obj.amp < 0)[0] if obj.npert else np.zeros(0, np.int64)
            if len(bulges) > SPAN_MAX_BULGES:
                a, b = _object_box_span(obj, origins, dirs)
            else:
                rc = zscan.RayCoefficients(obj, origins, dirs, bulges, hull_only=True)
                a, b = rc.clip0, rc.clip1
            ok = b >= a
            lo = np.where(ok, np.minimum(lo, a), lo)
            hi = np.where(ok, np.maximum(hi, b), hi)
        return lo, hi
    return span


def _tile_pixels(tiles_x0, tiles_y0, leaf, W, H):
    """(px, py, valid) (tiles, leaf * leaf): every pixel of each leaf tile, row-major within
    the tile, and whether it lies in the image (tiles are cropped at its right and bottom)."""
    ox, oy = np.meshgrid(np.arange(leaf), np.arange(leaf))
    px = tiles_x0[:, None] + ox.ravel()[None, :]
    py = tiles_y0[:, None] + oy.ravel()[None, :]
    return px, py, (px < W) & (py < H)


def _tile_rays(camera, tiles_x0, tiles_y0, leaf, spp, offsets, keep=None):
    """Rays of a list of leaf tiles: for each tile its pixels (cropped) x samples; keep
    (optional, (tiles, leaf * leaf) bool, row-major within the tile): only those pixels.

    Returns ray arrays and, per tile, the start and count of its rays."""
    W, H = camera.width, camera.height
    px, py, valid = _tile_pixels(tiles_x0, tiles_y0, leaf, W, H)
    if keep is not None:
        valid &= keep
    count = valid.sum(axis=1) * spp
    px, py = px[valid], py[valid]
    pix = py * W + px
    pix = np.repeat(pix, spp)
    sidx = np.tile(np.arange(spp), len(px))
    x = np.repeat(px, spp) + offsets[sidx, 0]
    y = np.repeat(py, spp) + offsets[sidx, 1]
    start = np.cumsum(count) - count
    return pix, sidx, x, y, start, count


def _segment_rays(cell, tile_of_leaf, rstart, rcount):
    """(ray, cell) items: every ray of each cell's tile."""
    tl = tile_of_leaf[cell]
    cnt = rcount[tl]
    return ranges(rstart[tl], rstart[tl] + cnt), np.repeat(np.arange(len(cell)), cnt)


def _batches(ntiles, ltile, leaf_work, rays_per_tile, max_tiles, parts, every_tile, owned=None):
    """The tiles to render and their batches: (tiles (sorted), batch of each, cuts), batch b
    holding tiles[cuts[b]:cuts[b + 1]].

    Tiles without leaves are rendered only when every_tile (an atmosphere or an occluder lies
    along their rays); otherwise the background shows through them untouched.  A batch holds at most
    max_tiles tiles, and the estimated work (each leaf's pixels x depth / step, plus a few steps
    per ray) is cut into at least ``parts`` runs of equal work, so the render threads finish
    together: cut at fixed tile counts, the one or two batches holding a small cloud carried
    unequal shares of it (0.166 and 0.26 s of CPU for the dense target at 320x180)."""
    work = np.bincount(ltile, weights=leaf_work, minlength=ntiles)
    if every_tile:
        tiles = np.arange(ntiles) if owned is None else np.flatnonzero(owned)
    else:
        tiles = np.unique(ltile)
    n = len(tiles)
    w = work[tiles] + 4.0 * rays_per_tile
    parts = max(1, min(parts, n))
    cum = np.cumsum(w)
    # the share of the work each tile's middle falls in, then runs of at most max_tiles
    total = max(cum[-1] if n else 1.0, 1e-300)
    share = np.minimum((parts * (cum - 0.5 * w) / total).astype(np.int64), parts - 1)
    start = np.searchsorted(share, share)            # first tile of each tile's share
    key = share * (n + 1) + (np.arange(n) - start) // max_tiles
    new = np.ones(n, dtype=bool)
    new[1:] = key[1:] != key[:-1]
    batch_of = np.cumsum(new) - 1
    cuts = np.append(np.nonzero(new)[0], n)          # [0] without tiles
    return tiles, batch_of, cuts


class _Output:
    """The image the batches are gathered into (each batch's pixels, or its samples' sums
    when there are several a pixel)."""

    def __init__(self, st, camera):
        self.st = st
        self.W, self.H = camera.width, camera.height
        npx = self.W * self.H
        self.one = st.spp == 1
        if self.one:
            # one ray per pixel: each pixel is written once, straight into the float32 outputs
            # (pixels no batch renders see the background: alpha 0, T 1, depth 1e10)
            self.rgba = np.empty((npx, 4), dtype=np.float32)
            # one broadcast of the whole pixel (two strided column fills took 2x as long)
            self.rgba[:] = np.append(np.zeros(3) if st.film_transparent else st.background, 0.0)
            self.T = np.ones(npx, dtype=np.float32)
            self.depth = np.full(npx, 1e10, dtype=np.float32)
        else:
            self.rgb_acc = np.zeros((npx, 3))
            self.T_acc = np.zeros(npx)
            self.depth_acc = np.full(npx, np.inf)
            self.processed = np.zeros(npx, dtype=bool)

    def gather(self, res, stats):
        """One batch's (pix, rgb, T, depth, counters) into the image (None: an empty batch);
        its counters added to stats."""
        if res is None:
            return
        pix, rgb_b, T_b, d_b, bstats = res
        if self.one:
            # a batch's pixels are distinct and no other batch has them
            self.rgba[pix, :3] = rgb_b
            self.rgba[pix, 3] = 1.0 - T_b
            self.T[pix] = T_b
            self.depth[pix] = np.where(np.isfinite(d_b), d_b, 1e10)
        else:
            self.processed[pix] = True
            np.add.at(self.rgb_acc, pix, rgb_b)
            np.add.at(self.T_acc, pix, T_b)
            np.minimum.at(self.depth_acc, pix, d_b)
        for k, v in bstats.items():
            stats[k] += v

    def images(self):
        """(rgba (H, W, 4), depth (H, W), T (H, W)), float32."""
        st, W, H = self.st, self.W, self.H
        if self.one:
            rgba, T, depth = self.rgba, self.T, self.depth
        else:
            T_acc, rgb_acc = self.T_acc, self.rgb_acc
            T_acc[~self.processed] = st.spp        # tiles with nothing in them
            if not st.film_transparent:
                rgb_acc[~self.processed] = st.spp * st.background
            rgb = rgb_acc / st.spp
            T = T_acc / st.spp
            rgba = np.concatenate([rgb, (1.0 - T)[:, None]], axis=1).astype(np.float32)
            T = T.astype(np.float32)
            depth = np.where(np.isfinite(self.depth_acc), self.depth_acc, 1e10).astype(np.float32)
        return rgba.reshape(H, W, 4), depth.reshape(H, W), T.reshape(H, W)


class _Renderer:
    def __init__(self, scene, base_dir, progress, cancel, width, height, occluder_depth):
        self.t_start = time.perf_counter()
        self.camera = Camera(scene["camera"], width, height)
        self.cscene = compile_scene(scene, base_dir)
        self.st = _Settings(scene, self.cscene, self.camera)
        self.progress = progress
        self.cancel = cancel
        self._stop = threading.Event()
        self._owner = threading.get_ident()       # the thread that polls cancel()
        self._local = threading.local()
        self._lock = threading.Lock()
        self._stats = dict(rays=0, samples=0, interval_evals=0, cells_visited=0, cells_culled=0,
                           perturbations_pruned=0, leaves=0, terminated_rays=0, zero_samples=0, pad_samples=0, spans_skipped=0,
                           long_passes=0,
                           exact_shadow_rays=0,
                           mode="")
        r = scene.get("render", {}) or {}
        self.threads = int(r.get("threads", 0) or 0) or min(4, os.cpu_count() or 1)
        self.atm = Atmosphere(scene.get("atmosphere"))
        self.occluder = None
        if occluder_depth is not None:
            occ = np.asarray(occluder_depth, dtype=np.float64)
            if occ.shape != (self.camera.height, self.camera.width):
                raise ValueError(f"occluder_depth must have shape {(self.camera.height, self.camera.width)}, "
                                 f"got {occ.shape}")
            self.occluder = np.where(np.isfinite(occ) & (occ > 0), occ, np.inf).ravel()
        self.volumes = [o for o in self.cscene.objects if o.kind == "volume"]
        # the volumes whose shadows' edges _shadow_edges looks for inside the others (an
        # untextured one's optical depth along a line is integrated, not marched)
        self.edge_casters = [o for o in self.volumes if o.texture is None]
        self.hard_edged = any(o.edge == 0 and o.sigma0 > 0 for o in self.volumes)
        self.rig = None
        self._rig_args = None
        self._rig_job = None
        need_rig = self.st.lit or any(o.kind == "surface" and o.shading == "phong"
                                      for o in self.cscene.objects)
        if need_rig:
            # light grids over the volumes: for volume samples they hold opaque surfaces too
            # (surfaces shadow clouds); surfaces are shaded with a grid of the volumes alone,
            # their shadows from opaque objects being traced exactly (_surface_visibility)
            box = self.cscene.world_box(("volume",))
            q = {"tolerance": max(self.st.tol, 1e-3) * 10.0,
                 "multiple_scattering": self.st.multiple_scattering, "threads": self.threads}
            feat = _shadow_feature(self.volumes)
            if feat is not None:
                # a medium whose texture casts sharp shadows: the grids resolve the texture and,
                # below tolerance 0.01, may grow past the default 6e6 nodes to do so: 6e6 (0.01 /
                # tol)^1.6, up to 8x (4.8e7 nodes, 20 bytes each with the lookup tables).  The
                # storm cloud at tolerance 0.003 erred 0.51 % with (0.01 / tol)^0.6 (2.1x) and
                # 0.24 % with 6.2x (bench: peak RSS 0.87 GB)
                q["shadow_feature"] = feat
                q["light_grid_nodes"] = 6e6 * min(8.0, max(1.0, 0.01 / max(self.st.tol, 1e-12)) ** 1.6)
            if self.hard_edged:
                # a hard surface the light enters through: where it grazes the surface the entry
                # tables' entry, interpolated between columns, can be off by more than a cell
                # next to it (a side-lit hard-edged sphere of sigma 20 erred 1.1 % at tolerance
                # 0.01 so, 0.3 % with those lookups on exact shadow rays; soft-edged media stay
                # within the tolerance without: the dense target cloud 0.33 % at 0.01, where
                # the flag cost it 10 % more time for 0.21 %)
                q["entry_exact_cells"] = ENTRY_EXACT_CELLS
            dens = _VolumeDensity(self.cscene) if self.volumes else None
            # volumes far apart take light grids of their own (lighting.volume_clusters)
            clusters = volume_clusters([o.world_box() for o in self.volumes], q) \
                if self.volumes else None
            # built by _build_rig while run() subdivides
            self._rig_args = (scene.get("lights", []), dens, box, q, clusters)
        self.adaptive_steps = True
        # adaptive pixels (adaptive.py): a lattice of pixels first, the rest where it disagrees
        st = self.st
        self.adaptive = adaptive.theta(st.tol) if st.adaptive_ok and st.leaf >= 4 else None
        self.exact = not self.st.lit and all(o.texture is None and o.edge == 0 for o in self.volumes)
        self.stats["mode"] = "exact" if self.exact else "marched"

    @property
    def stats(self):
        """The current batch's counters in a worker thread, the render's otherwise."""
        return getattr(self._local, "stats", None) or self._stats

    def check_cancel(self):
        """Raise RenderCancelled once cancel() said so (polled by the calling thread; the worker
        threads see the flag it sets)."""
        if self._stop.is_set():
            raise RenderCancelled("render cancelled")
        if threading.get_ident() == self._owner and self.cancel is not None and self.cancel():
            self._stop.set()
            raise RenderCancelled("render cancelled")

    def _build_rig(self, share=None):
        """The light grids (in a worker thread: cancelled through self._stop; share: a worker
        process's part of their build, LightRig)."""
        from .lighting import LightRig, marched_optical_depth
        lights, dens, box, q, clusters = self._rig_args
        stop = self._stop.is_set
        # opaque objects outside the volumes' box shadow them too: each grid column's light is
        # traced back from the box toward the light (own counters: the grids build beside the
        # render's threads)
        occluder = (lambda o, d, dist: self._occluded(o, d, dist, stats={"samples": 0,
                                                                       "interval_evals": 0})) \
            if self.cscene.surfaces else None
        self.rig = LightRig(lights, dens, box, q,
                            opaque=self.cscene.opaque_world if self.cscene.surfaces else None,
                            cancel=stop, span=_medium_span(self.cscene.objects), occluder=occluder,
                            share=share, clusters=clusters)
        # whether a medium is dense is decided at the grid's coarsest spacing (that of light
        # tolerance 0.25 and above): at its own, a finer tolerance's finer grid would turn the
        # exact rays off where its cells still cannot follow the terminator (the sigma 20
        # side-lit sphere erred 0.55 % at tolerance 0.0015 so, 0.3 % at 0.003)
        h_along = self.rig.h_along
        if self.volumes:
            h_along = max([h_along] + [s[2] for s in self.rig.spacings(dict(q, tolerance=1.0))])
        # Below FINE_EXACT_TOL any medium's grid is the error's floor: it refines no further
        # (light tolerance 0.01 and 6e6 nodes), and the target cloud rendered at tolerances 1e-3,
        # 3e-4 and 1e-4 erred 0.048, 0.047 and 0.048 % against a reference with exact shadow rays
        # (itself within 2e-5 of brute force on its crop; the grid-only reference 0.15 % off it;
        # with them 0.048, 0.015, 0.014 % when they started below 1e-3); the cloud of 1000
        # bulges, whose grid errs sooner, 0.30 / 0.15 % at 3e-3 / 1e-3 (0.20 / 0.082 % with
        # them, 3x / 2x the time: each of its shadow rays carries its 1000 perturbations; the
        # target 0.079 / 0.050 -> 0.026 / 0.021 %, +18 %).  Textured media from
        # FINE_EXACT_TOL_TEXTURED down: their shadow rays are marched (in steps that shrink below
        # EXACT_MARCH_TOL) and a texture spreads most lookups' columns, so they cost more; but
        # the grid's lateral interpolation of a texture's shadows is a floor of its own: against
        # all-exact references (within 7e-5 of brute force on their crops) the fog scene erred
        # 0.132 % at tolerance 1e-3 on the grid alone, 0.021 % so (1.1 -> 2.4 s at 320x180), the
        # demo cumulus 0.070 / 0.070 % at 3e-4 / 1e-4, 0.008 / 0.003 % so (0.8 -> 4.1 s, 1.1 ->
        # 9.9 s), the camera inside it 0.033 -> 0.016 % at 1e-3 (1.3 -> 22 s); the textured
        # side-lit sphere of sigma 4 3.35x its tolerance of 3e-4 on the grid alone, 0.48x so
        textured = any(o.texture is not None for o in self.volumes)
        fine = self.st.tol < (FINE_EXACT_TOL_TEXTURED if textured else FINE_EXACT_TOL)
        dense = bool(self.volumes) and \
            max(o.sigma0 * _texture_mean(o) for o in self.volumes) * h_along >= 1.0
        # A cloud of separate puffs (objects.puff_fraction): each puff's surface is sharper than a
        # grid cell, and so are the shadows the puffs cast on one another, which the grid blurs
        # across a cell laterally (finer entry tables did nothing for it): its lookups whose
        # columns spread take exact shadow rays too, from the loosest tolerance on.  60 puffs
        # of radius 0.18-0.3 / 0.25-0.4 / 0.3-0.5 (0.67 / 0.47 / 0.27 of them puffs; steps sized
        # by their radius, tests/test_render_lighting.py's brute force): 1.44x / 1.29x / 1.31x
        # their tolerance of 0.03 on the grid alone, 1.66x / 1.78x / 1.80x at 0.01; 0.48x /
        # 0.52x / 0.47x and 0.35x / 0.47x / 0.50x so
        puffy = any(_puffy(o) for o in self.volumes)
        # Likewise a medium whose soft band is thinner than a grid cell (lumps of sharp surface,
        # bulges merged into one medium but few of them puffs): where one lump's shadow falls on
        # another's lit face the grid reads light or shadow a cell off, a few pixels far too dark
        # or bright (96 % of the squared error in a tenth of the pixels).  60 bulges of radius
        # 0.4-0.6: 1.48x / 2.33x their tolerance of 0.03 / 0.01 on the grid alone, 0.73x / 0.70x
        # so.  Where its shadow rays are cheap (_sharp_shadows): the cloud of 1000 bulges (as
        # sharp, 32 perturbations a chord) would take 0.59 instead of 0.31 s at tolerance 0.01,
        # within its tolerance either way over its sky (0.68x, 0.29x).  Not over black: in a
        # dim image (the tolerance held against its brightness) the grid's error weighs Q times
        # more against the image's mean, and the finer tolerance the image is rendered at does
        # not refine the grid enough (the cloud of 1000 bulges over black at tolerance 0.01,
        # held at 0.006: 2.10 % on the grid, 0.84 % with exact rays, 0.51 -> 0.93 s; at 0.03
        # 4.55 -> 2.60 %, 0.42 -> 0.67 s; bench/dim_images.py): there a sharp medium takes them
        # whatever they cost
        dirs = self.rig.shadow_directions()
        sharp = bool(dirs) and any(_sharp_shadows(o, self.rig.h_across, dirs, costly=self.st.dim)
                                   for o in self.volumes)
        if fine:
            self.rig.exact_spread = min(self.rig.exact_spread, self.st.tol * (
                FINE_EXACT_SPREAD_TEXTURED if textured and not dense else FINE_EXACT_SPREAD))
        if self.volumes and (dense or self.hard_edged or fine or puffy or sharp):
            # a medium dense at the light grid's scale (a cell holds an optical depth of 1 or
            # more along the light, a textured one on average): its terminator and its
            # self-shadows' edges are sharper than the grid resolves, so the lookups the
            # light's silhouette crosses take the optical depth along their shadow rays:
            # exactly where every medium integrates exactly along lines (untextured), else
            # marched near the point and read from the grid beyond (the side-lit textured
            # sphere of sigma 200 at tolerance 0.01: 1.73 % with the grid alone, 0.18 %).  The
            # texture's mean, not its largest value, decides: the demo cumulus (sigma0 10,
            # 0.71 on average, 1.41 at most) meets the tolerance without them, at twice the
            # time with them.  A hard-edged medium too, however thin: its surface puts a kink
            # in the grids' optical depth that trilinear interpolation follows only to first
            # order (the side-lit sphere of sigma 4: 1.42 % at tolerance 0.01 on the grid
            # alone, 0.80 % so).  Opaque objects (which the grids hold as media of no
            # transmittance) are traced exactly along the shadow rays too
            vols = self.volumes
            h_march = EXACT_MARCH_STEP * self.rig.h_along * min(
                1.0, max(0.25, math.sqrt(self.st.tol / EXACT_MARCH_TOL)))

            def through_volumes(points, dirs, dist, rest=None):
                if textured:
                    # no line integral for a texture: marched near the point, the grid beyond
                    n = len(points)
                    t_hi = np.asarray(dist, dtype=np.float64)
                    rcs = [(o, zscan.RayCoefficients(o, points, dirs, np.arange(o.npert),
                                                     t_lo=np.zeros(n), t_hi=t_hi)) for o in vols]

                    def steps_tau(i, edges):
                        return sum(zscan.step_optical_depths(o, rc, i, edges) for o, rc in rcs)
                    return marched_optical_depth(steps_tau, points, dirs, dist, h_march,
                                                 self.rig.bounds, rest)
                return sum(zscan.line_optical_depth(o, points, dirs, dist, tol=self.st.tol)
                           for o in vols)

            def exact(points, dirs, dist, rest=None):
                tau = through_volumes(points, dirs, dist, rest)
                if self.cscene.surfaces:
                    tau[self._occluded(points, dirs, dist)] = TAU_CAP
                return tau
            self.rig.exact = exact
        self.rig_surfaces = self.rig
        if self.cscene.surfaces and self.volumes:
            # surfaces see the volumes through a grid of their own (their shadows from opaque
            # objects are traced exactly, _surface_visibility): a dense volume's shadow's edge
            # takes exact shadow rays too
            self.rig_surfaces = LightRig(lights, dens, box, q, cancel=stop,
                                         span=_medium_span(self.volumes), share=share,
                                         clusters=clusters)
            if self.rig.exact is not None:
                self.rig_surfaces.exact = through_volumes
                self.rig_surfaces.exact_spread = min(self.rig_surfaces.exact_spread,
                                                     self.rig.exact_spread)

    # ------------------------------------------------------------------------------------------
    def run(self):
        """The whole render in this process: cells, light grids, every batch; the result."""
        rig_pool = ThreadPoolExecutor(1) if self._rig_args is not None else None
        try:
            # the light grids are built while the cells are subdivided and the first rays start
            # (a batch waits for them where it first needs light: _light_rig)
            t0 = time.perf_counter()
            if rig_pool is not None:
                self._rig_job = rig_pool.submit(self._build_rig)
            self._plan(self._subdivide(), self.threads if self.threads > 1 else 1)
            t1 = time.perf_counter()
            out = _Output(self.st, self.camera)
            self._run_batches(out)
            # (the light grids' build, beside the cells and batches: light_build_seconds)
            self._stats["phase_seconds"] = {"setup": t0 - self.t_start, "cells": t1 - t0,
                                            "batches": time.perf_counter() - t1}
            return self.finish(out)
        except BaseException:
            self._stop.set()            # the grids stop at their next poll
            raise
        finally:
            if rig_pool is not None:
                rig_pool.shutdown(wait=True)

    def run_shard(self, k, n, emit, exchange=None):
        """A worker process's share of a render split n ways (parallel.py): the leaf tiles
        subdivision.tile_owner gives it (a checkerboard for two: the shares' work evens out).
        The worker builds the light grids (with exchange(part) -> every worker's part, in worker
        order: the columns of its n-th of each grid's samples, trading them with the others;
        without, all of each grid), then the cells of its tiles alone (subdivision.py's share) and
        batches of its tiles; emit(bi, nb, result) for each.  Returns the render's counters
        other than the batches' own, with where its time went (phase_seconds: its setup -- the
        scene compiled --, the light grids' build with the trades, its cells, its batches, one
        after the other; cpu: its process's CPU time over them)."""
        t0, c0 = time.perf_counter(), time.process_time()
        if self._rig_args is not None:
            self._build_rig(None if exchange is None else (k, n, exchange))
            self._rig_job = Future()           # built: _light_rig finds it done
            self._rig_job.set_result(None)
        t1 = time.perf_counter()
        self._plan(self._subdivide(share=(k, n)), 1, share=(k, n))
        t2 = time.perf_counter()
        for bi in range(self.nb):
            emit(bi, self.nb, self._batch(bi))
        t3 = time.perf_counter()
        stats = {key: v for key, v in self._stats.items() if key not in BATCH_COUNTERS}
        stats["phase_seconds"] = {"setup": t0 - self.t_start, "light": t1 - t0, "cells": t2 - t1,
                                  "batches": t3 - t2, "cpu": time.process_time() - c0}
        stats["share_of_cells"] = True           # its counts of cells are its share's
        if self._rig_job is not None:
            stats.update(self.rig.stats)
        return stats

    def _subdivide(self, share=None):
        """The leaf cells (subdivision.py; share: a worker's tiles), cancel() polled
        before, during and after."""
        st = self.st
        self.check_cancel()
        # the marched Z-scan steps through its cells: splitting them finer than a few steps
        # costs more than the empty space it would skip
        min_depth = 0.0 if self.exact or not self.volumes else \
            2.0 * min(st.steps[o.index] for o in self.volumes)
        leaves = subdivide(self.camera, self.cscene, leaf=st.leaf, stats=self.stats,
                           min_depth=min_depth, cancel=self.check_cancel, share=share)
        self.check_cancel()
        return leaves

    def _light_rig(self):
        """The light grids, once built (waited for; cancel polled meanwhile by the calling
        thread)."""
        job = self._rig_job
        while not job.done():
            wait([job], timeout=0.1)
            self.check_cancel()
        job.result()                   # the build's exception, if it raised
        return self.rig

    def _plan(self, leaves, parts, share=None):
        """The batches of tiles the rays go in (cut into at least `parts` runs of equal
        estimated work) and the per-leaf tables the batches read."""
        cam, st = self.camera, self.st
        W, H = cam.width, cam.height
        leaf = st.leaf
        ntx = (W + leaf - 1) // leaf
        nty = (H + leaf - 1) // leaf
        self.leaves = leaves
        nl = len(leaves.x0)
        if nl:
            ltile = (leaves.y0 // leaf) * ntx + (leaves.x0 // leaf)
        else:
            ltile = np.zeros(0, dtype=np.int64)
        # tiles without cells see the background straight through (the outputs are prefilled
        # with it, or filled at the end with several rays a pixel), unless the atmosphere has
        # something to add along their rays or an occluder ends them: then every tile is rendered
        tile_empty = self.atm.active or self.occluder is not None
        per_tile = leaf * leaf * st.spp
        if nl:
            area = (leaves.x1 - leaves.x0) * (leaves.y1 - leaves.y0)
            h = max(min(st.steps, default=1.0), 1e-12)
            # a sample costs more the more perturbations are live where it is (F sums them)
            live = np.bincount(leaves.pair_cell[leaves.trip_pair], minlength=nl)
            leaf_work = area * (leaves.t1 - leaves.t0) * (st.spp / h) * (1.0 + live / PERT_COST)
        else:
            leaf_work = np.zeros(0)
        owned = None
        if share is not None:
            ty, tx = np.divmod(np.arange(ntx * nty), ntx)
            owned = tile_owner(tx, ty, share[1]) == share[0]
        # adaptive pixels trace a third of a tile's pixels and then the few between that
        # disagree: a batch holds twice the tiles for about as many rays a round; tiles that
        # small features cover trace every pixel
        rays_tile = per_tile if self.adaptive is None else max(1, per_tile // 2)
        self.small_tiles = None if self.adaptive is None else \
            adaptive.small_feature_tiles(cam, self.cscene.objects, leaf, ntx, nty)
        tiles, batch_of, cuts = _batches(ntx * nty, ltile, leaf_work, per_tile,
                                         max(1, RAYS_PER_BATCH // rays_tile), parts, tile_empty,
                                         owned)
        nb = len(cuts) - 1
        # each leaf's tile as a position in its batch's tile list (a batch's rays are its
        # tiles' rays, tile by tile)
        slot = np.zeros(ntx * nty, dtype=np.int64)
        slot[tiles] = np.arange(len(tiles)) - cuts[batch_of]
        self.tile_of_leaf = slot[ltile]
        leaf_batch = batch_of[np.searchsorted(tiles, ltile)] if nl else ltile
        order = np.argsort(leaf_batch, kind="stable")
        pair_order = np.argsort(leaves.pair_cell, kind="stable")
        self.trip_order = np.argsort(leaves.trip_pair, kind="stable")
        self.tstart = np.searchsorted(leaves.trip_pair[self.trip_order],
                                      np.arange(len(leaves.pair_cell) + 1))
        self.nb = nb
        self._bplan = dict(
            tiles=tiles, cuts=cuts, order=order, ntx=ntx, tile_empty=tile_empty,
            offsets=_subpixel(st.spp), pair_order=pair_order,
            pstart=np.searchsorted(leaves.pair_cell[pair_order], np.arange(nl + 1)),
            bstart=np.searchsorted(leaf_batch[order], np.arange(nb)),
            bend=np.searchsorted(leaf_batch[order], np.arange(nb), side="right"))

    def _batch(self, bi):
        """Render batch bi; returns (pix, rgb, T, depth, stats) or None (nothing in it)."""
        p = self._bplan
        self._local.stats = {k: 0 for k in BATCH_COUNTERS}
        try:
            self.check_cancel()
            b_tiles = p["tiles"][p["cuts"][bi]:p["cuts"][bi + 1]]
            bleaves = np.sort(p["order"][p["bstart"][bi]:p["bend"][bi]])
            if len(bleaves) == 0 and not p["tile_empty"]:
                return None
            args = (b_tiles, bleaves, p["ntx"], p["offsets"], p["pair_order"], p["pstart"])
            if self.adaptive is not None:
                return self._adaptive_batch(args) + (self._local.stats,)
            film, pix = self._render_batch(*args)
            return pix, film.rgb, film.T, film.depth, self._local.stats
        finally:
            self._local.stats = None

    def _run_batches(self, out):
        nb = self.nb
        done = 0
        if self.threads <= 1 or nb == 1:
            for bi in range(nb):
                out.gather(self._batch(bi), self._stats)
                done += 1
                if self.progress is not None:
                    self.progress(done / nb)
            return
        # numpy releases the GIL in its loops: batches run side by side in threads; the
        # calling thread polls cancel() and reports progress
        with ThreadPoolExecutor(self.threads) as pool:
            pending = {pool.submit(self._batch, bi) for bi in range(nb)}
            try:
                while pending:
                    fin, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
                    self.check_cancel()
                    for f in fin:
                        out.gather(f.result(), self._stats)
                        done += 1
                    if fin and self.progress is not None:
                        self.progress(done / nb)
            except BaseException:
                self._stop.set()
                for f in pending:
                    f.cancel()
                raise

    def finish(self, out, stats=None, mode="threads"):
        """The result from the gathered batches; stats: the render's other counters when they
        were counted elsewhere (worker processes), else this renderer's."""
        if stats is not None:
            self._stats.update(stats)
        elif self._rig_job is not None:
            self._stats.update(self._light_rig().stats)
        self._stats["seconds"] = time.perf_counter() - self.t_start
        self._stats["threads"] = self.threads
        self._stats["parallel"] = mode
        if self.progress is not None:
            self.progress(1.0)
        rgba, depth, T = out.images()
        return RenderResult(rgba, depth, T, self._stats)

    def _adaptive_batch(self, args):
        """(pix, rgb, T, depth) of a batch's tiles from the lattice's rays and those of the
        pixels where it disagrees, the others its neighbours' mean (adaptive.py)."""
        b_tiles, ntx = args[0], args[2]
        leaf, W, H = self.st.leaf, self.camera.width, self.camera.height
        tx0 = (b_tiles % ntx) * leaf
        ty0 = (b_tiles // ntx) * leaf
        nt = len(b_tiles)
        V = np.zeros((5, nt * leaf * leaf))             # r, g, b, T, depth

        def put(film, pix):
            px, py = pix % W, pix // W
            slot = np.searchsorted(b_tiles, (py // leaf) * ntx + px // leaf)
            at = slot * (leaf * leaf) + (py % leaf) * leaf + px % leaf
            V[:3, at] = film.rgb.T
            V[3, at] = film.T
            V[4, at] = film.depth
        lat = adaptive.lattice(tx0, ty0, leaf, W, H)
        px, py, valid = _tile_pixels(tx0, ty0, leaf, W, H)
        full = self.small_tiles[b_tiles]
        lat[full] = valid[full]
        valid = valid.ravel()
        pix = (py * W + px).ravel()[valid]
        guide = None
        if self.occluder is not None:
            # the occluder's depth of every pixel is known before its ray: its edges guide
            guide = np.full(V.shape[1], np.inf)
            guide[valid] = self.occluder[pix]
        put(*self._render_batch(*args, keep=lat))
        trace = adaptive.refine_and_fill(V, lat, tx0, ty0, leaf, W, H, self.adaptive, guide,
                                         full)
        if trace.any():
            put(*self._render_batch(*args, keep=trace))
        v = V[:, valid]
        return pix, v[:3].T, v[3], v[4]

    def _render_batch(self, b_tiles, bleaves, ntx, offsets, pair_order, pstart, keep=None):
        """The rays of one batch of tiles through surfaces, volumes, atmosphere, background
        (keep: only those pixels of the tiles, _tile_rays)."""
        cam, st, leaves, leaf = self.camera, self.st, self.leaves, self.st.leaf
        tx0 = (b_tiles % ntx) * leaf
        ty0 = (b_tiles // ntx) * leaf
        pix, sidx, x, y, rstart, rcount = _tile_rays(cam, tx0, ty0, leaf, st.spp, offsets, keep)
        origins, dirs = cam.rays(x, y)
        n = len(pix)
        self.stats["rays"] += n
        jit = _hash_uniform(pix * st.spp + sidx, st.seed) if st.jitter else np.full(n, 0.5)
        film = zscan.Film(origins, dirs, self.atm)
        t_stop = np.full(n, cam.far)
        if self.occluder is not None:
            t_stop = np.minimum(t_stop, self.occluder[pix])
        bpairs = pair_order[ranges(pstart[bleaves], pstart[bleaves + 1])]
        ctx = dict(origins=origins, dirs=dirs, dlen=film.dlen, jit=jit, rstart=rstart,
                   rcount=rcount, film=film)
        hits = self._surface_hits(ctx, bpairs, t_stop)
        if hits is not None:
            t_stop = np.minimum(t_stop, hits[0])
        ctx["t_stop"] = t_stop
        vpairs = bpairs[np.isin(leaves.pair_obj[bpairs], [o.index for o in self.volumes])] \
            if self.volumes else bpairs[:0]
        if len(vpairs):
            if self.exact:
                self._exact_volumes(ctx, bleaves, vpairs)
            else:
                self._marched_volumes(ctx, bleaves, vpairs)
        if hits is not None:
            hr = np.nonzero(np.isfinite(hits[0]) & (hits[0] <= t_stop))[0]
            film.composite(np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0),
                           np.zeros((0, 3)), hr, hits[0][hr], hits[1][hr])
        if self.occluder is not None:
            occ = np.nonzero(np.isfinite(t_stop) & (t_stop < cam.far) & ~film.done)[0]
            film.gap_to(occ, t_stop[occ])
            film.done[occ] = True          # what lies behind is the host renderer's
        self.stats["terminated_rays"] += int(np.sum((film.T <= st.eps) & ~film.done))
        self.stats["exact_shadow_rays"] += ctx.get("light_cache", {}).get("exact_shadow_rays", 0)
        film.finish(cam.far, st.background, st.film_transparent)
        return film, pix

    # ------------------------------------------------------------------------------------------
    def _coefficients(self, ctx, pairs, oi):
        """Ray coefficients of object oi for the rays of a batch, with its live perturbations."""
        obj = self.cscene.objects[oi]
        L = self.leaves
        op = pairs[L.pair_obj[pairs] == oi]
        if obj.npert:
            tsel = self.trip_order[ranges(self.tstart[op], self.tstart[op + 1])]
            perts = np.unique(L.trip_pert[tsel])
        else:
            perts = np.zeros(0, np.int64)
        # only the rays of the tiles where the object has cells
        tl = np.unique(self.tile_of_leaf[L.pair_cell[op]])
        if len(perts) <= 48 or len(tl) < 2:
            rows = ranges(ctx["rstart"][tl], ctx["rstart"][tl] + ctx["rcount"][tl])
            # only the rays that meet the object's box (a tile's cells hold it somewhere in the
            # tile's frustum, not on every ray)
            rows = rows[_meets_box(obj, ctx["origins"][rows], ctx["dirs"][rows])]
            live = None
            if len(perts):
                # each ray only the batch's perturbations live in its own tile's cells: one live
                # elsewhere in the batch would widen the ray's hull, move its steps and make the
                # image depend on how the rays are batched (on the thread count)
                ntile = len(ctx["rstart"])
                in_tile = np.zeros((ntile, len(perts)), dtype=bool)
                in_tile[self.tile_of_leaf[L.pair_cell[L.trip_pair[tsel]]],
                        np.searchsorted(perts, L.trip_pert[tsel])] = True
                live = in_tile[np.repeat(np.arange(ntile), ctx["rcount"])]
            return zscan.RayCoefficients(obj, ctx["origins"], ctx["dirs"], perts, rows=rows,
                                         live=live)
        # many perturbations: each tile's rays get only the perturbations live in its cells
        ttile = self.tile_of_leaf[L.pair_cell[L.trip_pair[tsel]]]
        tpert = L.trip_pert[tsel]
        key = np.unique(ttile * (obj.npert + 1) + tpert)
        kt, kp = key // (obj.npert + 1), key % (obj.npert + 1)
        parts = []
        for t in tl:
            rows = np.arange(ctx["rstart"][t], ctx["rstart"][t] + ctx["rcount"][t])
            sel = kp[np.searchsorted(kt, t):np.searchsorted(kt, t, side="right")]
            parts.append((rows, zscan.RayCoefficients(obj, ctx["origins"][rows],
                                                      ctx["dirs"][rows], sel)))
        return zscan.RayCoefficients.assemble(len(ctx["origins"]), parts)

    def _items(self, ctx, pairs, t_stop=None):
        L = self.leaves
        cell = L.pair_cell[pairs]
        r, k = _segment_rays(cell, self.tile_of_leaf, ctx["rstart"], ctx["rcount"])
        ta, tb = L.t0[cell][k], L.t1[cell][k]
        if t_stop is not None:
            tb = np.minimum(tb, t_stop[r])
        return r, ta, tb

    def _refined(self, ctx, obj, rc, pairs, t_stop, alive=None):
        """Along-ray refinement of one object over its cells ``pairs`` on the batch's rays
        (those ``alive``), clipped to its bounds and to t_stop: pieces, or None if none."""
        r, ta, tb = self._items(ctx, pairs, t_stop)
        if alive is not None:
            keep = alive[r]
            r, ta, tb = r[keep], ta[keep], tb[keep]
        ta = np.maximum(ta, rc.clip0[r])
        tb = np.minimum(tb, rc.clip1[r])
        ok = tb > ta
        r, ta, tb = r[ok], ta[ok], tb[ok]
        if len(r) == 0:
            return None
        return zscan.refine(rc, obj, r, ta - rc.tm[r], tb - rc.tm[r], ctx["dlen"],
                            self.st.steps[obj.index], False, ctx["jit"], self.stats)

    def _surface_hits(self, ctx, bpairs, t_stop):
        """First opaque hit (depth, radiance) per ray of the batch, or None without surfaces."""
        L = self.leaves
        surf = [o for o in self.cscene.surfaces]
        if not surf:
            return None
        n = len(ctx["origins"])
        best_t = np.full(n, np.inf)
        best_c = np.zeros((n, 3))
        for obj in surf:
            pairs = bpairs[L.pair_obj[bpairs] == obj.index]
            if len(pairs) == 0:
                continue
            rc = self._coefficients(ctx, pairs, obj.index)
            parts = self._refined(ctx, obj, rc, pairs, t_stop)
            if parts is None:
                continue
            th = np.full(n, np.inf)
            for (pr, u0, _u1, _s, _us) in parts:
                np.minimum.at(th, pr, u0 + rc.tm[pr])
            hit = np.nonzero(th < best_t)[0]
            if len(hit) == 0:
                continue
            pw = ctx["origins"][hit] + th[hit, None] * ctx["dirs"][hit]
            po = obj.to_object(pw)
            tex = obj.texture_value(po)
            tval = tex.astype(np.float64) if tex is not None else np.ones(len(hit))
            col = obj.color(tval) if callable(obj.color) else np.broadcast_to(obj.color, (len(hit), 3))
            if obj.shading == "phong" and self._rig_job is not None:
                g = obj.gradient(po)
                nw = g @ obj.Minv[:3, :3]          # outward normal in the world (grad F)
                vis = self._surface_visibility(pw, nw, ctx)
                col = self.rig_surfaces.shade_surface(pw, nw, ctx["dirs"][hit], obj.material,
                                                      color=col, visibility=vis,
                                                      cache=ctx.setdefault("light_cache", {}))
            best_t[hit] = th[hit]
            best_c[hit] = col
        return best_t, best_c

    def _surface_visibility(self, points, normals, ctx):
        """Per light, 1 where a surface point sees the light past every opaque object, else 0:
        shadow rays traced exactly (interval refinement of F along them, as for camera rays)."""
        n = len(points)
        un = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        ext = self.cscene.world_box(("volume", "surface"))
        scale = float(np.linalg.norm(ext[1] - ext[0])) if ext is not None else 1.0
        origins = points + (1e-6 * scale) * un          # just outside the surface itself
        out = []
        self._light_rig()
        for e in self.rig_surfaces.entries:
            if e["kind"] == "sun":
                dirs = np.broadcast_to(-e["dir"], (n, 3)).copy()
                dist = np.full(n, np.inf)
            elif e["kind"] == "point":
                v = e["pos"] - origins
                dist = np.linalg.norm(v, axis=1)
                dirs = v / np.maximum(dist, 1e-300)[:, None]
            else:
                out.append(None)
                continue
            out.append(np.where(self._occluded(origins, dirs, dist, ctx["jit"]), 0.0, 1.0))
        return out

    def _occluded(self, origins, dirs, dist, jit=None, stats=None):
        """Whether segments origins + t dirs, 0 <= t < dist (dirs unit, dist may be inf), pass
        through an opaque object: shadow rays traced exactly (interval refinement of F along
        them, as for camera rays; jit: refine's per-ray jitter, zeros by default; stats: the
        counters refine adds to, the render's by default)."""
        n = len(origins)
        jit = np.zeros(n) if jit is None else jit
        stats = self.stats if stats is None else stats
        hit = np.zeros(n, dtype=bool)
        for obj in self.cscene.surfaces:
            perts = np.arange(obj.npert)
            rc = zscan.RayCoefficients(obj, origins, dirs, perts)
            # the shadow ray's stretch inside the object's box
            lo, hi = qd.box_span(rc.o, rc.d, *obj.box)
            lo = np.maximum(lo, np.maximum(rc.clip0, 0.0))
            hi = np.minimum(np.minimum(hi, rc.clip1), dist)
            r = np.nonzero((hi > lo) & ~hit)[0]
            if len(r) == 0:
                continue
            parts = zscan.refine(rc, obj, r, lo[r] - rc.tm[r], hi[r] - rc.tm[r], np.ones(n),
                                 self.st.steps[obj.index], False, jit, stats)
            for (pr, _u0, _u1, _s, _us) in parts:
                hit[pr] = True
        return hit

    # exact Z-scan --------------------------------------------------------------------------------
    def _exact_volumes(self, ctx, bleaves, vpairs):
        """Waves of leaves front to back; F refined along rays, pieces integrated in closed form."""
        L, st, film = self.leaves, self.st, ctx["film"]
        coeffs = {oi: self._coefficients(ctx, vpairs, oi) for oi in np.unique(L.pair_obj[vpairs])}
        # rank of each leaf within its tile, front to back
        lt = self.tile_of_leaf[bleaves]
        order = np.lexsort((L.t0[bleaves], lt))
        ranked = bleaves[order]
        first = np.ones(len(ranked), dtype=bool)
        first[1:] = lt[order][1:] != lt[order][:-1]
        start = np.maximum.accumulate(np.where(first, np.arange(len(ranked)), 0))
        rank = np.empty(len(bleaves), dtype=np.int64)
        rank[order] = np.arange(len(ranked)) - start
        rank_of = np.zeros(len(L.x0), dtype=np.int64)
        rank_of[bleaves] = rank
        prank = rank_of[L.pair_cell[vpairs]]
        max_rank = int(rank.max()) + 1 if len(rank) else 0
        for w0 in range(0, max_rank, LEAVES_PER_WAVE):
            self.check_cancel()
            alive = ~film.done & (film.T > st.eps)
            if not np.any(alive):
                break
            wp = vpairs[(prank >= w0) & (prank < w0 + LEAVES_PER_WAVE)]
            pieces = []
            for oi in np.unique(L.pair_obj[wp]):
                obj = self.cscene.objects[oi]
                rc = coeffs[oi]
                parts = self._refined(ctx, obj, rc, wp[L.pair_obj[wp] == oi], ctx["t_stop"], alive)
                if parts is None:
                    continue
                for (pr, u0, u1, _shape, _us) in parts:
                    m = len(pr)
                    alb = obj.albedo(np.ones(m)) if callable(obj.albedo) else \
                        np.broadcast_to(obj.albedo, (m, 3))
                    j = obj.emission[None, :] + alb * (obj.sigma0 * st.ambient)[None, :]
                    pieces.append((pr, u0 + rc.tm[pr], u1 + rc.tm[pr], np.full(m, obj.sigma0), j))
            if pieces:
                film.composite(*(np.concatenate([p[k] for p in pieces]) for k in range(5)))

    def _sigma_bound(self, oids, F_lo):
        """Upper bound of an object's extinction over cells where F >= F_lo: sigma0 times the
        largest edge factor s(F) there times the largest texture factor."""
        out = np.zeros(len(oids))
        for oi in np.unique(oids):
            o = self.cscene.objects[oi]
            m = oids == oi
            s = np.ones(int(m.sum())) if o.edge <= 0 else np.clip(-F_lo[m] / o.edge, 0.0, 1.0)
            out[m] = o.sigma0 * s * _texture_max(o)
        return out

    # marched Z-scan -------------------------------------------------------------------------------
    def _marched_volumes(self, ctx, bleaves, vpairs):
        L, st, film = self.leaves, self.st, ctx["film"]
        vids = np.unique(L.pair_obj[vpairs])
        vindex = np.full(len(self.cscene.objects), -1, dtype=np.int64)
        vindex[vids] = np.arange(len(vids))
        coeffs = {oi: self._coefficients(ctx, vpairs, oi) for oi in vids}
        # intervals: the batch's leaves with the objects in each, merged along depth where
        # neighbours hold the same objects in the same state
        lmap = np.full(len(L.x0), -1, dtype=np.int64)
        lmap[bleaves] = np.arange(len(bleaves))
        nb, nv = len(bleaves), len(vids)
        mask = np.zeros((nb, nv), dtype=bool)
        full = np.zeros((nb, nv), dtype=bool)
        pl = lmap[L.pair_cell[vpairs]]
        pv = vindex[L.pair_obj[vpairs]]
        mask[pl, pv] = True
        edge = np.array([self.cscene.objects[o].edge for o in vids])
        full[pl, pv] = L.pair_hi[vpairs] <= -edge[pv]
        # the largest extinction each cell can hold (from F's lower bound over it): in lit
        # media a step holds an optical depth of at most st.tau_step
        sig = np.zeros((nb, nv))
        sig[pl, pv] = self._sigma_bound(vids[pv], L.pair_lo[vpairs])
        lt = self.tile_of_leaf[bleaves]
        order = np.lexsort((L.t0[bleaves], lt))
        lt, t0, t1 = lt[order], L.t0[bleaves][order], L.t1[bleaves][order]
        mask, full, sig = mask[order], full[order], sig[order]
        has = mask.any(axis=1)
        lt, t0, t1, mask, full, sig = lt[has], t0[has], t1[has], mask[has], full[has], sig[has]
        same = np.zeros(len(lt), dtype=bool)
        same[1:] = (lt[1:] == lt[:-1]) & (t0[1:] == t1[:-1]) & np.all(mask[1:] == mask[:-1], 1) \
            & np.all(full[1:] == full[:-1], 1)
        heads = np.nonzero(~same)[0]
        tails = np.append(heads[1:], len(lt)) - 1
        e_tile, e_t0, e_t1 = lt[heads], t0[heads], t1[tails]
        e_mask, e_full = mask[heads], full[heads]
        steps = np.array([st.steps[o] for o in vids])
        e_hobj = np.where(e_mask, steps[None, :], np.inf).min(axis=1)
        e_h = e_hobj
        if st.tau_step is not None and len(heads):
            e_sig = np.maximum.reduceat(sig.sum(axis=1), heads)
            e_h = np.minimum(e_h, st.tau_step / np.maximum(e_sig, 1e-300))
        # where the cell's bound caps the step, each pass bounds the extinction over its own
        # span of the ray instead (interval arithmetic on F along the ray): in the air and the
        # thin fringe of a dense medium the steps stay long
        capped = e_h < e_hobj
        # a pass runs on from an interval into the next one of its ray when they touch and hold
        # the same objects (they differ in where an object fills its cells: the step changes,
        # F may be skipped in one of them): most of the cloud's rays cross fringe / core /
        # fringe, and a pass ending at each interval end left ~40 % of the slots as padding
        nxt = np.full(len(heads), -1, dtype=np.int64)
        if len(heads) > 1:
            link = (e_tile[1:] == e_tile[:-1]) & (e_t0[1:] == e_t1[:-1]) \
                & np.all(e_mask[1:] == e_mask[:-1], 1) & ~capped[1:] & ~capped[:-1]
            nxt[:-1][link] = np.nonzero(link)[0] + 1
        e_anyfull = (e_mask & e_full).any(axis=1)
        tmaxes = [_texture_max(self.cscene.objects[oi]) for oi in vids]
        ntiles = len(ctx["rstart"])
        tfirst = np.searchsorted(e_tile, np.arange(ntiles))
        tlast = np.searchsorted(e_tile, np.arange(ntiles), side="right")
        # per ray: its tile's intervals
        n = len(ctx["origins"])
        ray_tile = np.repeat(np.arange(ntiles), ctx["rcount"])
        ptr = tfirst[ray_tile].copy()
        end = tlast[ray_tile]
        t_cur = np.full(n, -np.inf)
        air = np.ones(n, dtype=bool)          # the ray's last pass met no medium
        skip_spans = max((coeffs[oi].K for oi in vids), default=0) >= SKIP_MIN_PERTURBATIONS
        t_stop, dlen, jit = ctx["t_stop"], ctx["dlen"], ctx["jit"]
        ctx["sharp"] = np.zeros(n, dtype=bool)
        # each ray marches only within the hull of where its objects' media can be (their clip
        # boxes and the chords of their base quadrics and bulges, RayCoefficients): the leaf
        # cells are a tile's pixels wide, and at a cloud's silhouette most of a tile's rays
        # would step through nothing
        ray_lo = np.min([coeffs[oi].clip0 for oi in vids], axis=0)
        ray_hi = np.max([coeffs[oi].clip1 for oi in vids], axis=0)
        ptr[ray_hi <= ray_lo] = end[ray_hi <= ray_lo]
        t_stop = np.minimum(t_stop, ray_hi)
        # each ray's last piece bounds of a normal pass (below): the interval they were made
        # in, the pieces' edges, where they would have ended without the interval's end, and
        # the extinction each piece can hold
        pc_e = np.full(n, -1, dtype=np.int64)
        pc_edges = np.zeros((n, STEPS_PER_PASS + 1))
        pc_end = np.zeros(n)
        pc_sig = np.zeros((n, STEPS_PER_PASS))

        def plan_pieces(pe, sig_p, a_, end_, dl, grow_c, C):
            """(none, start, within, cap) of pieces pe / sig_p for rays at a_: whether no piece
            ahead can hold medium, where the first that can starts, the longest step that keeps
            a pass of C within the pieces from there (end_: their span's end before the
            interval's end cut it) and the longest that holds at most tau_step."""
            held = sig_p > 0
            k0 = np.argmax(held, axis=1)
            none = ~held.any(axis=1)
            # from the first piece that can hold medium, steps for the most any piece from
            # there to the span's end can hold, the pass kept within those pieces (sizing
            # the steps by the nearer pieces alone, larger, erred 0.42 % instead of 0.24 % on
            # the storm cloud at tolerance 0.003)
            rest = np.where(np.arange(C)[None, :] >= k0[:, None], sig_p, 0.0).max(axis=1)
            start = np.maximum(pe[np.arange(len(pe)), k0], a_)
            within = (end_ - start) * dl / C
            return none, start, within, st.tau_step / np.maximum(rest, 1e-300) * grow_c

        def march(rows, C):
            """One pass of C steps on rays rows (each still marching)."""
            steps_c = np.arange(C + 1, dtype=np.float64)
            cached = C == STEPS_PER_PASS          # the piece bounds kept are a normal pass's
            e = ptr[rows]
            a = np.maximum(np.maximum(t_cur[rows], e_t0[e]), ray_lo[rows])
            b = np.minimum(e_t1[e], t_stop[rows])
            ex = a >= b
            if np.any(ex):
                ptr[rows[ex]] += 1
                rows, e, a, b = rows[~ex], e[~ex], a[~ex], b[~ex]
                if len(rows) == 0:
                    return
            # steps grow as the ray's transmittance falls (what lies behind counts less):
            # x clip(T^-1/2, 1, 4)
            grow = np.clip(film.T[rows] ** -0.5, 1.0, 4.0) if self.adaptive_steps else 1.0
            if self.adaptive_steps:
                grow = np.where(ctx["sharp"][rows], 1.0, grow)
            h_w = e_h[e] * grow
            # where the cell's extinction bound caps the step: F's bounds over the pass's span of
            # the ray, piece by piece (one piece per uncapped step), show how much extinction
            # each part of it can hold.  Leading pieces that can hold none are skipped (the air
            # before a dense medium: bounded over the whole span, the ray crept toward it in
            # passes of steps sized for the medium, 41 % of the dense target's steps), and the
            # step is the longest that keeps the pass within pieces it is safe for
            cb = np.nonzero(capped[e])[0]
            if len(cb):
                grow_c = grow[cb] if self.adaptive_steps else np.ones(len(cb))
                H = e_hobj[e[cb]] * grow_c
                Ht = H / dlen[rows[cb]]
                rcb = rows[cb]
                none = np.zeros(len(cb), dtype=bool)
                start = np.empty(len(cb))
                pend = np.empty(len(cb))
                # a ray's pieces serve its later passes in the same interval while it is in
                # the first half of them and the tau_step bound, not their span, sizes its
                # steps (the dense target's rays bounded 8 new pieces a pass, one of which the
                # pass's steps sized for the medium reached: a tenth of its time)
                kc = np.nonzero((pc_e[rcb] == e[cb]) & (a[cb] >= pc_edges[rcb, 0])
                                & (a[cb] < pc_edges[rcb, C // 2]))[0] if cached else \
                    np.zeros(0, dtype=np.int64)
                if len(kc):
                    rk = rcb[kc]
                    # (pieces wholly behind the ray hold nothing for it)
                    sk = np.where(pc_edges[rk, 1:] > a[cb[kc], None], pc_sig[rk], 0.0)
                    nk, stk, wk, ck = plan_pieces(pc_edges[rk], sk, a[cb[kc]], pc_end[rk],
                                                  dlen[rk], grow_c[kc], C)
                    ok = ~nk & (ck < wk)
                    kc, stk, ck = kc[ok], stk[ok], ck[ok]
                    start[kc] = stk
                    h_w[cb[kc]] = ck
                fresh = np.ones(len(cb), dtype=bool)
                fresh[kc] = False
                nc = np.nonzero(fresh)[0]
                if len(nc):
                    rn = rcb[nc]
                    end_n = a[cb[nc]] + C * Ht[nc]
                    pe = np.minimum(a[cb[nc], None] + Ht[nc, None] * steps_c[None, :],
                                    b[cb[nc], None])
                    sig_p = np.zeros((len(nc), C))
                    for k, oi in enumerate(vids):
                        sel = np.nonzero(e_mask[e[cb[nc]], k])[0]
                        if len(sel) == 0:
                            continue
                        o, rc = self.cscene.objects[oi], coeffs[oi]
                        rr = rn[sel]
                        Flo = rc.piece_lower_bounds(rr, pe[sel] - rc.tm[rr][:, None])
                        s_hi = (Flo <= 0).astype(float) if o.edge <= 0 else np.clip(-Flo / o.edge, 0.0, 1.0)
                        sig_p[sel] += o.sigma0 * tmaxes[k] * s_hi
                    sig_p[pe[:, 1:] <= pe[:, :-1]] = 0.0      # pieces past the interval's end
                    if cached:
                        pc_e[rn], pc_edges[rn], pc_end[rn], pc_sig[rn] = e[cb[nc]], pe, end_n, sig_p
                    nn, stn, wn, cn = plan_pieces(pe, sig_p, a[cb[nc]], end_n, dlen[rn], grow_c[nc],
                                                  C)
                    none[nc], start[nc], pend[nc] = nn, stn, pe[:, -1]
                    h_w[cb[nc]] = np.where(nn, H[nc], np.minimum(wn, cn))
                mv = np.nonzero(~none & (start > a[cb]))[0]
                a[cb[mv]] = start[mv]
                if np.any(none):
                    # nothing within the span: the ray moves on to its end without sampling
                    keep = self._skip_spans(cb[none], pend[none], rows, b, t_cur, ptr)
                    rows, e, a, b, h_w = rows[keep], e[keep], a[keep], b[keep], h_w[keep]
                    if np.ndim(grow):
                        grow = grow[keep]
                    if len(rows) == 0:
                        return
            # a ray whose last pass met no medium, in an interval no object fills: a pass's span
            # where F > 0 for every object there (a float32 lower bound) holds nothing: skipped.
            # Worth it where the rays carry many perturbations (cells fit clouds of many small
            # bulges loosely: a third of blobs1000's samples were outside it, 18 % less CPU);
            # with a dozen (the target cloud) the bounds cost more than the samples they save
            sk = np.nonzero(air[rows] & ~e_anyfull[e])[0] if skip_spans else []
            if len(sk):
                H = e_h[e[sk]] * (grow[sk] if self.adaptive_steps else 1.0)
                span = np.minimum(b[sk], a[sk] + C * H / dlen[rows[sk]])
                empty = np.ones(len(sk), dtype=bool)
                for k, oi in enumerate(vids):
                    sel = np.nonzero(e_mask[e[sk], k])[0]
                    if len(sel) == 0:
                        continue
                    rc = coeffs[oi]
                    rr = rows[sk[sel]]
                    tm = rc.tm[rr]
                    empty[sel] &= rc.empty32(rr, a[sk[sel]] - tm, span[sel] - tm)
                if np.any(empty):
                    keep = self._skip_spans(sk[empty], span[empty], rows, b, t_cur, ptr)
                    rows, e, a, b, h_w = rows[keep], e[keep], a[keep], b[keep], h_w[keep]
                    if np.ndim(grow):
                        grow = grow[keep]
                    if len(rows) == 0:
                        return
            h_t = h_w / dlen[rows]
            # jitter against banding shifts the phase of each ray's step grid (its first step in
            # a cell is a fraction of a step; a ray running on from a touching interval keeps
            # its phase); samples stay at step midpoints, so the quadrature keeps its second
            # order
            first = np.where(t_cur[rows] < a, np.maximum(jit[rows], 0.02), 1.0) * h_t
            e_end, b_end = e, b
            full_rows = e_full[e]
            if np.any(nxt[e] >= 0):
                bnd, e_end, b_end, full_rows = self._chained_steps(
                    rows, e, a, b, first, h_t, grow, nxt, e_h, e_t1, e_full, t_stop, dlen, C)
            else:
                edges = a[:, None] + first[:, None] + (steps_c[None, :] - 1.0) * h_t[:, None]
                edges[:, 0] = a
                bnd = np.minimum(edges, b[:, None])
            # a ray whose steps reach its interval's end (or its chain's) within half the pass
            # takes half a pass: the steps after that end have zero length (sampled and
            # composited for nothing: 14 % of the 1280x720 target's samples), and they come
            # last.  Only where enough rays save enough to pay for a pass of their own
            half = C // 2
            groups = [(slice(None), C)]
            if half > 2 and len(rows) >= SHORT_PASS_ROWS:   # refinement needs 3 steps a pass
                short = ~(bnd[:, half + 1:] > bnd[:, half:-1]).any(axis=1)
                if short.sum() >= SHORT_PASS_ROWS:
                    groups = [(np.nonzero(~short)[0], C), (np.nonzero(short)[0], half)]
            for g, width in groups:
                if len(rows[g]):
                    self._sample_pass(rows[g], e[g], bnd[g, :width + 1], e_end[g], b_end[g],
                                      full_rows[g], ctx, coeffs, vids, e_mask, t_cur, ptr, air)
            npass[rows] += 1
            if C != STEPS_PER_PASS:
                self.stats["long_passes"] += len(rows)

        # a ray in its TAIL_PASSES + 1-th pass or later takes passes TAIL_WIDTH times as long
        # (a ray's own count: the image does not depend on how rays are batched): the few
        # rays left marching after most have ended (grazing the fringe in short steps, deep
        # in a dense medium) ran in passes of a handful of rows whose cost is their numpy calls
        npass = np.zeros(n, dtype=np.int64)
        while True:
            self.check_cancel()
            rows = np.nonzero((ptr < end) & ~film.done & (film.T > st.eps))[0]
            if len(rows) == 0:
                break
            tail = npass[rows] >= TAIL_PASSES
            for sel, width in ((~tail, STEPS_PER_PASS), (tail, STEPS_PER_PASS * TAIL_WIDTH)):
                if sel.any():
                    march(rows[sel], width)

    def _skip_spans(self, es, end, rows, b, t_cur, ptr):
        """Rays rows[es] move on to depths end (nothing to sample before them), to their next
        interval where end reaches the interval's end b; the mask of the rows left to sample."""
        self.stats["spans_skipped"] += len(es)
        t_cur[rows[es]] = end
        ptr[rows[es][end >= b[es]]] += 1
        keep = np.ones(len(rows), dtype=bool)
        keep[es] = False
        return keep

    def _sample_pass(self, rows, e, bnd, e_end, b_end, full_rows, ctx, coeffs, vids, e_mask,
                     t_cur, ptr, air):
        """The steps bnd (rows, C + 1) of rows (starting in intervals e, ending in e_end at
        b_end) sampled and composited; the rays' marching state (t_cur, ptr, air) moved on."""
        film = ctx["film"]
        C = bnd.shape[1] - 1
        ts = 0.5 * (bnd[:, :-1] + bnd[:, 1:])
        sigma = np.zeros((len(rows), C), dtype=np.float32)
        j = np.zeros((len(rows), C, 3), dtype=np.float32)
        for k, oi in enumerate(vids):
            sel = np.nonzero(e_mask[e, k])[0]
            if len(sel):
                self._sample_object(int(oi), coeffs[oi], rows[sel], full_rows[sel, k],
                                    ts[sel], bnd[sel], ctx, sigma, j, sel)
        film.composite_steps(rows, bnd, sigma, j)
        air[rows] = ~(sigma > 0).any(axis=1)
        t_cur[rows] = bnd[:, -1]
        ptr[rows] = e_end
        ptr[rows[bnd[:, -1] >= b_end]] += 1

    @staticmethod
    def _chained_steps(rows, e, a, b, first, h_t, grow, nxt, e_h, e_t1, e_full, t_stop, dlen, C):
        """The C steps of a pass on rows starting in intervals e at a (ending at b), running on
        into the next touching interval nxt[e] at its own step where one ends.  Steps end at
        interval ends.  Returns the step boundaries (rows, C + 1), the interval and its end
        where each row stopped, and per row whether every interval it stepped through is full
        (for each object)."""
        m = len(rows)
        bnd = np.empty((m, C + 1))
        bnd[:, 0] = a
        cur, ecur, bcur, h = a, e.copy(), b.copy(), h_t.copy()
        full_rows = e_full[e].copy()
        ts_r = t_stop[rows]
        step = first
        for c in range(1, C + 1):
            cur = np.minimum(cur + step, bcur)
            bnd[:, c] = cur
            step = h
            if c == C:
                break
            adv = np.nonzero((cur >= bcur) & (nxt[ecur] >= 0) & (bcur < ts_r))[0]
            if len(adv):
                en = nxt[ecur[adv]]
                ecur[adv] = en
                bcur[adv] = np.minimum(e_t1[en], ts_r[adv])
                g = grow[adv] if np.ndim(grow) else grow
                h[adv] = e_h[en] * g / dlen[rows[adv]]
                full_rows[adv] &= e_full[en]
        return bnd, ecur, bcur, full_rows

    @staticmethod
    def _sharp_crossings(obj, part, Fb, bnd, ts, m, depths):
        """(tl, span_in, entries) for the steps of rows part a soft edge's band is crossed in
        within the step (F taken as linear between the step's ends): the medium fills one end of
        such a step, as behind a hard edge, so its light is sampled at the centre of that part
        (from halfway through the band), and with depths (below FINE_EXACT_TOL) where it is
        entered, at depths through it (_entry_light).  The midpoint's light came from the air
        before a lump of sharp surface (60 bulges of radius 0.4-0.6: 1.66x / 2.05x its
        tolerances of 3e-3 / 1e-3; 0.78x / 1.00x with the light in the medium's part, 0.63x /
        0.87x with the depths).  At coarser tolerances the depths' lookups cost more than they
        gain (the cloud of 1000 bulges: 12 % more samples at 0.01, its error unchanged)."""
        f32 = np.float32
        C = Fb.shape[1] - 1
        g = Fb * f32(-1.0 / obj.edge)
        g0, g1 = g[:, :-1], g[:, 1:]
        # entered (s from 0 to 1) or left (1 to 0) within the step: there |g1 - g0| >= 1
        ent = (g0 <= 0) & (g1 >= 1)
        ri, ci = np.nonzero(ent | ((g1 <= 0) & (g0 >= 1)))
        if len(ri) == 0:
            return ts, None, None
        a0, e = g0[ri, ci], ent[ri, ci]
        dg = g1[ri, ci] - a0
        x0 = -a0 / dg                                   # where s leaves 0
        xm = np.clip(f32(0.5) * (x0 + (f32(1.0) - a0) / dg), 0.0, 1.0)   # the band's middle
        keep = np.where(e, x0 > f32(0.02), x0 < f32(0.98))
        ri, ci, e, xm = ri[keep], ci[keep], e[keep], xm[keep]
        if len(ri) == 0:
            return ts, None, None
        # the inside part: from the band's middle to the step's end (or from its start)
        lo = np.where(e, xm, 0.0)
        hi = np.where(e, 1.0, xm)
        b0 = bnd[part[ri], ci]
        L = bnd[part[ri], ci + 1] - b0
        tl = ts.copy()
        tl[part[ri], ci] = b0 + 0.5 * (lo + hi) * L
        span_in = np.ones((m, C))
        span_in[part[ri], ci] = hi - lo
        if not depths:
            return tl, span_in, None
        en = np.nonzero(e)[0]
        return tl, span_in, (part[ri[en]], ci[en], b0[en] + lo[en] * L[en], (1.0 - lo[en]) * L[en])

    def _refine_soft_edge(self, obj, rc, rows, tm, bnd, s, ctx, Fb, misfit):
        """Steps where F is too far from the quadratic softedge.pass_mean fits to it over the
        step (small steep bulges, bands thinner than a step) get the mean over n sub-steps
        instead, their means from F at their boundaries as the steps' are (s is updated in
        place; Fb: F at the step boundaries).

        A step with neighbours both sides has the fit's misfit, the two one-sided quadratics'
        disagreement: twice what either errs by where F is a cubic, their mean erring less, so F
        is taken to err by half of it within the step, over the part of the step in the band (F
        crosses a band w wide in w / |dF| of a step): s errs by misfit / (2 max(|dF|, w)).  At a
        pass's ends, where the misfit is unknown, the midpoint rule's measure stands in: s''
        from the second difference of the neighbouring steps' s, an error L^2 s'' / 24.  A step
        whose optical-depth error (sigma0 L times that, times the ray's transmittance) exceeds
        an eighth of the tolerance is cut into n = ceil(sqrt(that / (tol / 8))) sub-steps
        (2..8)."""
        m, C = s.shape
        f32 = np.float32
        L = (bnd[:, 1:] - bnd[:, :-1]) * np.take(ctx["dlen"], rows)[:, None]
        d2 = np.zeros((m, C), dtype=f32)
        d2[:, 1:-1] = np.abs(s[:, :-2] - 2 * s[:, 1:-1] + s[:, 2:])
        d2[:, 0] = np.abs(s[:, 1] - s[:, 0])
        d2[:, -1] = np.abs(s[:, -1] - s[:, -2])
        # a ray's last step before zero-length ones (its interval ended inside the pass) as the
        # pass's last: whether a ray's pass is cut short at those steps (half passes, taken when
        # enough rays of the batch end early) must not change its result
        end = np.nonzero((L[:, 2:] <= 0) & (L[:, 1:-1] > 0))
        if len(end[0]):
            r, c = end[0], end[1] + 1
            d2[r, c] = np.abs(s[r, c] - s[r, c - 1])
        T = ctx["film"].T[rows][:, None]
        smax = obj.sigma0 * _texture_max(obj)                 # the largest extinction
        err = smax * L * d2 * (T / 24.0)
        known = np.isfinite(misfit)
        dF = np.abs(Fb[:, 1:] - Fb[:, :-1])
        s_err = np.minimum(f32(0.5) * misfit / np.maximum(dF, f32(obj.edge)), f32(1.0))
        err[known] = (smax * L * T * s_err)[known]
        budget = self.st.tol / 8.0
        flag = (err > budget) & (L > 0)
        # a ray that met features three or more sub-steps thin keeps its steps from growing
        # as its transmittance falls (grown steps would pass between such features unseen)
        ctx["sharp"][rows[np.any(err > 4.0 * budget, axis=1)]] = True
        ri, ci = np.nonzero(flag)
        if len(ri) == 0:
            return
        n_all = np.clip(np.ceil(np.sqrt(err[ri, ci] / budget)), 2, 8).astype(np.int64)
        # two sub-steps: the quadratic through F at the step's ends and its midpoint (the one
        # both halves fit), integrated over the step
        g = np.nonzero(n_all == 2)[0]
        if len(g):
            gr, gc = ri[g], ci[g]
            um = 0.5 * (bnd[gr, gc] + bnd[gr, gc + 1]) - tm[gr, 0]
            Fm = rc.value32(rows[gr], um[:, None])[:, 0]
            self.stats["samples"] += len(g)
            s[gr, gc] = softedge.step_mean(Fb[gr, gc], Fm, Fb[gr, gc + 1], obj.edge)
        # more: F at the sub-step boundaries j / n inside each flagged step, in groups padded to
        # the group's largest n with repeats of the step's end (zero-length sub-steps)
        for lo_n, hi_n in ((3, 4), (5, 8)):
            g = np.nonzero((n_all >= lo_n) & (n_all <= hi_n))[0]
            if len(g) == 0:
                continue
            gr, gc, n = ri[g], ci[g], n_all[g]
            N = int(n.max())
            x = np.minimum(np.arange(N + 1)[None, :], n[:, None]) / n[:, None]
            b0, b1 = bnd[gr, gc], bnd[gr, gc + 1]
            ub = b0[:, None] + x * (b1 - b0)[:, None]
            Fg = np.empty((len(g), N + 1), dtype=np.float32)
            Fg[:, 1:-1] = rc.value32(rows[gr], ub[:, 1:-1] - tm[gr])
            Fg[:, 0] = Fb[gr, gc]
            Fg[:, -1] = Fb[gr, gc + 1]
            self.stats["samples"] += int((n - 1).sum())
            sub, _ = softedge.pass_mean(Fg, ub, obj.edge, with_misfit=False)
            s[gr, gc] = (sub * (np.arange(N)[None, :] < n[:, None])).sum(axis=1) / n

    def _entry_light(self, obj, rows, entries, bnd, sg, tau_steps, span_in, S, ctx, rig):
        """The light of the steps a hard-edged medium is entered in, taken at ENTRY_SUBSAMPLES
        points of the inside part, each at the middle of an equal share of the part's opacity
        (the camera's transmittance decays from the surface), averaged (S updated in place).
        Below a lit surface the light falls fastest right under it -- where the sun grazes the
        surface, as the square root of the depth -- which neither the part's midpoint nor an
        exponential fit between neighbouring samples follows (the side-lit hard-edged sphere
        of sigma 20: 3.9 % too dark near the terminator at tolerance 0.01, with exact shadow
        rays).  entries: (row, column, t where the medium starts, length inside) of those
        steps; tau_steps: each step's optical depth (sg, the medium's extinction spread over the
        whole step, times its length); span_in: the fraction of each step inside the medium."""
        r_, c_, t_in, ln = entries
        tau = tau_steps[r_, c_].astype(np.float64)
        # where the part holds little, the light's steepest fall runs on into the next step:
        # that one too, where it lies wholly inside
        nx = np.nonzero((tau < 1.0) & (c_ + 1 < sg.shape[1]))[0]
        if len(nx):
            rn, cn = r_[nx], c_[nx] + 1
            ok = (bnd[rn, cn + 1] > bnd[rn, cn]) & (sg[rn, cn] > 0) & (span_in[rn, cn] >= 1.0)
            rn, cn = rn[ok], cn[ok]
            r_, c_ = np.concatenate([r_, rn]), np.concatenate([c_, cn])
            t_in = np.concatenate([t_in, bnd[rn, cn]])
            ln = np.concatenate([ln, bnd[rn, cn + 1] - bnd[rn, cn]])
            tau = np.concatenate([tau, tau_steps[rn, cn].astype(np.float64)])
        keep = np.nonzero(tau > ENTRY_MIN_TAU)[0]
        if len(keep) == 0:
            return
        r_, c_, t_in, ln, tau = r_[keep], c_[keep], t_in[keep], ln[keep], tau[keep]
        M = ENTRY_SUBSAMPLES
        q = (np.arange(M) + 0.5) / M
        op = -np.expm1(-tau)                                    # the part's opacity
        # depth (as a fraction of the part) where the opacity reaches q of the part's
        x = -np.log1p(-q[None, :] * op[:, None]) / tau[:, None]
        tsub = t_in[:, None] + x * ln[:, None]
        Ssub = rig.inscatter_rays(ctx["origins"], ctx["dirs"], ctx["film"].udirs,
                                  np.repeat(rows[r_], M), tsub.ravel(), *obj.phase,
                                  cache=ctx["light_cache"]).reshape(len(r_), M, 3)
        self.stats["samples"] += len(r_) * M
        S[r_, c_] = Ssub.mean(axis=1).astype(np.float32)

    @staticmethod
    def _extinction_ramp(obj, band, m, sub, C):
        """The extinction's linear ramp across each of the C steps of rows sub (of a pass of m
        rows) in a soft edge's band, sigma(x) = mean (1 + r (x - 1/2)), r from the soft factor
        at the step's ends against its mean (0 outside the band); (len(sub), C) float32."""
        f32 = np.float32
        ramp = np.zeros((len(sub), C), dtype=f32)
        if band is None:
            return ramp
        bp, Fbp, spp = band
        at = np.full(m, -1, dtype=np.int64)
        at[bp] = np.arange(len(bp))
        qi = at[sub]
        ri = np.nonzero(qi >= 0)[0]
        sb = np.clip(Fbp[qi[ri]] * f32(-1.0 / obj.edge), f32(0.0), f32(1.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            ramp[ri] = np.where(spp[qi[ri]] > f32(1e-6),
                                (sb[:, 1:] - sb[:, :-1]) / spp[qi[ri]], f32(0.0))
        return ramp

    def _shadow_edges(self, obj, rows, tl, bnd, sg, S, ctx, rig, band=None):
        """The light of the steps either side of a hard shadow's edge (an opaque object's)
        taken at SHADOW_EDGE_SUBSTEPS points across each step, weighted by the step's own
        transmittance (S updated in place; band: the soft edge's, for the extinction's ramp
        across the step).  Such an edge lies between neighbouring samples whose light differs
        by more than any medium explains: the optical depth toward a light changes by at most
        the largest extinction times the distance between the samples, so their light
        (in-scatter but the unoccluded sky) can fall by at most that factor -- and a step's
        midpoint sample stands for the whole step, lit or shadowed, across such an edge (the
        exponential of the decay correction cannot follow a step).  In a dense medium that
        bound lets the light fall by orders of magnitude between samples, so a fall by half
        suffices too.  Pairs that fall so are kept where an opaque object shadows one sample
        from a light and not the other, or where another untextured volume's optical depth
        toward the light differs by more than ln 2 between them."""
        m, C = sg.shape
        f32 = np.float32
        q = S.sum(axis=2) - f32(rig.ambient.sum())       # the unoccluded sky does not fall
        dl = np.take(ctx["dlen"], rows)
        dx = (tl[:, 1:] - tl[:, :-1]) * dl[:, None]
        smax = obj.sigma0 * _texture_max(obj)
        lo = np.minimum(q[:, 1:], q[:, :-1])
        hi = np.maximum(q[:, 1:], q[:, :-1])
        seen = ctx["film"].T[rows] > self.st.eps
        jump = ((sg[:, 1:] > 0) & (sg[:, :-1] > 0) & seen[:, None]
                & (lo < np.maximum(f32(0.8) * np.exp(-smax * dx).astype(f32), f32(0.5)) * hi))
        ri, ci = np.nonzero(jump)
        if len(ri) == 0:
            return
        # only an opaque object's shadow makes such an edge: the two samples' shadow rays differ
        # in whether they meet one (a medium's own terminator is left to the decay correction)
        o, d = np.take(ctx["origins"], rows[ri], axis=0), np.take(ctx["dirs"], rows[ri], axis=0)
        n = len(ri)
        p = np.concatenate([o + tl[ri, ci, None] * d, o + tl[ri, ci + 1, None] * d])
        differ = np.zeros(n, dtype=bool)
        others = [o for o in self.edge_casters if o is not obj]
        for e in rig.entries:
            if e["kind"] == "sun":
                toward, dist = np.broadcast_to(-e["dir"], p.shape), np.full(len(p), np.inf)
            elif e["kind"] == "point":
                away, _, dist = rig._point_geometry(e, p)
                toward = -away
            else:
                continue
            if self.cscene.surfaces:
                hit = self._occluded(p, toward, dist)      # both samples of each pair at once
                differ |= hit[:n] != hit[n:]
            # or another volume's: its optical depth toward the light differs by more than
            # ln 2 between the two (a dense cloud's shadow on another)
            if others and not differ.all():
                tw = np.ascontiguousarray(toward)
                tau = np.zeros(len(p))
                for o in others:
                    # (only the shadow rays that meet its box)
                    t0, t1 = qd.box_span(p, tw, *o.world_box())
                    r = np.nonzero(t1 > np.maximum(t0, 0.0))[0]
                    if len(r):
                        tau[r] += zscan.line_optical_depth(o, p[r], tw[r], dist[r])
                differ |= np.abs(tau[:n] - tau[n:]) > math.log(2.0)
        ri, ci = ri[differ], ci[differ]
        if len(ri) == 0:
            return
        key = np.unique(np.concatenate([ri * C + ci, ri * C + ci + 1]))
        r_, c_ = key // C, key % C
        M = SHADOW_EDGE_SUBSTEPS
        a, b = bnd[r_, c_], bnd[r_, c_ + 1]
        x = (np.arange(M) + 0.5) / M
        tsub = a[:, None] + x[None, :] * (b - a)[:, None]
        Ssub = rig.inscatter_rays(ctx["origins"], ctx["dirs"], ctx["film"].udirs,
                                  np.repeat(rows[r_], M), tsub.ravel(), *obj.phase,
                                  cache=ctx["light_cache"]).reshape(len(r_), M, 3)
        self.stats["samples"] += len(r_) * (M - 1)
        # sub-step j's share of the step's opacity, T(j / M) - T((j + 1) / M) with T(x) the
        # transmittance from the step's start, its extinction ramping across it in a soft
        # edge's band (which weights the step's far end more: with the medium taken as even
        # across the step the shadowed sigma 200 sphere erred 1.1 % at tolerance 0.01 in
        # steps holding up to 5, 0.77 % with the ramp)
        tau = (sg[r_, c_] * ((b - a) * dl[r_])).astype(np.float64)[:, None]
        ramp = self._extinction_ramp(obj, band, m, r_, C)[np.arange(len(r_)), c_]
        ramp = np.clip(ramp.astype(np.float64), -2.0, 2.0)[:, None]
        xe = np.arange(M + 1)[None, :] / M
        Te = np.exp(-tau * zscan.ramp_depth(xe, ramp))
        w = Te[:, :-1] - Te[:, 1:]
        w[tau[:, 0] < 1e-12] = 1.0
        w /= w.sum(axis=1, keepdims=True)
        S[r_, c_] = np.einsum("nj,njc->nc", w, Ssub).astype(f32)

    def _sample_object(self, oi, rc, rows, full, ts, bnd, ctx, sigma, j, sel):
        """Extinction and source of one volume at the steps of rows: added into sigma, j
        (float32: sampling errors are far above its round-off)."""
        obj, st = self.cscene.objects[oi], self.st
        m, C = ts.shape
        f32 = np.float32
        s = np.ones((m, C), dtype=f32)
        band = None
        tl = ts                      # where the light and the texture are sampled
        span_in = None               # the fraction of each step the medium spans (hard edges)
        entries = None               # steps a hard edge is entered in (row, column, t, length)
        part = np.nonzero(~full)[0]
        if len(part):
            pr = rows[part]
            tm = rc.tm[pr][:, None]
            if obj.edge > 0:
                # the soft factor's mean over each step, from F at the steps' boundaries
                Fb = rc.value32(pr, bnd[part] - tm)
                sp, misfit = softedge.pass_mean(Fb, bnd[part], obj.edge)
                self.stats["samples"] += Fb.size
                if C > 2:
                    self._refine_soft_edge(obj, rc, pr, tm, bnd[part], sp, ctx, Fb, misfit)
                s[part] = sp
                band = (part, Fb, sp)       # for the extinction's ramp across steps (below)
                # a band crossed within a step (sharper than the step): the medium fills one end
                # of it, its light is taken there (as behind a hard edge, below)
                tl, span_in, entries = self._sharp_crossings(obj, part, Fb, bnd, ts, m,
                                                             st.tol < FINE_EXACT_TOL)
            else:
                # hard edge: the inside part of every step, found as in the exact Z-scan (interval
                # refinement along the ray, bracketed roots), so that inside stretches shorter
                # than a step (thin shells, needles, grazing chords) are not missed
                rr = np.repeat(pr, C)
                bp = bnd[part]
                u0 = (bp[:, :-1] - tm).ravel()
                u1 = (bp[:, 1:] - tm).ravel()
                item = np.nonzero(u1 > u0)[0]
                sub = rc.subset(rr)
                dl = np.take(ctx["dlen"], rr)
                frac = np.zeros(len(rr))
                cen = np.zeros(len(rr))
                first = np.full(len(rr), np.inf)
                for (ip, a0, a1, _sh, _us) in zscan.refine(
                        sub, obj, item, u0[item], u1[item], dl, float(np.max((u1 - u0) * dl)),
                        False, np.take(ctx["jit"], rr), self.stats):
                    frac += np.bincount(ip, weights=a1 - a0, minlength=len(rr))
                    cen += np.bincount(ip, weights=(a1 - a0) * (a0 + a1), minlength=len(rr))
                    np.minimum.at(first, ip, a0)
                span = u1 - u0
                # steps the medium starts in, past their start: where it is entered (the first
                # inside piece's start, in t) and how long the inside part is (_entry_light)
                ent = np.nonzero((frac > 0) & (frac < span) & (first > u0))[0]
                if len(ent):
                    entries = (part[ent // C], ent % C, first[ent] + tm[ent // C, 0], frac[ent])
                # the light and the texture are sampled at the centre of the inside part of a
                # partly inside step (at a boundary the light changes fastest)
                cut = (frac > 0) & (frac < span)
                if np.any(cut):
                    tl = ts.copy()
                    tp = tl[part].ravel()
                    tp[cut] = 0.5 * cen[cut] / frac[cut] + np.repeat(tm[:, 0], C)[cut]
                    tl[part] = tp.reshape(len(part), C)
                frac = np.where(span > 0, frac / np.where(span > 0, span, 1.0), 0.0)
                s[part] = np.clip(frac.reshape(len(part), C), 0.0, 1.0)
                span_in = np.ones((m, C))
                span_in[part] = s[part]
        if obj.bounds is not None:
            s *= (ts >= rc.clip0[rows, None]) & (ts <= rc.clip1[rows, None])
        tex = None
        if obj.texture is not None:
            po = (np.take(rc.o, rows, axis=0)[:, None, :]
                  + tl[..., None] * np.take(rc.d, rows, axis=0)[:, None, :]).astype(f32)
            tex = obj.texture.sample(po.reshape(-1, 3)).reshape(m, C)
            s *= (f32(1.0) - tex) if obj.inverse else tex
        self.stats["samples"] += s.size
        self.stats["zero_samples"] += int((s == 0).sum())
        self.stats["pad_samples"] += int((bnd[:, 1:] <= bnd[:, :-1]).sum())
        sg = s * f32(obj.sigma0)
        # zero-length steps (a ray's interval ended inside the pass) hold nothing: no light lookup
        sg *= bnd[:, 1:] > bnd[:, :-1]
        if callable(obj.albedo):
            alb = obj.albedo(tex if tex is not None else np.ones((m, C))).astype(f32)
        else:
            alb = obj.albedo.astype(f32)
        if self._rig_job is not None:
            rig = self._light_rig()
            S = np.zeros((m, C, 3), dtype=f32)
            L = bnd[:, 1:] - bnd[:, :-1]
            tau = sg * (L * np.take(ctx["dlen"], rows)[:, None]).astype(f32)
            lit = sg > 0
            T0 = ctx["film"].T[rows][:, None]             # each ray's at the pass's start
            ctau = np.cumsum(tau, axis=1)                 # and its optical depth through the pass
            if st.eps > 0 and C > 2:
                # a ray stops once its transmittance is below epsilon, but a pass's steps are
                # sampled together: the steps after the one the ray entered below it add at
                # most epsilon of the light and get none (that one keeps its light, so the
                # decay correction of the step before it is the same).  A sixth of the dense
                # target's (sigma0 200) samples at tolerance 0.01
                # (the transmittance at the start of step k - 1, for k >= 2)
                lit[:, 2:] &= T0 * np.exp(-ctau[:, :-2]) >= st.eps
            lit = np.flatnonzero(lit)
            # each sample's weight in the image: the camera's transmittance to the step's
            # middle (this volume's steps only: others sharing the pass would lower it).  The
            # exact shadow rays go where a lookup's spread times it is large: behind most of a
            # ray's opacity the grid's error reaches the pixel diminished (the dense target,
            # sigma0 200, at tolerance 0.01: 46 % fewer exact rays, 0.33 -> 0.44 % error)
            wt = None
            if rig.exact is not None and len(lit):
                wt = T0 * np.exp(f32(0.5) * tau - ctau)
            S.reshape(-1, 3)[lit] = rig.inscatter_rays(
                ctx["origins"], ctx["dirs"], ctx["film"].udirs, np.take(rows, lit // C),
                np.take(tl, lit), *obj.phase, cache=ctx.setdefault("light_cache", {}),
                weight=None if wt is None else np.take(wt, lit))
            # the light decays fast across the steps of a dense medium: the midpoint sample is
            # corrected as if it decayed exponentially across the step, at the rate between
            # neighbouring samples (or toward a second sample at the end of the step's medium
            # where the step has no sampled neighbour), the exponent curving as the parabola
            # through the step's and its two neighbours' ln q does (across a lit medium's
            # terminator the decay rate changes within a step: the side-lit sigma 20 sphere
            # of tests/test_render_lighting.py erred 0.43 % with the exponential alone at
            # tolerance 0.01, 0.18 % with its curvature, both in steps of 1x tau_step).  Only
            # on rays where a step's midpoint error (tau^2 / 24 relative, times the ray's
            # transmittance) could reach a quarter of the tolerance
            need = np.nonzero((tau * tau).max(axis=1) * T0[:, 0] > 6.0 * st.tol)[0] \
                if C > 1 and len(lit) else []
            if len(need):
                tn = tl[need]
                Lin = L[need] if span_in is None else L[need] * span_in[need]
                Sn = S[need]
                q = Sn.sum(axis=2)
                rate, cnt, rslope = zscan.decay_rates(tn, q)
                li2, lc2 = np.nonzero((q > 0) & (cnt == 0) & (Lin > 0))
                if len(li2):
                    half = 0.5 * Lin[li2, lc2]
                    S2 = rig.inscatter_rays(ctx["origins"], ctx["dirs"], ctx["film"].udirs,
                                                 rows[need[li2]], tn[li2, lc2] + half, *obj.phase,
                                                 cache=ctx["light_cache"],
                                                 weight=None if wt is None else wt[need[li2], lc2])
                    q2 = S2.sum(axis=1)
                    with np.errstate(divide="ignore", invalid="ignore"):
                        r2 = np.log(q[li2, lc2] / q2) / half
                    rate[li2, lc2] = np.where(np.isfinite(r2), r2, 0.0)
                beta, tn_ = rate * Lin, tau[need]
                fac = zscan.decay_factor(beta, tn_)
                # the exponent's curvature across the step (x - 1/2)^2 kappa, where leaving it
                # out would err by more than an eighth of the tolerance (by about kappa / 12 of
                # the step's light)
                kap = f32(0.5) * rslope * (Lin * Lin).astype(f32)
                ramp = self._extinction_ramp(obj, band, m, need, C)
                if span_in is not None:
                    # a step cut at a band sharper than itself: its light is taken within the
                    # medium's part (_sharp_crossings), which the ramp would weight again
                    ramp[span_in[need] < 1.0] = 0.0
                # in a soft edge's band the extinction ramps across a step (the soft factor at
                # its ends against its mean), which weights the light toward the step's far
                # end: where the ramp is more than 5 % of the mean or the exponent curves, the
                # decay against the ramp's own weight
                a_, c_ = np.nonzero((np.abs(kap) > f32(1.5 * st.tol)) | (np.abs(ramp) > f32(0.05)))
                if len(a_):
                    fac[a_, c_] = zscan.decay_factor_ramp(beta[a_, c_], tn_[a_, c_], ramp[a_, c_],
                                                          kap[a_, c_])
                Sn *= fac[..., None]
                S[need] = Sn
            if entries is not None:
                self._entry_light(obj, rows, entries, bnd, sg, tau, span_in, S, ctx, rig)
            if C > 1 and len(lit) and (self.cscene.surfaces or any(
                    o is not obj for o in self.edge_casters)):
                self._shadow_edges(obj, rows, tl, bnd, sg, S, ctx, rig, band)
            ji = alb * (sg[..., None] * S)
        elif callable(obj.albedo):
            ji = alb * (sg[..., None] * st.ambient.astype(f32))
        else:
            ji = sg[..., None] * (alb * st.ambient.astype(f32))
        if obj.emissive:
            ji += obj.emission.astype(f32) * s[..., None]
        if len(sel) == len(sigma):
            sigma += sg
            j += ji
        else:
            sigma[sel] += sg
            j[sel] += ji


def render_scene(scene, base_dir=None, progress=None, cancel=None, width=None, height=None,
                 occluder_depth=None, hold_brightness=True, _pre_pass=False):
    """Render a normalized scene description. See docs/architecture.md.

    occluder_depth: optional (H, W) camera depths of opaque geometry rendered elsewhere (e.g. the
    Blender scene): each ray ends there, so only what lies in front of it is in the result.
    hold_brightness: hold the tolerance against the image's brightness (brightness.py: a
    pre-pass where the image may be dim, then a finer tolerance where it is); False renders at
    the tolerance as given (previews: the viewport's passes).  _pre_pass: this render is that
    pre-pass (its light grids at most PRE_GRID_NODES nodes)."""
    with single_threaded_blas(), reuse_freed_memory():
        r = _Renderer(scene, base_dir, progress, cancel, width, height, occluder_depth)
        if _pre_pass:
            if r._rig_args is not None:
                q = r._rig_args[3]
                q["light_grid_nodes"] = min(q.get("light_grid_nodes", 6e6), brightness.PRE_GRID_NODES)
            return r.run()                      # in threads: it is small
        scaled, info = (_for_brightness(r, scene, base_dir, cancel, occluder_depth)
                        if hold_brightness else (scene, _tolerance_info(r.st.tol)))
        if scaled is not scene:
            t_start = r.t_start                 # the render's time includes the pre-pass
            scene = scaled
            r = _Renderer(scene, base_dir, progress, cancel, width, height, occluder_depth)
            r.t_start = t_start
        r._stats.update(info)
        if parallel.wanted(r.st.parallel, r.threads, r.camera.width * r.camera.height * r.st.spp):
            # the image is allocated when the first batch comes back, not before the workers get
            # the job (filling a 1280x720 one took 8-12 ms)
            out = []

            def gather(res):
                if not out:
                    out.append(_Output(r.st, r.camera))
                out[0].gather(res, r._stats)
            args = (scene, base_dir, width, height, occluder_depth)
            t0 = time.perf_counter()
            stats = parallel.render(r, args, gather)
            if stats is not None:
                # this process's part: its setup (the scene compiled, the brightness checked,
                # a pre-pass if one ran), then the workers' (worker_phase_seconds: each one's)
                stats["phase_seconds"] = {"setup": t0 - r.t_start,
                                          "workers": time.perf_counter() - t0}
                return r.finish(out[0] if out else _Output(r.st, r.camera), stats,
                                mode="processes")
        return r.run()


def _for_brightness(r, scene, base_dir, cancel, occluder_depth):
    """(scene, counters): the scene at the tolerance its image's brightness asks for
    (brightness.py; the scene itself when that is its own) and what decided it."""
    t0 = time.perf_counter()
    tol = r.st.tol
    info = _tolerance_info(tol)
    if r.exact:
        return scene, info                      # closed forms: round-off whatever the tolerance
    R = brightness.source_radiance(r.cscene, scene.get("lights"))
    if R <= 0.0:
        return scene, info
    m_lo, covered = brightness.background_estimate(r.camera, r.cscene, r.atm, r.st.background,
                                                   r.occluder)
    if m_lo > 0.0 and R * math.sqrt(covered) / m_lo <= brightness.Q_MAX:
        return scene, info                    # the background alone keeps Q low enough
    cam = r.camera
    W, H = cam.width, cam.height
    h, w = brightness.pre_pass_size(W, H)
    occ = None
    if occluder_depth is not None:
        ys = np.minimum(((np.arange(h) + 0.5) * (H / h)).astype(np.int64), H - 1)
        xs = np.minimum(((np.arange(w) + 0.5) * (W / w)).astype(np.int64), W - 1)
        occ = np.asarray(occluder_depth)[np.ix_(ys, xs)]
    pre = _with_render(scene, samples_per_pixel=1, tolerance=max(tol, brightness.PRE_TOLERANCE))
    res = render_scene(pre, base_dir, None, cancel, w, h, occ, _pre_pass=True)
    q = brightness.measure_q(res.rgba, R, r.st.background if r.st.film_transparent else None)
    s = brightness.scale_for(q)
    info.update(brightness_q=q, prepass_seconds=time.perf_counter() - t0)
    if s >= 1.0:
        return scene, info
    used = max(tol * s, 1e-6)
    info["tolerance_used"] = used
    return _with_render(scene, tolerance=used, **{HELD_Q: q}), info


def _tolerance_info(tol):
    """The counters of a render at its own tolerance (no pre-pass)."""
    return {"tolerance": tol, "tolerance_used": tol, "brightness_q": None, "prepass_seconds": 0.0}


def _with_render(scene, **settings):
    """The scene (a shallow copy) with these render settings changed."""
    return dict(scene, render=dict(scene.get("render") or {}, **settings))
