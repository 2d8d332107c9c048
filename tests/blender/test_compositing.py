"""Clouds over a Cycles base scene, depth-correct (subprocess scenario).

A red cube sits half inside a uniform emissive cloud in front of a blue wall:
* where the cube's face is in front of the cloud, the composite is the Cycles image;
* where the face is inside the cloud, the part of the cloud in front still veils it
  (composite = cloud-in-front + T·base, with less cloud than without occlusion);
* where only the wall is behind the cloud, the whole cloud veils it.
"""
import numpy as np
import pytest


@pytest.fixture
def comp(scenario):
    return scenario("compositing", timeout=300)


def _over(fg, bg):
    fg, bg = np.asarray(fg), np.asarray(bg)
    return fg + (1 - fg[3]) * bg


def test_compositing_depth_correct(comp):
    assert comp["base_engine"] == "CYCLES"
    assert comp["composite_shape"] == [32, 48, 4]
    h, v, b = comp["hidden"], comp["veiled"], comp["behind"]
    # geometry in front of the cloud hides it
    assert h["clouds_free"][3] > 0.3 and h["clouds_occ"][3] < 0.02
    assert np.allclose(h["composite"], h["base"], atol=0.03)
    # geometry behind a cloud is veiled by all of it
    assert b["clouds_free"][3] > 0.5
    assert np.allclose(b["clouds_occ"], b["clouds_free"], atol=0.02)
    assert np.allclose(b["composite"], _over(b["clouds_free"], b["base"]), atol=0.03)
    # geometry inside the cloud: veiled by the part in front only
    if not comp["occluder_depth_supported"]:
        pytest.xfail("renderer without occluder_depth: cloud in front of geometry is lost")
    assert 0.05 < v["clouds_occ"][3] < v["clouds_free"][3] - 0.2
    assert np.allclose(v["composite"], _over(v["clouds_occ"], v["base"]), atol=0.03)
    assert abs(v["composite"][1] - v["base"][1]) > 0.1      # visibly veiled
