"""Cross-check against Cycles: a sun-lit homogeneous ellipsoid, single scattering, 96 x 54.

Cycles renders the scene (tests/cycles_crosscheck_scene.py, in a subprocess with the bpy wheel)
twice with different seeds; their difference measures its noise.  Compared with it:

* ``test_lighting_reference_matches_cycles`` -- an independent single-scattering integrator written
  here (exact ray/ellipsoid chords, midpoint quadrature) using ``fclouds.lighting.LightRig`` for the
  in-scattering; checks the unit and phase conventions (docs/lighting.md);
* ``test_render_scene_matches_cycles`` -- ``fclouds.render_scene`` on the equivalent scene
  description; skipped until the renderer supports sun lights;
* ``test_soft_edged_perturbed_cloud_matches_cycles`` -- a second cloud whose density varies with F
  (sigma0 clamp(-F/w, 0, 1), an ellipsoid with one bulge; Cycles builds the same F with math nodes),
  albedo 0.9, g = 0.5, through ``fclouds.render_scene``.

Set FCLOUDS_CYCLES_SAMPLES to change the sample count (default 512 per render).
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
W, H = 96, 54
FOV = 30.0
RADII = [1.0, 0.8, 0.6]
SIGMA, ALBEDO, G = 2.0, 1.0, 0.3
SUN_DIR = [0.4, 0.3, -0.866]
E = 3.0
CAM_POS = np.array([0.0, -5.0, 0.8])


def look_at(pos, target, up=(0.0, 0.0, 1.0)):
    """Blender camera matrix: looks down its local -Z, +Y up."""
    f = np.asarray(target, float) - pos
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = r, u, -f, pos
    return M


CAM = look_at(CAM_POS, [0.0, 0.0, 0.0])


def _bpy_python():
    """A Python with bpy: FCLOUDS_BPY_PYTHON, else this interpreter if it can import bpy."""
    exe = os.environ.get("FCLOUDS_BPY_PYTHON") or sys.executable
    try:
        r = subprocess.run([exe, "-c", "import bpy"], capture_output=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return exe if r.returncode == 0 else None


def _render_cycles(d, params, samples):
    """Two Cycles renders (seeds 1, 2) of params: (mean image, per-pixel noise = half difference)."""
    exe = _bpy_python()
    if exe is None:
        pytest.skip("no Python with the bpy wheel (set FCLOUDS_BPY_PYTHON)")
    imgs = []
    for seed in (1, 2):
        p = dict(params, samples=samples, seed=seed)
        pj = d / f"params{seed}.json"
        pj.write_text(json.dumps(p))
        out = d / f"cycles{seed}.npy"
        env = dict(os.environ, HOME=str(d))          # isolated Blender user config
        r = subprocess.run([exe, str(HERE / "cycles_crosscheck_scene.py"), str(pj), str(out)],
                           capture_output=True, text=True, timeout=1800, env=env)
        if r.returncode != 0 or not out.exists():
            pytest.fail(f"Cycles render failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
        imgs.append(np.load(out).astype(np.float64))
    a, b = imgs
    mean = 0.5 * (a + b)
    noise = 0.5 * np.abs(a - b)          # ~ standard deviation of the mean image, per pixel
    return mean, noise


def _samples():
    return int(os.environ.get("FCLOUDS_CYCLES_SAMPLES", "512"))


@pytest.fixture(scope="module")
def cycles(tmp_path_factory):
    params = {"width": W, "height": H, "camera_matrix": CAM.tolist(), "fov_y_deg": FOV,
              "radii": RADII, "sigma": SIGMA, "albedo": ALBEDO, "g": G, "sun_direction": SUN_DIR,
              "irradiance": E}
    return _render_cycles(tmp_path_factory.mktemp("cycles"), params, _samples())


def camera_rays(sub=4):
    """World ray origins/dirs of sub x sub stratified samples per pixel (Blender's camera model)."""
    t = math.tan(math.radians(FOV) / 2)
    o = (np.arange(sub) + 0.5) / sub
    px, py = np.meshgrid(np.arange(W), np.arange(H))
    xs = (px[..., None, None] + o[None, None, :, None]) / W * 2 - 1
    ys = 1 - (py[..., None, None] + o[None, None, None, :]) / H * 2
    xs, ys = np.broadcast_arrays(xs, ys)
    dc = np.stack([xs * t * W / H, ys * t, -np.ones_like(xs)], axis=-1).reshape(-1, 3)
    d = dc @ CAM[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(CAM_POS, d.shape), d, sub


def reference_render(steps=120):
    from fclouds.lighting import LightRig
    R = np.array(RADII)

    def density(p):
        return np.where(((p / R) ** 2).sum(1) < 1.0, SIGMA, 0.0)

    light = {"type": "sun", "direction": SUN_DIR, "color": [1, 1, 1], "irradiance": E, "angle": 0.0}
    rig = LightRig([light], density, (-R, R), {"tolerance": 0.005})
    o, d, sub = camera_rays()
    # chord through the ellipsoid: |(o + t d)/R|^2 = 1
    oo, dd = o / R, d / R
    A = (dd * dd).sum(1)
    B = 2 * (oo * dd).sum(1)
    C = (oo * oo).sum(1) - 1
    disc = B * B - 4 * A * C
    hit = disc > 0
    sq = np.sqrt(np.where(hit, disc, 0))
    t0 = (-B - sq) / (2 * A)
    t1 = (-B + sq) / (2 * A)
    L = np.zeros(len(d))
    idx = np.nonzero(hit)[0]
    h = (t1[idx] - t0[idx]) / steps
    for k in range(steps):
        t = t0[idx] + (k + 0.5) * h
        p = o[idx] + t[:, None] * d[idx]
        S = rig.inscatter(p, d[idx], G)[:, 0]
        # exact segment weight: Int_cell sigma e^{-sigma s} ds with the midpoint's S
        seg = np.exp(-SIGMA * k * h) * -np.expm1(-SIGMA * h)
        L[idx] += ALBEDO * S * seg
    img = L.reshape(H, W, sub * sub).mean(-1)
    return np.repeat(img[..., None], 3, axis=-1)


def compare(ours, cyc, noise):
    """Relative total, its noise, RMSE/mean and the noise's, over all pixels and over the interior
    (pixels whose 3 x 3 neighbourhood is all inside the silhouette: no anti-aliasing differences)."""
    m = cyc.mean()
    rel_sum = abs(ours.sum() - cyc.sum()) / cyc.sum()
    noise_sum = math.sqrt((noise ** 2).sum()) / cyc.sum()
    rmse = math.sqrt(((ours - cyc) ** 2).mean()) / m
    noise_rmse = math.sqrt((noise ** 2).mean()) / m
    lum = cyc.sum(-1) > 0
    inner = lum.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            inner &= np.roll(np.roll(lum, dy, 0), dx, 1)
    mi = cyc[inner].mean()
    rmse_in = math.sqrt(((ours - cyc)[inner] ** 2).mean()) / mi
    noise_in = math.sqrt((noise[inner] ** 2).mean()) / mi
    return rel_sum, noise_sum, rmse, noise_rmse, rmse_in, noise_in


def check(name, ours, cyc, noise):
    rel_sum, noise_sum, rmse, noise_rmse, rmse_in, noise_in = compare(ours, cyc, noise)
    print(f"\n{name} vs Cycles: total {rel_sum:.4f} (noise {noise_sum:.4f}); RMSE/mean all pixels "
          f"{rmse:.4f} (Cycles noise {noise_rmse:.4f}), interior {rmse_in:.4f} (noise {noise_in:.4f})")
    assert rel_sum < 0.015 + 3 * noise_sum
    assert rmse_in < math.sqrt(noise_in ** 2 + 0.02 ** 2)
    # the silhouette adds anti-aliasing differences (16 samples against Cycles' hundreds)
    assert rmse < math.sqrt(noise_rmse ** 2 + 0.08 ** 2)


def test_lighting_reference_matches_cycles(cycles):
    cyc, noise = cycles
    check("LightRig reference", reference_render(), cyc, noise)


def crosscheck_scene(spp=16):
    return {
        "format": "functional-clouds", "version": 1,
        "camera": {"type": "perspective", "fov_y_deg": FOV, "width": W, "height": H,
                   "matrix_world": CAM.tolist(), "near": 0.01, "far": 100.0},
        "objects": [{"name": "cloud", "primitive": {"type": "ellipsoid", "radii": RADII},
                     "material": {"type": "volume", "density": SIGMA, "edge": 0.0,
                                  "albedo": [ALBEDO] * 3, "phase_g": G}}],
        "background": [0.0, 0.0, 0.0],
        "lights": [{"type": "sun", "direction": SUN_DIR, "color": [1.0, 1.0, 1.0], "irradiance": E,
                    "angle": 0.0}],
        "render": {"samples_per_pixel": spp, "tolerance": 1e-3},
    }


def test_render_scene_matches_cycles(cycles):
    fclouds = pytest.importorskip("fclouds")
    if not hasattr(fclouds, "render_scene"):
        pytest.skip("fclouds.render_scene does not exist yet")
    supported = getattr(getattr(fclouds, "renderer", None), "SUPPORTED_LIGHTS", None)
    if supported is not None and "sun" not in supported:
        pytest.skip("fclouds.render_scene does not support sun lights yet (renderer.SUPPORTED_LIGHTS)")
    from fclouds import scene as scene_mod
    scene = scene_mod.validate(crosscheck_scene())
    res = fclouds.render_scene(scene)
    ours = np.asarray(res.rgba[..., :3], dtype=np.float64)
    if supported is None and not np.any(ours > 0):
        pytest.skip("fclouds.render_scene ignores sun lights (black image; "
                    "set renderer.SUPPORTED_LIGHTS once they are supported)")
    cyc, noise = cycles
    check("render_scene", ours, cyc, noise)


# -------------------------------------------------------------------------------------------------
# Second cloud: density varying with F (soft edge and one bulge)

SOFT_SIGMA, SOFT_EDGE, SOFT_ALBEDO, SOFT_G = 3.0, 0.35, 0.9, 0.5
SOFT_PERTS = [{"center": [0.45, 0.0, 0.35], "radii": [0.55, 0.5, 0.45], "amplitude": -1.5}]


def soft_F(p):
    """F of the soft cloud from docs/scene-format.md: ellipsoid + a bulge (negative amplitude)."""
    F = ((p / np.array(RADII)) ** 2).sum(-1) - 1.0
    for pt in SOFT_PERTS:
        q = 1.0 - (((p - np.array(pt["center"])) / np.array(pt["radii"])) ** 2).sum(-1)
        F = F + pt["amplitude"] * np.maximum(q, 0.0) ** 3
    return F


def soft_box():
    """Half extents of a box enclosing F <= 0 (sampled finely, + 5 % and a margin)."""
    g = np.linspace(-2.0, 2.0, 161)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    inside = p[soft_F(p) <= 0]
    return (np.abs(inside).max(0) * 1.05 + 0.05).tolist()


@pytest.fixture(scope="module")
def cycles_soft(tmp_path_factory):
    params = {"width": W, "height": H, "camera_matrix": CAM.tolist(), "fov_y_deg": FOV,
              "radii": RADII, "sigma": SOFT_SIGMA, "albedo": SOFT_ALBEDO, "g": SOFT_G,
              "sun_direction": SUN_DIR, "irradiance": E, "edge": SOFT_EDGE,
              "perturbations": SOFT_PERTS, "box": soft_box()}
    return _render_cycles(tmp_path_factory.mktemp("cycles_soft"), params, _samples())


def soft_scene(spp=16):
    sc = crosscheck_scene(spp)
    sc["objects"] = [{"name": "soft", "primitive": {"type": "ellipsoid", "radii": RADII},
                      "perturbations": SOFT_PERTS,
                      "material": {"type": "volume", "density": SOFT_SIGMA, "edge": SOFT_EDGE,
                                   "albedo": [SOFT_ALBEDO] * 3, "phase_g": SOFT_G}}]
    return sc


def test_soft_edged_perturbed_cloud_matches_cycles(cycles_soft):
    """sigma = sigma0 clamp(-F/w, 0, 1), F an ellipsoid with one bulge, albedo 0.9, g = 0.5.

    Cycles computes the same density with math nodes from the object-space position
    (tests/cycles_crosscheck_scene.py), so the comparison checks our F, soft edge, perturbation and
    albedo conventions as well as the light.  Same bounds as the hard-edged cloud (check()): beyond
    Cycles' measured noise, 1.5 % on the total and 2 % RMSE/mean in the interior -- our documented
    light-grid error (docs/lighting.md: RMS dT 0.0014 at the light tolerance 0.01 render_scene
    uses) plus the marching tolerance -- and 8 % over all pixels (faint rim pixels, 16 samples per
    pixel against Cycles' 512).  Measured (512 samples): total 0.15 % (noise 0.01 %), interior
    1.8 % (noise 0.6 %), all pixels 6.1 % (noise 1.9 %)."""
    import fclouds
    from fclouds import scene as scene_mod
    cyc, noise = cycles_soft
    assert cyc.mean() > 1e-3                         # the cloud is really lit and in view
    res = fclouds.render_scene(scene_mod.validate(soft_scene()))
    ours = np.asarray(res.rgba[..., :3], dtype=np.float64)
    check("render_scene (soft, perturbed)", ours, cyc, noise)
