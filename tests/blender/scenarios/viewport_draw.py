"""The engine's view_update / view_draw run as Blender's viewport runs them, drawing into an
offscreen framebuffer: bpy 5.x initialises its GPU module headless (``gpu.init()``, EGL; here
Mesa's llvmpipe).  bpy 4.2 has no gpu.init: the scenario reports that and stops.

What stands in for Blender: the region (its size), the region's view (view and window matrices
of the scene camera, as in artist_viewport.py), the pixel-space projection Blender sets before it
calls view_draw, and the redraw loop (view_draw is called again whenever it asked for a redraw).
The engine object is a plain stand-in holding the methods of FunctionalCloudsRenderEngine (a
RenderEngine is only created by Blender itself); its display-space shader binding (Blender's
colour management) is a no-op here, so the framebuffer holds the scene-linear preview itself."""
import importlib
import os
import sys
import time
import types

sys.path.insert(0, os.path.dirname(__file__))
from _common import emit, install, reset_scene  # noqa: E402

bpy, pkg = install(sys.argv[1])
import gpu  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Matrix  # noqa: E402

if not hasattr(gpu, "init"):
    emit({"skipped": f"bpy {bpy.app.version_string} has no gpu.init(): no GPU drawing headless"})
    sys.exit(0)
try:
    gpu.init()
except SystemError as e:          # no EGL / OpenGL on this machine: nothing to draw with
    emit({"skipped": f"bpy {bpy.app.version_string}: gpu.init() failed ({e})"})
    sys.exit(0)

eng = importlib.import_module(pkg + ".engine")
E = eng.FunctionalCloudsRenderEngine
W, H = 96, 54
CLEAR = (0.1, 0.2, 0.3, 1.0)

scene = reset_scene(bpy, (W, H))
bpy.ops.fclouds.add_cloud(kind="SMOKE_PUFF", seed=1, scale=1.0, location=(0, 0, 0))
cloud = bpy.context.active_object
cam = scene.camera
bpy.context.view_layer.update()


def region_view(cam_obj):
    dg = bpy.context.evaluated_depsgraph_get()
    P = cam_obj.calc_matrix_camera(dg, x=W, y=H)
    return types.SimpleNamespace(view_matrix=cam_obj.matrix_world.inverted(), window_matrix=P,
                                 is_perspective=True)


class Host:
    """What Blender's RenderEngine gives the viewport methods."""

    def __init__(self):
        self._vp = None
        self._vp_key = None
        self._vp_tex = None
        self._vp_dirty = True
        self.redraw_asked = False
        self.stats = []
        for name in ("view_update", "view_draw", "_viewport_restart", "_draw_frame"):
            setattr(self, name, types.MethodType(getattr(E, name), self))

    def tag_redraw(self):
        self.redraw_asked = True

    def update_stats(self, a, b):
        self.stats.append(b)

    def bind_display_space_shader(self, scene):
        pass

    def unbind_display_space_shader(self):
        pass


off = gpu.types.GPUOffScreen(W, H, format="RGBA32F")
pixel_space = Matrix.Identity(4)
pixel_space[0][0], pixel_space[1][1] = 2.0 / W, 2.0 / H
pixel_space[0][3] = pixel_space[1][3] = -1.0


def draw(host, ctx):
    """One redraw of the region: clear, view_draw in pixel space, read the pixels back (row 0 =
    bottom, as the framebuffer holds them)."""
    host.redraw_asked = False
    with off.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=CLEAR)
        with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
            gpu.matrix.load_matrix(Matrix.Identity(4))
            gpu.matrix.load_projection_matrix(pixel_space)
            host.view_draw(ctx, bpy.context.evaluated_depsgraph_get())
        buf = fb.read_color(0, 0, W, H, 4, 0, "FLOAT")
    return np.array(buf.to_list(), dtype=np.float32).reshape(H, W, 4)


def redraw_until_done(host, ctx, t0, timeout=120.0):
    """Blender's loop: redraw while view_draw asks for it.  Returns the draws as (seconds since
    t0, (generation, level) of the texture drawn or None, pixels)."""
    draws = []
    while True:
        px = draw(host, ctx)
        key = host._vp_tex[0] if host._vp_tex is not None else None
        draws.append((time.perf_counter() - t0, key, px))
        if not host.redraw_asked or time.perf_counter() - t0 > timeout:
            return draws
        time.sleep(0.01)


def expected(frame):
    """The full-resolution preview premultiplied-over the cleared framebuffer, bottom row first."""
    src = np.flipud(frame.rgba).astype(np.float64)
    return src + (1.0 - src[..., 3:4]) * np.asarray(CLEAR)


def summary(host, draws):
    f = host._vp.latest()
    final = draws[-1][2]
    first_drawn = next((d for d in draws if d[1] is not None), None)
    return {"draws": len(draws),
            "levels": [d[1][1] for d in draws if d[1] is not None],
            "generations": sorted({d[1][0] for d in draws if d[1] is not None}),
            "first_image_s": first_drawn[0] if first_drawn else None,
            "first_differs_from_clear": bool(first_drawn is not None and np.abs(
                first_drawn[2] - np.asarray(CLEAR, np.float32)).max() > 0.01),
            "done": host._vp.done(), "error": host._vp.error, "asked_redraw_at_end": host.redraw_asked,
            "frame_level": f.level, "frame_shape": list(f.rgba.shape),
            "max_diff": float(np.abs(final - expected(f)).max()),
            "alpha_max": float(f.rgba[..., 3].max()),
            "alpha_sum": float(f.rgba[..., 3].sum()),
            "last_stats": host.stats[-1] if host.stats else None}


out = {"renderer": gpu.platform.renderer_get()}
host = Host()
ctx = types.SimpleNamespace(region=types.SimpleNamespace(width=W, height=H),
                            region_data=region_view(cam))
# switching the viewport to Rendered: Blender calls view_update, then draws
t0 = time.perf_counter()
host.view_update(ctx, bpy.context.evaluated_depsgraph_get())
out["start"] = summary(host, redraw_until_done(host, ctx, t0))
# an edit: Blender calls view_update again; the preview starts over and shows the edit
cloud.fclouds.density *= 3.0
bpy.context.view_layer.update()
gen0 = host._vp.generation
t0 = time.perf_counter()
host.view_update(ctx, bpy.context.evaluated_depsgraph_get())
out["edit"] = summary(host, redraw_until_done(host, ctx, t0))
out["edit"]["generation_before"] = gen0
# orbiting the view: no view_update, only a new view matrix at the next draw
cam.location.x += 1.5
bpy.context.view_layer.update()
ctx.region_data = region_view(cam)
gen0 = host._vp.generation
t0 = time.perf_counter()
out["orbit"] = summary(host, redraw_until_done(host, ctx, t0))
out["orbit"]["generation_before"] = gen0
host._vp.stop()
emit(out)
