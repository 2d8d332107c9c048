"""The Rendered viewport in Blender: its camera and progressive passes (every bpy), and
view_update / view_draw drawing into a framebuffer (bpy 5.x, whose GPU module starts headless)."""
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


def _levels_coarse_to_fine(levels):
    return all(a >= b for a, b in zip(levels, levels[1:]))


def test_view_draw_shows_the_progressive_preview(scenario):
    """view_update then view_draw as Blender's viewport calls them (scenarios/viewport_draw.py:
    an offscreen framebuffer stands in for the region, redrawn while view_draw asks).  Truth:
    the finished full-resolution preview, premultiplied over the cleared framebuffer, bottom row
    first -- the framebuffer must hold exactly that (half-float texture: 2e-3), after coarser
    passes were shown first; an edit (density x 3, view_update) and an orbit (new view matrix at
    draw time only) start over, the last preview staying on screen until the new first pass,
    and the edit shows (more opacity); once the full pass is drawn no more redraws are asked."""
    r = scenario("viewport_draw", timeout=400)
    if "skipped" in r:
        pytest.skip(r["skipped"])
    for name in ("start", "edit", "orbit"):
        s = r[name]
        assert s["done"] and s["error"] is None, (name, s)
        assert s["frame_level"] == 1 and s["frame_shape"] == [54, 96, 4], (name, s)
        assert s["max_diff"] <= 2e-3, (name, s["max_diff"])
        assert not s["asked_redraw_at_end"], name
        assert s["first_differs_from_clear"], name
        assert s["last_stats"].startswith("Functional Clouds | viewport full"), s["last_stats"]
    st = r["start"]
    assert st["generations"] == [1]
    assert [lv for i, lv in enumerate(st["levels"]) if i == 0 or lv != st["levels"][i - 1]] == [8, 4, 2, 1]
    assert st["alpha_max"] > 0.3
    for name in ("edit", "orbit"):
        s = r[name]
        g = s["generation_before"]
        assert s["generations"] == [g, g + 1], (name, s["generations"])
        assert s["levels"][0] == 1                      # the previous preview, still shown
        new = s["levels"][s["levels"].index(8):]
        assert _levels_coarse_to_fine(new) and new[-1] == 1, (name, s["levels"])
    assert r["edit"]["alpha_sum"] > 1.1 * st["alpha_sum"]
