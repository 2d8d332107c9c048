"""The tolerance against the image's own brightness.

``render.tolerance`` bounds the image's error relative to the image's mean (RMSE of the linear
premultiplied RGBA over the mean of its RGB; a transparent film's image measured as composited
over ``background``, what it is seen as: docs/scene-format.md).  The renderer's own budgets
(steps, sub-steps, light grids, shadow rays) are set in the units of the light its media
scatter: their error in a pixel scales with the media's source radiance R and with the pixel's
opacity.  So the image's relative error scales with

    Q = R * rms(alpha) / mean(RGB)

-- measured on the benchmark's target, demo and wispy shell over their sky and over black, and
a sphere lit from the side over black: the error at tolerance 0.01 and 0.003 was 0.20 to 0.43 Q
times the tolerance.  Q is small where a bright background fills the frame (the benchmark's
scenes over their sky: 0.35 to 0.8), large where the media are seen against black (the
benchmark's target over black: 3.7, 0.85 % off at tolerance 0.01; the demo 2.9, 1.05 %; the
sphere 3.9, 1.7 %).  Where Q may exceed Q_MAX the renderer estimates it from a pre-pass (the
scene at 1/8 of the resolution, at most about 48 x 48 pixels, at least 24 a side, tolerance 0.1,
light grids of at most PRE_GRID_NODES nodes, in threads)
and renders at the tolerance times Q_MAX / Q, rounded down to a quarter octave (the same image
whichever way the work is split: the pre-pass runs before it is), at most 32 times finer.  Where
the background alone keeps Q under Q_MAX (a coarse grid of rays, those meeting no volume's hull
and no surface's box seeing the background through the atmosphere) there is no pre-pass.

R: the largest over the volumes of albedo x (the suns' irradiance / 4 pi + the point lights'
intensity / 4 pi at the volumes' box + the ambient light) + emission: what a fully lit sample
scatters toward the eye with an isotropic phase function.

Not held: media whose own budgets are looser (the benchmark's cloud of 1000 small bulges errs
about 1.1 Q x the tolerance, its light grid and steps the limit) still err about twice the
tolerance over black (docs/quality.md).
"""

import math

import numpy as np

from .quadrics import box_span
from .zscan import Film, RayCoefficients

#: the Q above which the tolerance is scaled (the error measured at most 0.43 Q x tolerance)
Q_MAX = 2.0
#: the smallest scale of the tolerance
MIN_SCALE = 1.0 / 32.0
#: the pre-pass's resolution: an eighth of the image's along each axis, at most about PRE_SIDE^2
#: pixels, at least PRE_MIN along each axis (or the image's); its tolerance
PRE_DIVISOR = 8
PRE_SIDE = 48
PRE_MIN = 24
PRE_TOLERANCE = 0.1
PRE_GRID_NODES = 2e5
#: rays of the background estimate, at most; volumes with more perturbations than this count
#: their bulges by their supports' screen rectangles there, not their chords along the rays
#: (1000 chords a ray cost 28 ms)
BACKGROUND_RAYS = (32, 18)
HULL_MAX_PERTURBATIONS = 64


def source_radiance(cscene, lights):
    """R (see the module's docstring); 0 without volumes."""
    vols = [o for o in cscene.objects if o.kind == "volume"]
    if not vols:
        return 0.0
    box = cscene.world_box(("volume",))
    lo, hi = (np.asarray(b, dtype=np.float64) for b in box)
    half = 0.25 * float(np.min(hi - lo)) if np.all(hi > lo) else 1.0
    S = 0.0
    for li in lights or []:
        c = float(np.mean(li.get("color", [1.0, 1.0, 1.0])))
        t = li["type"]
        if t == "ambient":
            S += c
        elif t == "sun":
            S += c * float(li.get("irradiance", 1.0)) / (4.0 * math.pi)
        elif t == "point":
            p = np.asarray(li["position"], dtype=np.float64)
            # the distance to the nearest point of the volumes' box (a quarter of its smallest
            # extent at least: a light inside the box)
            d = max(float(np.linalg.norm(p - np.clip(p, lo, hi))), half)
            S += c * float(li.get("power", 1000.0)) / (4.0 * math.pi) ** 2 / (d * d)
    best = 0.0
    for o in vols:
        if callable(o.albedo):
            alb = float(np.max(np.mean(np.asarray(o.albedo(np.linspace(0.0, 1.0, 17))), axis=-1)))
        else:
            alb = float(np.mean(o.albedo))
        best = max(best, alb * S + float(np.mean(o.emission)))
    return best


def background_estimate(camera, cscene, atm, background, occluder=None):
    """(mean radiance the pixels that see no object add, the fraction of pixels that may see
    one), from a coarse grid of rays: a ray meeting a volume's hull or a surface's box counts
    as seeing it (its pixel adds something >= 0), the others see the background through the
    atmosphere (a transparent film's image as composited over it, see measure_q)."""
    W, H = camera.width, camera.height
    nx, ny = min(W, BACKGROUND_RAYS[0]), min(H, BACKGROUND_RAYS[1])
    xs = (np.arange(nx) + 0.5) * (W / nx)
    ys = (np.arange(ny) + 0.5) * (H / ny)
    x, y = (a.ravel() for a in np.meshgrid(xs, ys))
    o, d = camera.rays(x, y)
    covered = np.zeros(len(x), dtype=bool)
    for obj in cscene.objects:
        t0, t1 = box_span(o, d, *obj.world_box())
        meets = (t1 >= np.maximum(t0, 0.0)) & (t0 <= camera.far)
        if obj.kind == "volume":
            # where its F <= 0 can be: the base quadric's chord and its bulges' (their chords
            # along the rays, or their supports' screen rectangles when there are many)
            many = obj.npert > HULL_MAX_PERTURBATIONS
            rc = RayCoefficients(obj, o, d, np.arange(0 if many else obj.npert), hull_only=True)
            hull = (rc.clip1 >= np.maximum(rc.clip0, 0.0)) & (rc.clip0 <= camera.far)
            if many:
                hull |= _support_rects(camera, obj, x, y)
            meets &= hull
        covered |= meets
    if occluder is not None:
        px = np.minimum(x.astype(np.int64), W - 1)
        py = np.minimum(y.astype(np.int64), H - 1)
        covered |= np.isfinite(occluder[py * W + px])
    free = np.nonzero(~covered)[0]
    value = np.zeros(len(x))
    if len(free):
        film = Film(o[free], d[free], atm)
        film.finish(camera.far, np.asarray(background, dtype=np.float64), False)
        value[free] = np.mean(film.rgb, axis=1)
    return float(value.mean()), float(covered.mean())


def _support_rects(camera, obj, x, y):
    """Whether pixel positions (x, y) lie in the screen rectangle of a bulge's support box (all
    of them for a box reaching behind the eye, or an unbounded support)."""
    slo, shi, bounded = obj._support_boxes()
    bulge = np.nonzero(obj.amp < 0)[0]
    if len(bulge) == 0:
        return np.zeros(len(x), dtype=bool)
    if not np.all(bounded[bulge]):
        return np.ones(len(x), dtype=bool)
    live = bulge[np.all(slo[bulge] <= shi[bulge], axis=1)]
    if len(live) == 0:
        return np.zeros(len(x), dtype=bool)
    lo, hi = slo[live], shi[live]
    corners = np.stack([np.where(np.array([(k >> a) & 1 for a in range(3)], bool), hi, lo)
                        for k in range(8)], axis=1)                       # (n, 8, 3)
    world = corners.reshape(-1, 3) @ obj.M[:3, :3].T + obj.M[:3, 3]
    px, py, t = camera.project(world)
    px, py, t = (v.reshape(-1, 8) for v in (px, py, t))
    if np.any(t <= camera.near):
        return np.ones(len(x), dtype=bool)
    x0, x1 = px.min(axis=1), px.max(axis=1)
    y0, y1 = py.min(axis=1), py.max(axis=1)
    inside = np.zeros(len(x), dtype=bool)
    for c in range(0, len(live), 256):                 # (rects, rays) a chunk at a time
        sl = slice(c, c + 256)
        inside |= np.any((x[None] >= x0[sl, None]) & (x[None] <= x1[sl, None])
                         & (y[None] >= y0[sl, None]) & (y[None] <= y1[sl, None]), axis=0)
    return inside


def pre_pass_size(W, H):
    """(height, width) of the pre-pass of a W x H image (its aspect kept)."""
    k = max(PRE_DIVISOR, math.sqrt(W * H) / PRE_SIDE)
    h = min(H, max(PRE_MIN, math.ceil(H / k)))
    w = min(W, max(PRE_MIN, int(round(W * h / H))))
    return h, w


def scale_for(Q):
    """The tolerance's scale for a measured Q: 1 up to Q_MAX, then Q_MAX / Q rounded down to a
    quarter octave, at least MIN_SCALE."""
    if not Q <= Q_MAX:           # also NaN / inf: the finest
        if not math.isfinite(Q):
            return MIN_SCALE
        k = math.ceil(-4.0 * math.log2(Q_MAX / Q) - 1e-9)
        return max(2.0 ** (-k / 4.0), MIN_SCALE)
    return 1.0


def measure_q(rgba, R, under=None):
    """Q of an image (H, W, 4) for source radiance R: inf for an image with opacity but no light,
    0 for an empty one.  under: the background a transparent film's image is measured over
    (its mean that of the image composited over it: what the image is seen as)."""
    a = np.asarray(rgba[..., 3], dtype=np.float64)
    rms_a = math.sqrt(float(np.mean(a * a)))
    mean = float(np.mean(np.asarray(rgba[..., :3], dtype=np.float64)))
    if under is not None:
        mean += float(np.mean(1.0 - a)) * float(np.mean(under))
    if rms_a == 0.0 or R == 0.0:
        return 0.0
    return R * rms_a / mean if mean > 0 else math.inf
