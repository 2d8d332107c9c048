"""Renders in worker processes (render.parallel = "processes"): the image the threads make (to
float round-off: each worker subdivides and batches its own tiles); cancelling, a
worker's error and a worker's death reach the caller, and the next render works."""

import copy
import os
import signal
import sys

import numpy as np
import pytest

from fclouds import RenderCancelled, SceneError, parallel, render_scene
from fclouds import scene as sc

from reference import look_at


@pytest.fixture(autouse=True)
def fresh_workers():
    parallel.shutdown()
    yield
    parallel.shutdown()


def cloud_scene(mode, spp=1, width=64, height=48, threads=2):
    """A sun-lit, soft-edged, bulging cloud: every stage of the march (light grids, soft edge
    quadrature, refinement) runs."""
    perts = [{"center": [0.8, 0.2, 0.6], "radii": [0.7, 0.7, 0.7], "amplitude": -1.5},
             {"center": [-0.9, -0.1, 0.4], "radii": [0.6, 0.6, 0.6], "amplitude": -1.2}]
    obj = {"name": "c", "matrix_world": np.eye(4).tolist(),
           "primitive": {"type": "ellipsoid", "radii": [2.0, 1.5, 1.0]},
           "perturbations": perts,
           "material": {"type": "volume", "density": 4.0, "albedo": [0.9, 0.9, 0.9],
                        "edge": 0.25}}
    cam = {"type": "perspective", "fov_y_deg": 40.0,
           "matrix_world": look_at((0.5, -8, 1.5), (0, 0, 0)),
           "width": width, "height": height, "near": 0.01, "far": 100.0}
    data = {"format": "functional-clouds", "version": 1, "camera": cam, "objects": [obj],
            "lights": [{"type": "sun", "direction": [0.3, 0.2, -1.0], "irradiance": 3.0},
                       {"type": "ambient", "color": [0.2, 0.2, 0.3]}],
            "render": {"tolerance": 0.01, "samples_per_pixel": spp, "threads": threads,
                       "parallel": mode}}
    return sc.validate(data)


@pytest.mark.parametrize("spp", [1, 3])
def test_worker_processes_make_the_threads_image(spp):
    a = render_scene(cloud_scene("threads", spp))
    seen = []
    b = render_scene(cloud_scene("processes", spp), progress=seen.append)
    assert a.stats["parallel"] == "threads" and b.stats["parallel"] == "processes"
    assert a.rgba[..., 3].max() > 0.5                     # something was rendered
    for name in ("rgba", "depth", "transmittance"):
        assert np.abs(getattr(a, name) - getattr(b, name)).max() <= 1e-6, name
    for k in ("rays", "leaves", "light_grid_nodes"):      # the workers' shares add up
        assert a.stats[k] == b.stats[k], k
    # a dim image (over black): both measured its brightness and render at the same finer
    # tolerance (brightness.py)
    assert a.stats["brightness_q"] is not None and a.stats["tolerance_used"] < 0.01
    assert a.stats["tolerance_used"] == b.stats["tolerance_used"]
    assert seen == sorted(seen) and seen[-1] == 1.0


def test_worker_processes_make_the_threads_image_of_clouds_far_apart():
    """Clouds far apart take light grids of their own (lighting.volume_clusters): every grid of
    every light (a sun, a point light, the occluded sky) is built in shares and traded, and
    the workers' image is the threads' image."""
    def scene(mode):
        d = cloud_scene(mode)
        far = copy.deepcopy(d["objects"][0])
        sun = np.array([0.3, 0.2, -1.0]) / np.linalg.norm([0.3, 0.2, -1.0])
        m = np.eye(4)
        m[:3, 3] = -60.0 * sun + [0.0, 0.0, 1.0]       # toward the sun: its shadow falls back
        far["matrix_world"] = m.tolist()
        d["objects"].append(far)
        d["lights"] = d["lights"][:1] + [
            {"type": "point", "position": [3.0, -3.0, 2.0], "power": 300.0},
            {"type": "ambient", "color": [0.2, 0.2, 0.3], "occlusion": True}]
        return sc.validate(d)
    a = render_scene(scene("threads"))
    b = render_scene(scene("processes"))
    assert b.stats["parallel"] == "processes"
    assert a.rgba[..., 3].max() > 0.5
    for name in ("rgba", "depth", "transmittance"):
        assert np.abs(getattr(a, name) - getattr(b, name)).max() <= 1e-6, name
    assert a.stats["light_grid_nodes"] == b.stats["light_grid_nodes"]


def test_a_render_says_where_its_time_went():
    """stats["phase_seconds"]: in threads the setup (scene compiled, brightness checked, its
    pre-pass), the cells and the batches, one after another within the render's time (the light
    grids build beside them: light_build_seconds); in worker processes this process's setup and
    the workers' time, and each worker's own phases (worker_phase_seconds: its setup, light
    grids with their trades, cells, batches, one after another) within the workers' time."""
    a = render_scene(cloud_scene("threads"))
    ph = a.stats["phase_seconds"]
    assert set(ph) == {"setup", "cells", "batches"}
    assert min(ph.values()) > 0 and sum(ph.values()) <= a.stats["seconds"]
    assert 0 < a.stats["light_build_seconds"] <= a.stats["seconds"]
    for _ in range(2):                  # the first starts the workers (in the workers' time)
        b = render_scene(cloud_scene("processes"))
        ph = b.stats["phase_seconds"]
        assert set(ph) == {"setup", "workers"}
        assert min(ph.values()) > 0 and sum(ph.values()) <= b.stats["seconds"]
        ws = b.stats["worker_phase_seconds"]
        assert len(ws) == 2
        for w in ws:
            assert set(w) == {"setup", "light", "cells", "batches", "cpu"}
            assert min(w.values()) > 0
            assert w["setup"] + w["light"] + w["cells"] + w["batches"] <= ph["workers"]


def test_what_objects_worked_out_last_render_leaves_the_image_as_it_was():
    """objects._MEMO keeps what a cloud's compile worked out (its bands, bricks, chords) for its
    next render, in this process and in each worker: the second render of a scene is the
    first's image, bit for bit, in threads and in fresh workers alike."""
    from fclouds import objects
    for mode in ("threads", "processes"):
        objects.clear_memo()
        a = render_scene(cloud_scene(mode))
        b = render_scene(cloud_scene(mode))
        assert a.rgba[..., 3].max() > 0.5
        for name in ("rgba", "depth", "transmittance"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (mode, name)


def test_cancel_stops_the_workers_and_the_next_render_works():
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 1

    with pytest.raises(RenderCancelled):
        render_scene(cloud_scene("processes", width=160, height=120), cancel=cancel)
    a = render_scene(cloud_scene("threads"))
    b = render_scene(cloud_scene("processes"))
    assert np.abs(a.rgba - b.rgba).max() <= 1e-6


def test_an_error_in_a_worker_reaches_the_caller(monkeypatch):
    monkeypatch.setenv(parallel.FAIL_ENV, "the texture went away")
    with pytest.raises(ValueError, match="the texture went away"):
        render_scene(cloud_scene("processes"))
    monkeypatch.delenv(parallel.FAIL_ENV)
    parallel.shutdown()                 # workers started without it
    assert render_scene(cloud_scene("processes")).stats["parallel"] == "processes"


def test_a_worker_failing_before_its_part_of_the_light_grids_releases_the_others(monkeypatch):
    """The workers trade their parts of the light grids: worker 1 fails before it sends its
    part, worker 0 waits for it.  The caller gets worker 1's error (within a minute, not a
    hang: the wait is released by an abort), and the next render works."""
    import threading
    monkeypatch.setenv(parallel.FAIL_ENV, "worker 1: the texture went away")
    caught = []

    def run():
        try:
            render_scene(cloud_scene("processes"))
        except Exception as e:          # noqa: BLE001 - what reached the caller
            caught.append(e)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(60)
    hung = t.is_alive()
    if hung:                            # release it (the workers gone: the render fails)
        for p in parallel._pool.procs:
            p.kill()
        t.join(30)
    assert not hung, "the render hung"
    assert len(caught) == 1 and isinstance(caught[0], ValueError)
    assert "the texture went away" in str(caught[0])
    monkeypatch.delenv(parallel.FAIL_ENV)
    parallel.shutdown()                 # workers started without it
    a = render_scene(cloud_scene("threads"))
    b = render_scene(cloud_scene("processes"))
    c = render_scene(cloud_scene("processes"))          # after a render's stale messages
    assert np.abs(a.rgba - b.rgba).max() <= 1e-6 and np.array_equal(b.rgba, c.rgba)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_a_worker_that_dies_fails_the_render_with_its_name_and_the_next_starts_fresh():
    render_scene(cloud_scene("processes"))
    victim = parallel._pool.procs[1]
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait(10)
    with pytest.raises(RuntimeError, match="render worker 1"):
        render_scene(cloud_scene("processes"))
    a = render_scene(cloud_scene("threads"))
    b = render_scene(cloud_scene("processes"))
    assert np.abs(a.rgba - b.rgba).max() <= 1e-6


def test_when_renders_run_in_processes(monkeypatch):
    start, lo = parallel.AUTO_START, parallel.AUTO_MIN
    assert not parallel.wanted("threads", 4, start)
    assert not parallel.wanted("processes", 1, start)    # one worker: nothing to split
    assert parallel.wanted("processes", 2, 1)
    assert not parallel.wanted("auto", 2, start - 1)     # not worth starting workers for
    assert parallel.wanted("auto", 2, start)
    assert render_scene(cloud_scene("auto")).stats["parallel"] == "threads"
    render_scene(cloud_scene("processes"))               # now they run: auto uses them
    assert parallel.wanted("auto", 2, lo) and not parallel.wanted("auto", 2, lo - 1)
    assert not parallel.wanted("auto", 3, lo)            # another count: not started for it
    assert render_scene(cloud_scene("auto", width=160, height=120)).stats["parallel"] == "processes"
    monkeypatch.setitem(sys.modules, "bpy", object())     # inside Blender: threads
    assert not parallel.wanted("processes", 2, start)
    assert render_scene(cloud_scene("processes")).stats["parallel"] == "threads"


def test_tiles_shared_between_workers_are_all_the_cells():
    """Each worker subdivides only its tiles (a checkerboard for two, diagonals for more):
    together their cells are the whole render's, cell for cell (subdivision.py's share)."""
    from fclouds.camera import Camera
    from fclouds.objects import compile_scene
    from fclouds.subdivision import subdivide
    scene = cloud_scene("threads", width=200, height=150)
    cam, cs = Camera(scene["camera"]), compile_scene(scene)

    def cells(L):
        return sorted(zip(L.x0.tolist(), L.y0.tolist(), L.t0.tolist(), L.t1.tolist()))
    whole = subdivide(cam, cs, leaf=16)
    for n in (2, 3):
        shares = [subdivide(cam, cs, leaf=16, share=(k, n)) for k in range(n)]
        for k, L in enumerate(shares):
            assert np.all((L.x0 // 16 + L.y0 // 16) % n == k)
        assert sorted(sum((cells(L) for L in shares), [])) == cells(whole)
        assert sum(len(L.pair_cell) for L in shares) == len(whole.pair_cell)
        assert sum(len(L.trip_pert) for L in shares) == len(whole.trip_pert)


def test_parallel_setting_is_validated():
    with pytest.raises(SceneError, match="render.parallel"):
        cloud_scene("fast")
