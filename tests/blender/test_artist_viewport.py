"""Rendered-viewport pieces in Blender (view_draw itself cannot run headless)."""
import pytest


def test_viewport_camera_and_progressive_render(scenario):
    r = scenario("artist_viewport", timeout=400)
    for c in r["cameras"]:
        assert c["got"] == pytest.approx(c["ref"], rel=1e-4, abs=1e-6), c
        assert c["mw"] < 1e-5
        if c["type"] == "PERSP":
            assert c["got"] and c["near"][1] == pytest.approx(c["near"][0], rel=1e-3)
            assert c["far"][1] == pytest.approx(c["far"][0], rel=1e-3)
    p = r["progressive"]
    assert p["done"] and p["error"] is None
    assert p["levels"] == [8, 4, 2, 1]
    assert p["shape"] == [54, 96, 4] and p["alpha"] > 0.3
