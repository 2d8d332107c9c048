"""The tolerance held against the image's brightness (brightness.py): the scale of the tolerance
for a measured Q, the pre-pass's size, and R for simple scenes by hand."""

import math

import numpy as np
import pytest

from fclouds import brightness
from fclouds import scene as sc
from fclouds.objects import compile_scene

from reference import look_at


@pytest.mark.parametrize("q", [0.0, 0.5, 2.0, 2.01, 3.9, 4.0, 7.3, 40.0, 63.9, 64.0, 1e3])
def test_scale_brings_q_under_the_bound_within_a_quarter_octave(q):
    """What a user relies on: the tolerance is made at least as fine as Q_MAX / Q asks, and at
    most a quarter octave finer (no more work than that), never finer than MIN_SCALE; images
    whose Q is within the bound keep their tolerance."""
    s = brightness.scale_for(q)
    if q <= brightness.Q_MAX:
        assert s == 1.0
        return
    need = brightness.Q_MAX / q
    if need >= brightness.MIN_SCALE:
        assert need * 2 ** -0.25 - 1e-12 <= s <= need + 1e-12
        assert abs(math.log2(s) * 4 - round(math.log2(s) * 4)) < 1e-9    # quarter octaves
    else:
        assert s == brightness.MIN_SCALE
    assert brightness.scale_for(math.inf) == brightness.MIN_SCALE
    assert brightness.scale_for(math.nan) == brightness.MIN_SCALE


@pytest.mark.parametrize("W,H", [(1, 1), (7, 3), (32, 32), (320, 180), (1920, 1080), (3840, 2160),
                                 (10000, 40)])
def test_pre_pass_size(W, H):
    """Never larger than the image, at least PRE_MIN a side where the image has it, about its
    aspect, and at most about PRE_SIDE^2 pixels for large images."""
    h, w = brightness.pre_pass_size(W, H)
    assert 1 <= h <= H and 1 <= w <= W
    assert h >= min(H, brightness.PRE_MIN) and w >= min(W, brightness.PRE_MIN)
    if W * H >= (8 * brightness.PRE_SIDE) ** 2:
        assert w * h <= 1.2 * brightness.PRE_SIDE ** 2 + 2 * brightness.PRE_MIN * max(w, h)
    if min(W, H) >= 8 * brightness.PRE_MIN:
        assert abs((w / h) / (W / H) - 1.0) < 0.05


def _scene(lights, material):
    cam = {"type": "perspective", "fov_y_deg": 30.0, "width": 16, "height": 16,
           "matrix_world": look_at((0, -5, 0), (0, 0, 0))}
    obj = {"primitive": {"type": "ellipsoid", "radii": [1.0, 1.0, 1.0]}, "material": material}
    return sc.validate({"format": "functional-clouds", "version": 1, "camera": cam,
                        "objects": [obj], "lights": lights})


def test_source_radiance_by_hand():
    """R = albedo x (sun E / 4 pi + point P / (4 pi)^2 / d^2 at the box + ambient) + emission."""
    vol = {"type": "volume", "density": 2.0, "albedo": [0.5, 0.7, 0.9], "emission": [0.3, 0.0, 0.0]}
    lights = [{"type": "sun", "direction": [0, 0, -1], "irradiance": 4.0, "color": [1.0, 0.5, 0.0]},
              {"type": "point", "position": [3.0, 0.0, 0.0], "power": 100.0},
              {"type": "ambient", "color": [0.2, 0.2, 0.2]}]
    s = _scene(lights, vol)
    R = brightness.source_radiance(compile_scene(s), s["lights"])
    box_x = compile_scene(s).world_box(("volume",))[1][0]      # the box's face toward the lamp
    d = 3.0 - box_x
    S = 0.5 * 4.0 / (4 * math.pi) + 100.0 / (4 * math.pi) ** 2 / d ** 2 + 0.2
    assert R == pytest.approx(0.7 * S + 0.1, rel=1e-9)
    surf = _scene(lights, {"type": "surface", "color": [1, 1, 1]})
    assert brightness.source_radiance(compile_scene(surf), surf["lights"]) == 0.0


def test_q_of_an_image():
    """Q = R rms(alpha) / mean(RGB); a transparent film's image over its background."""
    rgba = np.zeros((4, 4, 4))
    rgba[:2, :, 3] = 1.0
    rgba[:2, :, :3] = 0.2
    assert brightness.measure_q(rgba, 0.8) == pytest.approx(0.8 * math.sqrt(0.5) / 0.1)
    assert brightness.measure_q(rgba, 0.8, under=[0.3, 0.3, 0.3]) == \
        pytest.approx(0.8 * math.sqrt(0.5) / (0.1 + 0.5 * 0.3))
    assert brightness.measure_q(np.zeros((2, 2, 4)), 1.0) == 0.0
    black = np.zeros((2, 2, 4))
    black[..., 3] = 1.0
    assert brightness.measure_q(black, 1.0) == math.inf
