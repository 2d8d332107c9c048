"""Progressive viewport scheduler (addon/viewport.py, no bpy): pass order, cancel on restart."""
import os
import sys
import threading
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from addon import generators as g  # noqa: E402
from addon.viewport import LEVELS, ProgressiveScheduler, scaled_scene  # noqa: E402


def _scene(w=480, h=270, tag=0):
    return {"camera": {"width": w, "height": h, "fov_y_deg": 40.0}, "tag": tag}


class FakeRenderer:
    """Renders instantly except for the levels in ``slow`` which wait until cancelled."""

    def __init__(self, slow=()):
        self.calls = []
        self.slow = set(slow)
        self.entered = threading.Event()

    def __call__(self, scene, cancel):
        cam = scene["camera"]
        self.calls.append((scene["tag"], cam["width"], cam["height"]))
        if (scene["tag"], cam["width"]) in self.slow:
            self.entered.set()
            t0 = time.monotonic()
            while not cancel():
                if time.monotonic() - t0 > 5:
                    raise AssertionError("never cancelled")
                time.sleep(0.001)
            raise RuntimeError("cancelled")
        return np.full((cam["height"], cam["width"], 4), scene["tag"], np.float32)


def test_levels_and_scaled_scene():
    assert LEVELS == (8, 4, 2, 1)
    s = scaled_scene(_scene(), 8)
    assert (s["camera"]["width"], s["camera"]["height"]) == (60, 34)
    assert s["camera"]["fov_y_deg"] == 40.0
    assert _scene()["camera"]["width"] == 480                 # the input is not modified
    tiny = scaled_scene(_scene(5, 3), 8)
    assert (tiny["camera"]["width"], tiny["camera"]["height"]) == (1, 1)


def test_passes_in_order_coarse_to_full():
    fr = FakeRenderer()
    seen = []
    sch = ProgressiveScheduler(fr, on_frame=lambda f: seen.append(f.level))
    sch.restart(_scene(tag=1))
    assert sch.wait(5)
    assert [c[1] for c in fr.calls] == [60, 120, 240, 480]
    assert seen == [8, 4, 2, 1]
    f = sch.latest()
    assert f.level == 1 and f.rgba.shape == (270, 480, 4) and f.generation == 1
    sch.stop()


def test_restart_cancels_the_pass_in_flight():
    fr = FakeRenderer(slow={(1, 120)})          # generation 1 hangs in its 1/4 pass
    sch = ProgressiveScheduler(fr)
    sch.restart(_scene(tag=1))
    assert fr.entered.wait(5)
    assert sch.latest().level == 8               # the 1/8 image is there meanwhile
    gen2 = sch.restart(_scene(tag=2))
    assert sch.wait(5)
    f = sch.latest()
    assert f.generation == gen2 and f.level == 1 and f.rgba[0, 0, 0] == 2
    assert (1, 4, "cancelled") in sch.log
    assert not any(c[0] == 1 and c[1] > 120 for c in fr.calls)   # never went on to 1/2, 1
    assert [c[1] for c in fr.calls if c[0] == 2] == [60, 120, 240, 480]   # starts at 1/8
    sch.stop()


def test_many_restarts_only_last_finishes():
    fr = FakeRenderer()
    sch = ProgressiveScheduler(fr)
    for i in range(20):
        sch.restart(_scene(tag=i))
    assert sch.wait(5)
    assert sch.latest().rgba[0, 0, 0] == 19 and sch.latest().generation == 20
    sch.stop()
    assert not sch._thread.is_alive()


def test_error_is_reported_not_raised():
    def bad(scene, cancel):
        raise ValueError("bad scene")
    sch = ProgressiveScheduler(bad)
    sch.restart(_scene())
    assert sch.wait(5)
    assert "bad scene" in sch.error and sch.latest() is None
    sch.stop()


def test_real_renderer_first_pass():
    spec = g.generate("CUMULUS_MEDIOCRIS", seed=1)
    scene = g.preview_scene(spec, 160, 90)
    sch = ProgressiveScheduler()
    sch.restart(scene)
    assert sch.wait(60)
    assert sch.error is None
    f = sch.latest()
    assert f.level == 1 and f.rgba.shape == (90, 160, 4) and np.isfinite(f.rgba).all()
    assert [lv for gen, lv, st in sch.log if st == "done"] == [8, 4, 2, 1]
    sch.stop()


def test_viewport_passes_are_previews_at_their_own_tolerance():
    """The scheduler's renders keep the scene's tolerance even over a dark world (no brightness
    pre-pass, which costs about what its small first passes do): the default render is
    render_scene(hold_brightness=False), while a final render of the same dim scene goes finer."""
    from addon import viewport
    from fclouds import render_scene, scene as fc_scene
    spec = g.generate("CUMULUS_MEDIOCRIS", seed=1)
    scene = dict(scaled_scene(g.preview_scene(spec, 160, 90), 2), background=[0.0, 0.0, 0.0])
    scene["lights"] = [li for li in scene["lights"] if li["type"] != "ambient"]
    norm = fc_scene.validate(scene)
    held = render_scene(norm)
    assert held.stats["tolerance_used"] < held.stats["tolerance"]       # a dim image
    own = render_scene(norm, hold_brightness=False)
    assert own.stats["prepass_seconds"] == 0.0 and own.stats["tolerance_used"] == own.stats["tolerance"]
    got = viewport._default_render(scene, lambda: False)
    assert np.array_equal(got, own.rgba) and not np.array_equal(got, held.rgba)
