"""Scene builders for the speed-vs-error benchmark (issue 5).

Every builder returns a *normalized* scene dict (``fclouds.scene.validate``) at the requested image
size; ``BASE_DIR`` is the directory textures are resolved against (none of these scenes uses a
``.npy`` grid, so any directory works).

    demo        examples/cumulus.json: sun-lit, self-shadowed, textured (Perlin-Worley noise)
    target      issue 5's untextured cumulus: ellipsoid 2 x 1.5 x 1, 12 bulges, soft edge, sigma0 = 4,
                sun-lit (isotropic phase, single scattering)
    storm       the demo with density x 50
    blobs1000   a cloud made of 1000 small bulges around a small core, the same volume as `target`
    wispy       a thin shell (the inside carved out), inverse texture, low density
    fog         the demo cloud plus a second one, exp fog and a layered atmosphere
    inside      the camera inside the demo cloud
    blobs(n)    n bulges at the volume of `target` (scaling against perturbation count)
"""

import copy
import hashlib
import json
import math
from pathlib import Path

import numpy as np

from fclouds import scene as sc

ROOT = Path(__file__).resolve().parent.parent
BASE_DIR = ROOT / "examples"
CACHE = Path(__file__).resolve().parent / "cache"

# the demo's lights (as in examples/cumulus.json); used when the example file has no sun
SUN = {"type": "sun", "direction": [0.45, 0.55, -0.7], "color": [1.0, 0.97, 0.9], "irradiance": 3.0}
AMBIENT = {"type": "ambient", "color": [0.25, 0.32, 0.45]}


#: render.parallel for every scene built here (speed_vs_error.py --parallel), None: the scene's own
PARALLEL = None


def _finish(data, width, height, **render):
    data = copy.deepcopy(data)
    data["camera"]["width"], data["camera"]["height"] = int(width), int(height)
    r = dict(data.get("render") or {})
    if PARALLEL is not None:
        r["parallel"] = PARALLEL
    r.update(render)
    data["render"] = r
    return sc.validate(data, base_dir=BASE_DIR)


def _demo_raw():
    data = json.loads((BASE_DIR / "cumulus.json").read_text())
    if not any(li["type"] == "sun" for li in data.get("lights", [])):
        data["lights"] = [copy.deepcopy(SUN)] + [li for li in data.get("lights", [])
                                                 if li["type"] != "ambient"] + [copy.deepcopy(AMBIENT)]
    return data


def demo(width=320, height=180, **render):
    return _finish(_demo_raw(), width, height, **render)


def _target_raw():
    d = _demo_raw()
    obj = d["objects"][0]
    bulges = [p for p in obj["perturbations"] if p["amplitude"] < 0][:12]
    obj["perturbations"] = bulges
    m = obj["material"]
    m["texture"] = None
    m["density"] = 4.0
    m["edge"] = 0.25
    m["phase_g"] = m["phase_g2"] = m["phase_blend"] = 0.0
    obj["name"] = "target"
    d["render"] = dict(d.get("render") or {}, multiple_scattering=None)   # single scattering
    return d


def target(width=320, height=180, **render):
    return _finish(_target_raw(), width, height, **render)


def storm(width=320, height=180, **render):
    d = _demo_raw()
    d["objects"][0]["material"]["density"] *= 50.0
    return _finish(d, width, height, **render)


def wispy(width=320, height=180, **render):
    d = _demo_raw()
    obj = d["objects"][0]
    # a thin shell: the base ellipsoid with its inside carved out by one big dent
    obj["perturbations"] = [{"center": [0.0, 0.0, 0.0], "radii": [1.85, 1.35, 0.87], "amplitude": 40.0}]
    obj["bounds"] = None
    m = obj["material"]
    m["density"] = 1.5
    m["edge"] = 0.05
    m["texture_mode"] = "inverse"
    m["texture"] = dict(m["texture"], frequency=3.0, octaves=5, seed=11)
    return _finish(d, width, height, **render)


def fog(width=320, height=180, **render):
    d = _demo_raw()
    second = copy.deepcopy(d["objects"][0])
    second["name"] = "far_cumulus"
    second["matrix_world"] = [[0.8, 0, 0, -3.5], [0, 0.8, 0, 6.0], [0, 0, 0.8, 0.6], [0, 0, 0, 1]]
    second["material"]["texture"] = dict(second["material"]["texture"], seed=5)
    d["objects"].append(second)
    d["atmosphere"] = {
        "fog": {"type": "exp", "color": [0.55, 0.62, 0.75], "start": 3.0, "end": 100.0, "density": 0.04},
        "layers": [{"altitude": -2.0, "color": [0.5, 0.55, 0.7], "attenuation": 0.06},
                   {"altitude": 1.0, "color": [0.45, 0.55, 0.8], "attenuation": 0.03},
                   {"altitude": 6.0, "color": [0.4, 0.5, 0.8], "attenuation": 0.0}]}
    return _finish(d, width, height, **render)


def inside(width=320, height=180, **render):
    d = _demo_raw()
    d["camera"] = {"type": "perspective", "fov_y_deg": 60.0, "position": [-0.6, -0.2, 0.35],
                   "look_at": [1.5, 0.6, 0.5], "near": 0.01, "far": 200.0,
                   "width": width, "height": height}
    d["objects"][0]["material"]["density"] = 2.0
    return _finish(d, width, height, **render)


# ---------------------------------------------------------------------------------------------
def _volume_inside(obj_spec, n=120000, seed=1):
    """Monte-Carlo volume of {F <= 0} of one object spec (object space)."""
    from fclouds.objects import CompiledObject
    o = CompiledObject(0, obj_spec)
    lo, hi = o.box
    lo, hi = np.maximum(lo, -4), np.minimum(hi, 4)
    rng = np.random.default_rng(seed)
    p = lo + rng.random((n, 3)) * (hi - lo)
    inside = np.zeros(n, dtype=bool)
    for a in range(0, n, 8192):
        inside[a:a + 8192] = o.F(p[a:a + 8192]) <= 0
    return float(np.prod(hi - lo) * inside.mean())


def _blob_perts(n, scale, seed=7):
    """n bulges with centres spread through the 2 x 1.5 x 1 ellipsoid (upper part favoured)."""
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        q = rng.uniform(-1, 1, (4 * n, 3))
        q = q[np.sum(q * q, axis=1) <= 1.0]
        q = q[q[:, 2] > -0.6]
        pts.extend(q.tolist())
    c = np.array(pts[:n]) * np.array([2.0, 1.5, 1.0])
    r = scale * (2.0 * 1.5 * 1.0 / n) ** (1.0 / 3.0) * rng.uniform(0.7, 1.3, n)
    # base core 0.8 x 0.6 x 0.4: each bulge's amplitude lifts F at its centre to about -1.5
    qc = np.sum((c / np.array([0.8, 0.6, 0.4])) ** 2, axis=1) - 1.0
    amp = -(np.maximum(qc, 0.0) + 1.5)
    return [{"center": [round(float(v), 4) for v in c[i]], "radii": [round(float(r[i]), 4)] * 3,
             "amplitude": round(float(amp[i]), 4)} for i in range(n)]


def _blob_raw(n, scale):
    d = _target_raw()
    obj = d["objects"][0]
    obj["name"] = f"blobs{n}"
    obj["primitive"] = {"type": "ellipsoid", "radii": [0.8, 0.6, 0.4]}
    obj["perturbations"] = _blob_perts(n, scale)
    obj["bounds"] = None
    return d


def blob_scale(n):
    """Radius factor of the bulges such that the cloud's volume equals the target's (cached)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / "blob_scales.json"
    table = json.loads(path.read_text()) if path.exists() else {}
    key = str(n)
    if key in table:
        return table[key]
    goal = _volume_inside(_target_raw()["objects"][0])
    lo, hi = 0.2, 3.0
    for _ in range(12):
        mid = math.sqrt(lo * hi)
        v = _volume_inside(_blob_raw(n, mid)["objects"][0])
        lo, hi = (mid, hi) if v < goal else (lo, mid)
    table[key] = math.sqrt(lo * hi)
    table[f"volume_{n}"] = _volume_inside(_blob_raw(n, table[key])["objects"][0])
    table["volume_target"] = goal
    path.write_text(json.dumps(table, indent=1))
    return table[key]


def blobs(n, width=320, height=180, **render):
    return _finish(_blob_raw(n, blob_scale(n)), width, height, **render)


def blobs1000(width=320, height=180, **render):
    return blobs(1000, width, height, **render)


def dense(factor, width=320, height=180, **render):
    """The target cloud with its density times factor (scaling against density)."""
    d = _target_raw()
    d["objects"][0]["material"]["density"] *= factor
    return _finish(d, width, height, **render)


SCENES = {
    "target": target,
    "demo": demo,
    "storm": storm,
    "blobs1000": blobs1000,
    "wispy": wispy,
    "fog": fog,
    "inside": inside,
}


def scene_hash(scene, extra=""):
    """Key of a scene (normalized dict) for caches: sha256 of its canonical JSON."""
    text = json.dumps(scene, sort_keys=True, separators=(",", ":")) + extra
    return hashlib.sha256(text.encode()).hexdigest()[:16]
