"""Bad input, found by mutation: scene files with a field or two changed at random (numbers
scaled by 1e-30 ... 1e30, set to 0, -1, NaN, inf, huge integers, strings, null, lists cut
short or doubled, keys removed).  Whatever the mutation, a user gets one of two things: a
SceneError naming the field (its JSON path) -- never another exception, a hang or a crash --
or an image with every value finite, alpha and transmittance within [0, 1].

Fuzzing of this kind found: an ellipsoid 2 x 1.5 x 1e-6 rendering NaN in every pixel, a bulge
1e-9 thin putting NaN where rays met it (both now refused: radii within 1e5 of each other), a
dent 2e-4 thin multiplying the samples 2000-fold, a noise of frequency 2.2e8 hanging a 12 x 7
render (both now cheap), and a bulge 1e9 units away spreading the light grid over 1e9 units
(noted, not fixed: the lighting of one object whose parts lie that far apart)."""

import copy
import json
import math
import random
import signal
from pathlib import Path

import numpy as np
import pytest

import fclouds
from fclouds import scene as S
from fclouds.errors import SceneError

from reference import look_at

ROOT = Path(__file__).resolve().parent.parent
CASES = 600
SECONDS = 60            # a render of 12 x 7 pixels taking longer than this is a hang

VALUES = [0, -1, 1, 0.5, -0.5, 1e308, -1e308, 1e-308, 5e-324, math.nan, math.inf, -math.inf,
          1e9, -1e9, 2 ** 63, -2 ** 63, 2 ** 31, True, False, "x", "", None, [], {}, [1],
          [0, 0, 0], [1e300, 1e300, 1e300], [math.nan] * 3, [0, 0, 0, 0], 1e-9, 1e6, -1e6, 3, 7]


def _bases():
    """The example cumulus (textured, sun-lit), and a small scene with a bulging volume, an
    opaque phong ground, a point light, the occluded sky, fog and atmosphere layers."""
    with open(ROOT / "examples" / "cumulus.json") as f:
        cumulus = json.load(f)
    small = {
        "format": "functional-clouds", "version": 1,
        "camera": {"type": "perspective", "fov_y_deg": 45.0, "width": 12, "height": 7,
                   "matrix_world": look_at((0, -7, 1.5), (0, 0, 0.3)), "near": 0.05, "far": 200.0},
        "objects": [
            {"name": "cloud", "primitive": {"type": "ellipsoid", "radii": [1.6, 1.2, 0.8]},
             "perturbations": [{"center": [0.7, 0.1, 0.5], "radii": [0.6, 0.5, 0.5], "amplitude": -1.5},
                               {"center": [-0.6, 0.0, 0.2], "radii": [0.5, 0.5, 0.4], "amplitude": 0.8}],
             "material": {"type": "volume", "density": 3.0, "edge": 0.2, "albedo": [0.9, 0.9, 0.9],
                          "texture": {"type": "noise", "seed": 2, "frequency": 2.0, "octaves": 3,
                                      "resolution": 16}}},
            {"name": "ground", "primitive": {"type": "plane", "normal": [0, 0, 1], "offset": -1.2},
             "bounds": {"min": [-6, -6, -2], "max": [6, 6, 2]},
             "material": {"type": "surface", "color": [0.4, 0.5, 0.3], "shading": "phong"}}],
        "lights": [{"type": "sun", "direction": [0.4, 0.3, -0.8], "irradiance": 3.0},
                   {"type": "point", "position": [2.5, -2.0, 2.5], "power": 200.0},
                   {"type": "ambient", "color": [0.2, 0.25, 0.3], "occlusion": True}],
        "background": [0.3, 0.4, 0.6],
        "atmosphere": {"fog": {"type": "exp", "density": 0.02, "color": [0.7, 0.7, 0.8]},
                       "layers": [{"altitude": -2.0, "color": [0.8, 0.7, 0.6], "attenuation": 0.05},
                                  {"altitude": 1.0, "color": [0.6, 0.7, 0.8], "attenuation": 0.01}]},
        "render": {"tolerance": 0.05}}
    S.validate(small)                          # the bases themselves are valid
    S.validate(cumulus, base_dir=ROOT / "examples")
    return [cumulus, small]


def _paths(o, p=()):
    yield p
    if isinstance(o, dict):
        for k, v in o.items():
            yield from _paths(v, p + (k,))
    elif isinstance(o, list):
        for i, v in enumerate(o):
            yield from _paths(v, p + (i,))


def _mutate(d, rng):
    spots = [p for p in _paths(d) if p]
    for _ in range(rng.choice([1, 1, 1, 2, 3])):
        p = rng.choice(spots)
        try:
            parent = d
            for k in p[:-1]:
                parent = parent[k]
            key = p[-1]
            cur = parent[key]
        except (KeyError, IndexError, TypeError):
            continue                            # an earlier mutation removed the spot
        r = rng.random()
        number = isinstance(cur, (int, float)) and not isinstance(cur, bool)
        if r < 0.1 and isinstance(parent, dict):
            del parent[key]
        elif r < 0.5 and number:
            parent[key] = rng.choice([cur * rng.choice([-1, 0, 1e-8, 1e8, 1e30, 1e-30, 2, 0.5]),
                                      cur + rng.choice([-1, 1, 1e-12]), rng.choice(VALUES)])
        elif r < 0.6 and isinstance(cur, list):
            parent[key] = rng.choice([cur[:-1], cur + cur[:1], [], [cur], cur * 2])
        elif r < 0.7 and isinstance(cur, list) and cur and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in cur):
            j = rng.randrange(len(cur))
            cur[j] = cur[j] * rng.choice([1e-5, 1e-4, 1e-3, 1e3, 1e4, 1e5, -1])
        else:
            parent[key] = copy.deepcopy(rng.choice(VALUES))
    return d


class _Hang(Exception):
    pass


def _alarm(*_):
    raise _Hang()


@pytest.mark.parametrize("chunk", range(4))
def test_mutated_scenes_are_refused_by_field_or_render_finite(chunk):
    bases = _bases()
    rng = random.Random(20261225 + chunk)
    old = signal.signal(signal.SIGALRM, _alarm)
    rendered = refused = 0
    try:
        for case in range(CASES // 4):
            data = _mutate(copy.deepcopy(rng.choice(bases)), rng)
            text = json.dumps(data, allow_nan=True)
            what = f"case {chunk}.{case}: {text[:2000]}"
            try:
                signal.alarm(SECONDS)
                try:
                    scene = S.loads(text, base_dir=ROOT / "examples")
                except SceneError as e:
                    assert e.path and str(e).startswith(e.path) and "Traceback" not in str(e), what
                    refused += 1
                    continue
                # fine tolerances are slow by request (the hard-case suite covers their numbers);
                # threads, so that one process holds the render the alarm interrupts
                r = scene["render"]
                r["tolerance"] = max(r["tolerance"], 1e-3)
                r["parallel"] = "threads"
                res = fclouds.render_scene(scene, base_dir=ROOT / "examples", width=12, height=7)
            except _Hang:
                pytest.fail(f"no answer in {SECONDS} s: {what}")
            finally:
                signal.alarm(0)
            rgba, T = np.asarray(res.rgba), np.asarray(res.transmittance)
            assert np.all(np.isfinite(rgba)) and np.all(np.isfinite(T)), what
            assert rgba[..., :3].min() >= 0.0, what
            assert 0.0 <= rgba[..., 3].min() and rgba[..., 3].max() <= 1.0 + 1e-6, what
            assert 0.0 <= T.min() and T.max() <= 1.0 + 1e-6, what
            rendered += 1
    finally:
        signal.signal(signal.SIGALRM, old)
    # the mutations reach both outcomes (a fuzz that only ever tripped the validator would
    # test nothing of the renderer)
    assert rendered >= 5 and refused >= 5, (rendered, refused)
