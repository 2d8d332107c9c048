# SPDX-License-Identifier: GPL-3.0-or-later
"""Progressive rendering for the 3D viewport's Rendered mode (no bpy: unit-testable).

The engine exports a scene dict on Blender's main thread and hands it to
:class:`ProgressiveScheduler`, which renders it in ONE worker thread at 1/8, 1/4, 1/2 and
full resolution, publishing each finished pass. ``restart(scene)`` (any edit, view change or
resize) cancels the pass in flight (the renderer polls ``cancel`` and stops within its polling
time) and starts again from 1/8. The worker never touches Blender data: it only sees the dict.
"""
import copy
import threading
import time

LEVELS = (8, 4, 2, 1)


def scaled_scene(scene, level):
    """A copy of a (validated or raw) scene dict whose camera renders 1/level of the size
    (at least 1 × 1 pixel); the field of view is unchanged."""
    s = copy.copy(scene)
    cam = dict(scene["camera"])
    cam["width"] = max(1, int(round(cam["width"] / level)))
    cam["height"] = max(1, int(round(cam["height"] / level)))
    s["camera"] = cam
    return s


class Frame:
    """A finished pass: ``rgba`` (H, W, 4) premultiplied, row 0 = top; ``level`` (8, 4, 2, 1);
    ``generation`` (the restart it belongs to); ``seconds`` (its render time)."""

    __slots__ = ("rgba", "level", "generation", "seconds")

    def __init__(self, rgba, level, generation, seconds):
        self.rgba, self.level, self.generation, self.seconds = rgba, level, generation, seconds


class ProgressiveScheduler:
    """Render passes of increasing resolution in a worker thread; restart cancels.

    ``render(scene_dict, cancel) -> rgba`` does the work (default: validate + render_scene of
    the bundled renderer); it must raise (any exception) or return when ``cancel()`` is true.
    ``on_frame(frame)`` is called from the worker after each finished pass (the engine uses it
    to ask for a redraw); ``latest()`` returns the newest finished pass of the current
    generation (or the last one of an older generation until the first new pass is done, so
    the viewport never goes blank while you edit)."""

    def __init__(self, render=None, levels=LEVELS, on_frame=None):
        self.levels = tuple(levels)
        self._render = render or _default_render
        self._on_frame = on_frame
        self._lock = threading.Condition()
        self._generation = 0
        self._job = None             # (generation, scene) waiting for the worker
        self._frame = None
        self._busy = False
        self._error = None
        self._stop = False
        self._thread = None
        self.log = []                # (generation, level, "done"|"cancelled"|"error")

    # ---- main thread ------------------------------------------------------------------------
    def restart(self, scene):
        """Start over at the coarsest level with a new scene dict (cancels the pass in flight)."""
        with self._lock:
            self._generation += 1
            self._job = (self._generation, scene)
            self._error = None
            if self._thread is None or not self._thread.is_alive():
                self._stop = False
                self._thread = threading.Thread(target=self._worker, name="fclouds-viewport",
                                                daemon=True)
                self._thread.start()
            self._lock.notify_all()
            return self._generation

    def latest(self):
        with self._lock:
            return self._frame

    @property
    def generation(self):
        return self._generation

    @property
    def error(self):
        return self._error

    def done(self):
        """True when the current generation's full-resolution pass is finished (or failed)."""
        with self._lock:
            if self._error is not None:
                return True
            f = self._frame
            return (f is not None and f.generation == self._generation
                    and f.level == self.levels[-1] and self._job is None)

    def busy(self):
        with self._lock:
            return self._busy or self._job is not None

    def wait(self, timeout=10.0):
        """Block until done() (for tests and benchmarks); returns done()."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.done():
                return True
            time.sleep(0.005)
        return self.done()

    def stop(self, timeout=2.0):
        """Cancel and end the worker thread (engine freed / unregister)."""
        with self._lock:
            self._stop = True
            self._generation += 1
            self._job = None
            self._lock.notify_all()
            th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout)

    # ---- worker thread ----------------------------------------------------------------------
    def _worker(self):
        while True:
            with self._lock:
                while self._job is None and not self._stop:
                    self._lock.wait()
                if self._stop:
                    return
                gen, scene = self._job
                self._job = None
                self._busy = True
            try:
                for level in self.levels:
                    def cancel(g=gen):
                        return self._stop or self._generation != g
                    if cancel():
                        self.log.append((gen, level, "cancelled"))
                        break
                    t0 = time.perf_counter()
                    try:
                        rgba = self._render(scaled_scene(scene, level), cancel)
                    except Exception as e:  # noqa: BLE001 - cancelled or failed
                        if cancel():
                            self.log.append((gen, level, "cancelled"))
                        else:
                            self.log.append((gen, level, "error"))
                            with self._lock:
                                self._error = f"{type(e).__name__}: {e}"
                        break
                    if cancel():
                        self.log.append((gen, level, "cancelled"))
                        break
                    frame = Frame(rgba, level, gen, time.perf_counter() - t0)
                    with self._lock:
                        self._frame = frame
                    self.log.append((gen, level, "done"))
                    if self._on_frame is not None:
                        try:
                            self._on_frame(frame)
                        except Exception:  # noqa: BLE001 - a redraw request must not kill us
                            pass
            finally:
                with self._lock:
                    self._busy = False


def _default_render(scene, cancel):
    try:
        from .render import render_scene, scene as fc_scene
    except ImportError:          # imported as a plain module (tests): the fclouds package
        from fclouds import render_scene, scene as fc_scene
    # a preview at its own tolerance: the brightness pre-pass (brightness.py) would cost about
    # what the small first passes do (a 60x34 pass, a 42x24 pre-pass) where the world is dark
    return render_scene(fc_scene.validate(scene), cancel=cancel, hold_brightness=False).rgba
