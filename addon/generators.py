# SPDX-License-Identifier: GPL-3.0-or-later
"""Cloud generators: layout rules of the base quadric and its perturbations (pure numpy).

No bpy here: the rules are unit-tested without Blender (tests/test_generators.py) and the
operators (operators/cloud.py) only copy a generated *spec* onto a cloud object.

``generate(kind, seed, size)`` returns a spec dict::

    {"kind", "seed", "size",
     "primitive": {"type": "ellipsoid", "radii": [a, b, c]},
     "bounds": None | {"min": [x, y, z], "max": [x, y, z]},   # object space
     "base_z": None | z,                  # flat base plane (object space), cumulus/fog kinds
     "perturbations": [{"name", "center", "radii", "rotation_z", "amplitude"}, ...],
     "material": {Blender property name of Object.fclouds: value},
     "atmosphere": None | {"layers": [{"altitude", "color", "attenuation"}, ...]}}

Lengths are object-space units (metres) and scale linearly with ``size`` (the horizontal
radius of the base). Density and noise frequency scale as 1/size, so optical depth and the
look of the texture do not depend on the size. Layout rules, by kind:

* cumulus (humilis < mediocris < congestus, flatter to taller): an ellipsoid clipped by the
  bounds at ``base_z`` (the flat base). Bumps sit on the upper part of the base; their radius
  grows with height (larger bulges at the top) and every bump's ellipsoid stays above the base
  plane (cz − rz ≥ base_z), so nothing bulges below it. Mediocris (about as tall as wide) and
  congestus (a tower, clearly taller than wide) have a crown bump for a domed top; congestus
  adds a second generation of smaller bumps on the top of the upper bumps (the cauliflower
  top), each centred just inside the surface of the form so far (attached, overlapping).
* stratus: a wide, thin ellipsoid sheet with broad low undulations on top and a few carving
  (positive-amplitude) holes; clipped flat below.
* cirrus: a thin base cancelled by a broad carving dent (the base alone has no density), with
  long, narrow, separate wisps along one streak direction (near local X) that carry all the
  density, each a chain of overlapping segments that runs straight and curls off at its tail (a
  mares' tail hook), thinning towards it; fine inverse noise stretched 8x along X (fibres
  along the streaks).
* fog bank: a wide low dome sitting on the ground (base_z = 0 at the object origin), soft edge,
  low density; it also sets up a layered atmosphere near the ground.
* smoke puff: a ball with bumps all around it (no flat base), grey albedo, finer noise.
* classic: the original seeded cumulus of ``fclouds.add_cloud`` (radii vector + bump count).
"""
import math
import random

import numpy as np

KINDS = (
    # id, label, description
    ("CLASSIC", "Cumulus (Classic)",
     "Ellipsoid with seeded bumps and a flattening dent (the original cumulus)"),
    ("CUMULUS_HUMILIS", "Cumulus Humilis",
     "Small fair-weather cumulus: wide, flat base, low rounded top"),
    ("CUMULUS_MEDIOCRIS", "Cumulus Mediocris",
     "Medium cumulus: flat base, as tall as wide, bigger bulges at the top"),
    ("CUMULUS_CONGESTUS", "Cumulus Congestus",
     "Towering cumulus: flat base, tall, cauliflower top of bumps on bumps"),
    ("STRATUS", "Stratus Sheet", "Wide thin grey sheet with gentle undulations"),
    ("CIRRUS", "Cirrus Wisps", "Thin fibrous wisps along one streak direction (inverse texture)"),
    ("FOG_BANK", "Fog Bank", "Low soft dome of fog on the ground; sets up a layered atmosphere"),
    ("SMOKE_PUFF", "Smoke Puff", "Round grey puff with bumps all around"),
)
KIND_IDS = tuple(k[0] for k in KINDS)


def _rng(kind, seed):
    return np.random.default_rng([int(seed), KIND_IDS.index(kind)])


def _pert(name, center, radii, amplitude, rotation_z=0.0):
    return {"name": name, "center": [float(v) for v in center],
            "radii": [float(v) for v in radii], "rotation_z": float(rotation_z),
            "amplitude": float(amplitude)}


def _material(**kw):
    m = {"material_type": "VOLUME", "density": 4.0, "edge": 0.25,
         "albedo": [0.95, 0.95, 0.95], "emission": [0.0, 0.0, 0.0],
         "phase_g": 0.6, "phase_g2": -0.3, "phase_blend": 0.2,
         "texture_type": "NOISE", "texture_mode": "PROPORTIONAL",
         "noise_frequency": 1.0, "noise_octaves": 4, "noise_gain": 0.5,
         "noise_lacunarity": 2.0, "noise_stretch": [1.0, 1.0, 1.0], "noise_resolution": 64}
    m.update(kw)
    return m


def _extent_bounds(primitive_radii, perts, base_z=None, margin=0.05):
    """Box holding the base ellipsoid and every growing bump (F > 0 outside both), clipped
    below at ``base_z``. Rotated bumps count with their largest radius."""
    r = np.asarray(primitive_radii, float)
    lo, hi = -r.copy(), r.copy()
    for p in perts:
        if p["amplitude"] >= 0:
            continue
        c = np.asarray(p["center"], float)
        pr = np.asarray(p["radii"], float)
        if p["rotation_z"]:   # exact half-extents of the ellipsoid rotated about Z
            ct, st = math.cos(p["rotation_z"]), math.sin(p["rotation_z"])
            pr = np.array([math.hypot(pr[0] * ct, pr[1] * st),
                           math.hypot(pr[0] * st, pr[1] * ct), pr[2]])
        lo = np.minimum(lo, c - pr)
        hi = np.maximum(hi, c + pr)
    pad = margin * float(np.max(hi - lo))
    lo, hi = lo - pad, hi + pad
    if base_z is not None:
        lo[2] = base_z
    return {"min": [float(v) for v in lo], "max": [float(v) for v in hi]}


def _upper_point(rng, radii, elev_lo, elev_hi, inset=0.85):
    """A point near the surface of the base ellipsoid at a random azimuth and an elevation
    (sin of the latitude) in [elev_lo, elev_hi]."""
    phi = rng.uniform(0.0, 2.0 * math.pi)
    s = rng.uniform(elev_lo, elev_hi)
    cr = math.sqrt(max(0.0, 1.0 - s * s))
    a, b, c = radii
    return np.array([a * cr * math.cos(phi), b * cr * math.sin(phi), c * s]) * inset, s


def _keep_above(center, radii, base_z, margin):
    """Raise a bump so its ellipsoid stays above the base plane: cz - rz >= base_z + margin;
    a bump whose centre is close to the plane is flattened instead of raised."""
    cz, rz = center[2], radii[2]
    floor = base_z + margin
    if cz - rz < floor:
        if cz - floor > 0.5 * rz:
            radii[2] = cz - floor
        else:
            center[2] = floor + rz
    return center, radii


CUMULUS = {
    # base radii (a, b, c), base plane (fraction of c below the centre), bumps,
    # bump radius at the bottom and the top (fractions of min(a, c)), amplitudes, elevation
    # range (sin of the latitude on the base), inset of the bump centres (fraction of the
    # base radii: < 1, so every centre is inside the base ellipsoid and the bump is attached)
    "CUMULUS_HUMILIS": dict(radii=(1.0, 0.8, 0.45), base=0.3, n=8, r=(0.28, 0.42),
                            amp=(0.6, 1.0), elev=(0.0, 0.75), inset=0.85, scale_r=1.0,
                            density=5.0, edge=0.25),
    # mediocris: about as tall as wide; a domed top of large bumps near the surface
    "CUMULUS_MEDIOCRIS": dict(radii=(0.8, 0.72, 0.95), base=0.45, n=12, r=(0.3, 0.55),
                              amp=(1.3, 2.0), elev=(0.1, 0.9), inset=0.92, scale_r=None,
                              crown=True,
                              density=5.0, edge=0.2),
    # congestus: a tower clearly taller than wide; the cauliflower top is added on it
    "CUMULUS_CONGESTUS": dict(radii=(0.62, 0.58, 1.6), base=0.3, n=12, r=(0.35, 0.65),
                              amp=(1.2, 1.8), elev=(0.15, 0.9), inset=0.92, scale_r=None,
                              crown=True,
                              density=6.0, edge=0.15),
}


def field(primitive_radii, perts, points, skip=None):
    """F of an ellipsoid base with ellipsoidal perturbations at ``points`` (..., 3), object
    space (docs/scene-format.md: F = Q + sum f_i max(Q_i, 0)^3, negative inside; rotated
    perturbations about Z). ``skip``: index of a perturbation to leave out."""
    pts = np.asarray(points, float)
    r = np.asarray(primitive_radii, float)
    F = ((pts / r) ** 2).sum(-1) - 1.0
    for i, p in enumerate(perts):
        if i == skip:
            continue
        d = pts - np.asarray(p["center"], float)
        t = p["rotation_z"]
        if t:
            ct, st = math.cos(t), math.sin(t)
            d = np.stack([ct * d[..., 0] + st * d[..., 1], -st * d[..., 0] + ct * d[..., 1],
                          d[..., 2]], -1)
        qi = 1.0 - ((d / np.asarray(p["radii"], float)) ** 2).sum(-1)
        F = F + p["amplitude"] * np.maximum(qi, 0.0) ** 3
    return F


def _surface_along(radii, perts, origin, direction, t_max, steps=64):
    """Distance from ``origin`` (inside the form, F < 0) along the unit ``direction`` to the
    surface F = 0 (the first crossing, bisected), or ``t_max`` if there is none before it."""
    ts = np.linspace(0.0, t_max, steps + 1)
    F = field(radii, perts, origin[None, :] + ts[:, None] * direction[None, :])
    out = np.nonzero(F >= 0.0)[0]
    if not out.size:
        return t_max
    k = int(out[0])
    if k == 0:
        return 0.0
    a, b = ts[k - 1], ts[k]
    for _ in range(30):
        m = 0.5 * (a + b)
        if field(radii, perts, origin + m * direction) < 0.0:
            a = m
        else:
            b = m
    return float(a)


def _cumulus(kind, rng):
    p = CUMULUS[kind]
    radii = np.array(p["radii"], float)
    a, b, c = radii
    base_z = -p["base"] * c
    margin = 0.02
    unit = a if p["scale_r"] else min(a, c)
    perts = []
    for i in range(p["n"]):
        centre, s = _upper_point(rng, radii, *p["elev"], inset=p["inset"])
        h = (s - p["elev"][0]) / (p["elev"][1] - p["elev"][0])   # 0 at the bottom .. 1 top
        r = (p["r"][0] + (p["r"][1] - p["r"][0]) * h) * unit * rng.uniform(0.85, 1.15)
        br = np.array([r * rng.uniform(0.9, 1.25), r * rng.uniform(0.9, 1.25), r * 0.9])
        amp = -rng.uniform(*p["amp"]) * (0.8 + 0.4 * h)
        centre, br = _keep_above(centre, br, base_z, margin * c)
        perts.append(_pert(f"bump.{i:03d}", centre, br, amp))
    if p.get("crown"):
        # the crown: the largest bump, near the top of the base, so the top is a dome
        # (highest in the middle) rather than a saddle between two side bumps
        r = p["r"][1] * unit * rng.uniform(1.05, 1.2)
        off = rng.uniform(-0.15, 0.15, size=2) * np.array([a, b])
        centre = np.array([off[0], off[1], c * p["inset"] * 0.95])
        br = np.array([r * rng.uniform(1.0, 1.2), r * rng.uniform(1.0, 1.2), r * 0.9])
        centre, br = _keep_above(centre, br, base_z, margin * c)
        perts.append(_pert(f"bump.{p['n']:03d}", centre, br, -rng.uniform(*p["amp"]) * 1.2))
    if kind == "CUMULUS_CONGESTUS":
        # cauliflower: smaller bumps on the upper surface of the upper bumps. Each one is
        # attached: its centre is put a fraction of its radius *inside* the surface of the
        # form built so far (found along a ray from the parent bump's centre), so it overlaps
        # its parent and its neighbours instead of floating above the outline.
        tops = sorted(perts, key=lambda q: -(q["center"][2] + q["radii"][2]))[:5]
        k = 0
        for t in tops:
            tc, tr = np.array(t["center"]), np.array(t["radii"])
            for _ in range(3):
                d, _s = _upper_point(rng, np.ones(3), 0.35, 0.95, inset=1.0)
                d /= np.linalg.norm(d)
                rr = float(np.min(tr)) * rng.uniform(0.5, 0.65)
                ts = _surface_along(radii, perts, tc, d, 3.0 * float(np.max(tr)))
                cc = tc + d * max(0.0, ts - 0.3 * rr)
                br = np.array([rr, rr, rr * 0.9])
                cc, br = _keep_above(cc, br, base_z, margin * c)
                perts.append(_pert(f"cauli.{k:03d}", cc, br, -rng.uniform(1.5, 2.2)))
                k += 1
    bounds = _extent_bounds(radii, perts, base_z)
    mat = _material(density=p["density"], edge=p["edge"], noise_frequency=1.2,
                    noise_octaves=5, phase_g=0.6, phase_g2=-0.3, phase_blend=0.2)
    return {"primitive": {"type": "ellipsoid", "radii": radii.tolist()}, "bounds": bounds,
            "base_z": float(base_z), "perturbations": perts, "material": mat,
            "atmosphere": None}


def _stratus(rng):
    radii = np.array([2.0, 1.6, 0.3])
    base_z = -0.6 * radii[2]
    perts = []
    for i in range(10):
        x, y = rng.uniform(-1.5, 1.5), rng.uniform(-1.2, 1.2)
        r = rng.uniform(0.45, 0.8)
        br = np.array([r * rng.uniform(0.9, 1.4), r * rng.uniform(0.9, 1.4), 0.16])
        c = np.array([x, y, 0.1])
        c, br = _keep_above(c, br, base_z, 0.0)
        perts.append(_pert(f"wave.{i:03d}", c, br, -rng.uniform(0.3, 0.6)))
    for i in range(3):   # thin patches
        c = np.array([rng.uniform(-1.4, 1.4), rng.uniform(-1.0, 1.0), 0.0])
        perts.append(_pert(f"thin.{i:03d}", c, (0.35, 0.3, 0.3), rng.uniform(0.5, 0.9)))
    mat = _material(density=6.0, edge=0.5, albedo=[0.85, 0.85, 0.87], noise_frequency=0.8,
                    noise_octaves=4, phase_g=0.5, phase_g2=-0.2, phase_blend=0.15)
    return {"primitive": {"type": "ellipsoid", "radii": radii.tolist()},
            "bounds": _extent_bounds(radii, perts, base_z), "base_z": float(base_z),
            "perturbations": perts, "material": mat, "atmosphere": None}


def _cirrus(rng):
    # A dent-carved base: the thin base ellipsoid is cancelled by a broad carving perturbation
    # (F = Q + 2 (1 - |x/2r|^2)^3 >= 0.84 everywhere inside it), so the base carries no density
    # at all and only the wisps (amplitude -2.2 .. -3.2, well below -0.84) make cloud: separate
    # thin streaks, the base only tapering them at its rim.
    radii = np.array([1.8, 0.8, 0.15])
    # main direction of the wisps (about Z): close to local X, along which the noise is stretched
    # into fibres (rotate the object to turn the streaks)
    streak = rng.uniform(-0.1, 0.1)
    along = np.array([math.cos(streak), math.sin(streak), 0.0])
    across = np.array([-math.sin(streak), math.cos(streak), 0.0])
    perts = [_pert("dent", (0.0, 0.0, 0.0), 2.0 * radii, 2.0)]
    # each wisp a chain of overlapping thin segments along a path that runs straight, then
    # curls off to one side at its tail (the hook of a mares' tail), thinning towards the tail
    n, k = 6, 5
    side = 1.0 if rng.random() < 0.5 else -1.0     # the wind shear curls every tail one way
    for i in range(n):
        t = (i / (n - 1) - 0.5) * 2.0 + rng.uniform(-0.12, 0.12)
        p = along * rng.uniform(-0.75, -0.5) + across * t * 0.45 + np.array(
            [0.0, 0.0, rng.uniform(-0.02, 0.03)])
        head = streak + rng.uniform(-0.1, 0.1)
        hook = side * rng.uniform(0.25, 0.45)
        seg = rng.uniform(0.3, 0.36)            # half-length of a segment
        w0 = rng.uniform(0.09, 0.12)
        amp = rng.uniform(2.2, 3.2)
        for j in range(k):
            f = j / (k - 1)
            ang = head + hook * f * f
            d = np.array([math.cos(ang), math.sin(ang), 0.0])
            w = w0 * (1.0 - 0.55 * f)
            perts.append(_pert(f"wisp.{i:03d}.{j}", p + d * seg, (seg, w, w), -amp * (1.0 - 0.25 * f),
                               rotation_z=ang))
            p = p + d * (0.6 * seg)
    # fine noise across the wisps (features ~1/16 of the base size, well inside a wisp's width)
    # stretched 8x along them: fibres
    mat = _material(density=12.0, edge=0.6, albedo=[0.97, 0.97, 1.0], texture_mode="INVERSE",
                    noise_frequency=16.0, noise_octaves=4, noise_gain=0.6, noise_resolution=96,
                    phase_g=0.7, phase_g2=-0.2, phase_blend=0.1, noise_stretch=[8.0, 1.0, 1.0])
    return {"primitive": {"type": "ellipsoid", "radii": radii.tolist()},
            "bounds": _extent_bounds(radii, perts), "base_z": None,
            "perturbations": perts, "material": mat, "atmosphere": None}


def _fog_bank(rng):
    radii = np.array([3.0, 2.0, 0.8])
    base_z = 0.0
    perts = []
    for i in range(10):
        c = np.array([rng.uniform(-2.4, 2.4), rng.uniform(-1.5, 1.5), 0.0])
        r = rng.uniform(0.6, 1.0)
        br = np.array([r * rng.uniform(1.0, 1.5), r, rng.uniform(0.2, 0.35)])
        c[2] = br[2] * rng.uniform(0.3, 0.8)
        c, br = _keep_above(c, br, base_z, 0.0)
        perts.append(_pert(f"roll.{i:03d}", c, br, -rng.uniform(0.3, 0.6)))
    mat = _material(density=2.5, edge=0.8, albedo=[0.95, 0.96, 0.98], noise_frequency=0.6,
                    noise_octaves=3, phase_g=0.3, phase_g2=-0.1, phase_blend=0.1)
    # low haze that thins out with altitude (world Z of the object origin = the ground)
    atm = {"layers": [
        {"altitude": 0.0, "color": [0.72, 0.76, 0.82], "attenuation": 0.06},
        {"altitude": 0.8, "color": [0.72, 0.76, 0.82], "attenuation": 0.02},
        {"altitude": 4.0, "color": [0.6, 0.7, 0.85], "attenuation": 0.0}]}
    return {"primitive": {"type": "ellipsoid", "radii": radii.tolist()},
            "bounds": _extent_bounds(radii, perts, base_z), "base_z": base_z,
            "perturbations": perts, "material": mat, "atmosphere": atm}


def _smoke(rng):
    radii = np.array([0.6, 0.6, 0.6])
    perts = []
    for i in range(14):
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        r = rng.uniform(0.28, 0.42)
        perts.append(_pert(f"puff.{i:03d}", v * 0.5, (r, r, r * rng.uniform(0.85, 1.1)),
                           -rng.uniform(0.8, 1.3)))
    mat = _material(density=5.0, edge=0.3, albedo=[0.55, 0.55, 0.57], noise_frequency=2.5,
                    noise_octaves=5, phase_g=0.3, phase_g2=-0.1, phase_blend=0.1)
    return {"primitive": {"type": "ellipsoid", "radii": radii.tolist()},
            "bounds": None, "base_z": None, "perturbations": perts, "material": mat,
            "atmosphere": None}


def _classic(seed, bumps, dims):
    """The original add_cloud layout (random.Random, kept bit for bit)."""
    a, b, c = dims
    rng = random.Random(seed)
    perts = []
    for i in range(bumps):
        if i == bumps - 1 and bumps >= 4:
            perts.append(_pert("base", (0.0, 0.0, -1.15 * c), (1.3 * a, 1.3 * b, 0.6 * c), 2.0))
            continue
        phi = rng.uniform(0.0, 2.0 * math.pi)
        cz = rng.uniform(-0.1, 0.95)
        sr = math.sqrt(max(0.0, 1.0 - cz * cz))
        centre = (a * sr * math.cos(phi) * 0.85, b * sr * math.sin(phi) * 0.85, c * cz * 0.8)
        r = rng.uniform(0.45, 0.9) * min(a, b, c) * 1.1
        radii = (r * rng.uniform(0.9, 1.2), r * rng.uniform(0.9, 1.2), r)
        perts.append(_pert(f"bump.{i:03d}", centre, radii, -rng.uniform(0.6, 1.4)))
    return {"primitive": {"type": "ellipsoid", "radii": [float(a), float(b), float(c)]},
            "bounds": None, "base_z": None, "perturbations": perts, "material": None,
            "atmosphere": None}


def _scaled(spec, s):
    def sc(v):
        return [float(x) * s for x in v]
    spec["primitive"]["radii"] = sc(spec["primitive"]["radii"])
    if spec["bounds"]:
        spec["bounds"] = {"min": sc(spec["bounds"]["min"]), "max": sc(spec["bounds"]["max"])}
    if spec["base_z"] is not None:
        spec["base_z"] = float(spec["base_z"]) * s
    for p in spec["perturbations"]:
        p["center"], p["radii"] = sc(p["center"]), sc(p["radii"])
    m = spec["material"]
    if m:
        m["density"] = m["density"] / s
        m["noise_frequency"] = m["noise_frequency"] / s
    if spec["atmosphere"]:
        for la in spec["atmosphere"]["layers"]:
            la["altitude"] *= s
            la["attenuation"] /= s
    return spec


def generate(kind, seed=1, size=1.0, bumps=12, dims=(2.0, 1.5, 1.0)):
    """Spec of a cloud of ``kind`` (see KINDS). Deterministic in (kind, seed, size).

    ``size`` (> 0) is the horizontal radius of the base in object units; ``bumps`` and
    ``dims`` are used by CLASSIC only."""
    if kind not in KIND_IDS:
        raise ValueError(f"unknown cloud kind {kind!r} (expected one of {', '.join(KIND_IDS)})")
    size = float(size)
    if not (math.isfinite(size) and size > 0):
        raise ValueError(f"size must be a finite number > 0, got {size}")
    if kind == "CLASSIC":
        spec = _classic(int(seed), int(bumps), tuple(float(v) for v in dims))
    else:
        rng = _rng(kind, seed)
        if kind.startswith("CUMULUS"):
            spec = _cumulus(kind, rng)
        elif kind == "STRATUS":
            spec = _stratus(rng)
        elif kind == "CIRRUS":
            spec = _cirrus(rng)
        elif kind == "FOG_BANK":
            spec = _fog_bank(rng)
        else:
            spec = _smoke(rng)
        spec = _scaled(spec, size)
        spec["material"]["noise_seed"] = int(seed) % (2 ** 31)
    spec.update(kind=kind, seed=int(seed), size=size)
    return spec


# --------------------------------------------------------------------------------------------
# spec -> scene description v1 (used by the tests, the bench and the docs' examples)

def perturbation_scene(p):
    """Scene-format perturbation of a spec perturbation (rotated ones as a quadric)."""
    if not p["rotation_z"]:
        return {"center": list(p["center"]), "radii": list(p["radii"]),
                "amplitude": p["amplitude"]}
    t = p["rotation_z"]
    R = np.array([[math.cos(t), -math.sin(t), 0.0], [math.sin(t), math.cos(t), 0.0],
                  [0.0, 0.0, 1.0]])
    A = R @ np.diag(1.0 / np.asarray(p["radii"], float) ** 2) @ R.T
    c = np.asarray(p["center"], float)
    Ac = A @ c
    q = {"xx": -A[0, 0], "yy": -A[1, 1], "zz": -A[2, 2], "xy": -2 * A[0, 1],
         "xz": -2 * A[0, 2], "yz": -2 * A[1, 2], "x": 2 * Ac[0], "y": 2 * Ac[1],
         "z": 2 * Ac[2], "c": 1.0 - float(c @ Ac)}
    return {"quadric": {k: float(v) for k, v in q.items()}, "amplitude": p["amplitude"]}


def material_scene(m):
    """Scene-format volume material of a spec material (Blender property names)."""
    tex = None
    if m.get("texture_type", "NOISE") == "NOISE":
        tex = {"type": "noise", "seed": int(m.get("noise_seed", 0)),
               "frequency": float(m["noise_frequency"]), "octaves": int(m["noise_octaves"]),
               "gain": float(m["noise_gain"]), "lacunarity": float(m["noise_lacunarity"]),
               "offset": [float(v) for v in m.get("noise_offset", (0.0, 0.0, 0.0))],
               "stretch": [float(v) for v in m.get("noise_stretch", (1.0, 1.0, 1.0))],
               "resolution": int(m["noise_resolution"])}
    return {"type": "volume", "density": float(m["density"]), "edge": float(m["edge"]),
            "albedo": list(m["albedo"]), "emission": list(m["emission"]), "texture": tex,
            "texture_mode": m["texture_mode"].lower(), "phase_g": float(m["phase_g"]),
            "phase_g2": float(m["phase_g2"]), "phase_blend": float(m["phase_blend"])}


def object_scene(spec, name="cloud", location=(0.0, 0.0, 0.0)):
    m = spec["material"] or _material()
    M = np.eye(4)
    M[:3, 3] = location
    d = {"name": name, "matrix_world": M.tolist(), "primitive": dict(spec["primitive"]),
         "perturbations": [perturbation_scene(p) for p in spec["perturbations"]],
         "material": material_scene(m)}
    if spec["bounds"]:
        d["bounds"] = {"min": list(spec["bounds"]["min"]), "max": list(spec["bounds"]["max"])}
    return d


def extent(spec):
    """(lo, hi) object-space box holding the cloud."""
    b = spec["bounds"] or _extent_bounds(spec["primitive"]["radii"], spec["perturbations"])
    return np.asarray(b["min"], float), np.asarray(b["max"], float)


def preview_scene(spec, width=64, height=36, sun_irradiance=3.0, elevation_deg=None):
    """A complete scene (camera framing the cloud from the front, slightly above -- thin high
    sheets, stratus and cirrus, from below as they are seen in the sky --, a default sun from
    the side and above, sky ambient) to look at or test one generated cloud."""
    if elevation_deg is None:
        elevation_deg = -20.0 if spec.get("kind") in ("STRATUS", "CIRRUS") else 12.0
    lo, hi = extent(spec)
    centre = (lo + hi) / 2.0
    radius = float(np.linalg.norm(hi - lo)) / 2.0
    fov = 40.0
    dist = radius / math.sin(math.radians(fov) / 2.0) * 0.8
    el = math.radians(elevation_deg)
    pos = centre + dist * np.array([0.0, -math.cos(el), math.sin(el)])
    sky = [0.35, 0.5, 0.8]
    scene = {
        "format": "functional-clouds", "version": 1,
        "camera": {"type": "perspective", "fov_y_deg": fov, "width": int(width),
                   "height": int(height), "position": pos.tolist(), "look_at": centre.tolist(),
                   "near": 0.01, "far": dist * 10.0},
        "background": sky,
        "objects": [object_scene(spec)],
        "lights": [{"type": "ambient", "color": [v * 0.6 for v in sky]},
                   {"type": "sun", "direction": [0.45, 0.35, -0.82], "color": [1.0, 0.97, 0.92],
                    "irradiance": float(sun_irradiance), "angle": 0.00918}],
        "render": {"samples_per_pixel": 1, "tolerance": 0.02, "transmittance_epsilon": 0.01},
    }
    if spec["atmosphere"]:
        scene["atmosphere"] = {"layers": spec["atmosphere"]["layers"]}
    return scene
