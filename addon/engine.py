# SPDX-License-Identifier: GPL-3.0-or-later
"""The render engine ``FUNCTIONAL_CLOUDS``: depsgraph -> scene description -> bundled renderer
-> Blender passes (Combined premultiplied, Depth, CloudTransmittance).

With compositing set up (``scene.fclouds.base_scene``, see compositing.py) the clouds are
rendered with a transparent film and, when "Depth Occlusion" is on, with the camera depth of
the scene's opaque geometry as the end of every ray (``occluder_depth``), so the compositor's
Alpha Over of the clouds over the Cycles/EEVEE base image is depth-correct.
"""
import inspect
import time

import bpy
import numpy as np

from .sync import export as ex
from .sync import functions as fn

ENGINE_ID = "FUNCTIONAL_CLOUDS"
TRANSMITTANCE_PASS = "CloudTransmittance"

# built-in panels that work unchanged for our engine (those polling COMPAT_ENGINES)
_EXCLUDE_PANELS = {
    "VIEWLAYER_PT_filter", "VIEWLAYER_PT_layer_passes", "RENDER_PT_eevee_performance",
    "RENDER_PT_simplify", "RENDER_PT_color_management_curves",
}
_compat_added = []


def _renderer():
    from . import render as fc_render
    return fc_render


def occluder_depth(depsgraph, cam, exclude_names=()):
    """(H, W) camera-space depth of the first opaque (non-cloud) surface hit through each
    pixel centre, np.inf where none: ray casts into one BVH of the evaluated meshes."""
    from mathutils.bvhtree import BVHTree
    W, H = cam["width"], cam["height"]
    verts, polys = [], []
    base = 0
    for inst in depsgraph.object_instances:
        ob = inst.object
        if ob.type not in {"MESH", "CURVE", "SURFACE", "FONT", "META"}:
            continue
        orig = ob.original
        if ex.is_cloud(orig) or orig.name in exclude_names:
            continue
        if hasattr(orig, "visible_camera") and not orig.visible_camera:
            continue
        try:
            me = ob.to_mesh()
        except RuntimeError:
            continue
        if me is None:
            continue
        try:
            n = len(me.vertices)
            if n and len(me.polygons):
                co = np.empty(n * 3, np.float32)
                me.vertices.foreach_get("co", co)
                co = co.reshape(-1, 3).astype(np.float64)
                M = np.array(inst.matrix_world, dtype=np.float64)
                co = co @ M[:3, :3].T + M[:3, 3]
                me.calc_loop_triangles()
                tri = np.empty(len(me.loop_triangles) * 3, np.int32)
                me.loop_triangles.foreach_get("vertices", tri)
                verts.append(co)
                polys.append(tri.reshape(-1, 3) + base)
                base += n
        finally:
            ob.to_mesh_clear()
    depth = np.full((H, W), np.inf)
    if not verts:
        return depth
    V = np.concatenate(verts)
    P = np.concatenate(polys)
    bvh = BVHTree.FromPolygons(V.tolist(), P.tolist(), all_triangles=True)
    M = np.asarray(cam["matrix_world"], dtype=np.float64)
    R = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0)
    pos = M[:3, 3]
    fwd = -R[:, 2]
    L = max(W, H)
    sx, sy = cam.get("shift", [0.0, 0.0])
    if cam["type"] == "perspective":
        s = 2.0 * np.tan(np.radians(cam["fov_y_deg"]) / 2.0) / H
    else:
        s = cam["ortho_height"] / H
    i = np.arange(W) + 0.5
    j = np.arange(H) + 0.5
    x = (i - W / 2.0) * s + sx * L * s
    y = (H / 2.0 - j) * s + sy * L * s
    X, Y = np.meshgrid(x, y)
    far = float(cam.get("far", 1e4))
    from mathutils import Vector
    if cam["type"] == "perspective":
        d = np.stack([X, Y, -np.ones_like(X)], -1) @ R.T
        dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
        maxd = far * np.linalg.norm(d, axis=-1)
        o = Vector(pos)
        for jj in range(H):
            row = dn[jj]
            for ii in range(W):
                hit = bvh.ray_cast(o, Vector(row[ii]), maxd[jj, ii])
                if hit[0] is not None:
                    depth[jj, ii] = float(np.dot(np.array(hit[0]) - pos, fwd))
    else:
        orig = pos + np.stack([X, Y, np.zeros_like(X)], -1) @ R.T
        dv = Vector(fwd)
        for jj in range(H):
            for ii in range(W):
                hit = bvh.ray_cast(Vector(orig[jj, ii]), dv, far)
                if hit[0] is not None:
                    depth[jj, ii] = float(np.dot(np.array(hit[0]) - pos, fwd))
    return depth


def _border_window(scene, W, H):
    """Pixel window (x0, y0_from_top, w, h) of the border render, or None."""
    r = scene.render
    if not r.use_border:
        return None
    x0 = int(round(r.border_min_x * W))
    x1 = int(round(r.border_max_x * W))
    yb0 = int(round(r.border_min_y * H))
    yb1 = int(round(r.border_max_y * H))
    x1, yb1 = max(x1, x0 + 1), max(yb1, yb0 + 1)
    if (x0, yb0, x1, yb1) == (0, 0, W, H):
        return None
    return x0, H - yb1, x1 - x0, yb1 - yb0


def dim_image_note(stats):
    """' | dim image: ...' when the renderer held the tolerance against a dim image by rendering
    at a finer one (its brightness pre-pass, docs/quality.md), else ''."""
    tol, used = stats.get("tolerance"), stats.get("tolerance_used")
    if tol is None or used is None or not used < tol:
        return ""
    return f" | dim image: tolerance {tol:g} held at {used:.3g}"


def render_frame(depsgraph, size=None, window=None, progress=None, cancel=None,
                 with_occluders=None):
    """Sync + render. Returns (result, scene_dict). ``window`` crops (x0, y0 top, w, h)."""
    fc_render = _renderer()
    scene = depsgraph.scene
    data = ex.export_scene(depsgraph, size=size)
    sfc = scene.fclouds
    compositing = sfc.base_scene is not None and sfc.base_scene != scene
    if compositing:
        data["film_transparent"] = True
    if with_occluders is None:
        with_occluders = compositing and sfc.use_occluders
    cam = data["camera"]
    if window is not None:
        cam = fn.crop_camera(cam, *window)
        data["camera"] = cam
    kwargs = {"progress": progress, "cancel": cancel}
    if with_occluders:
        occ = occluder_depth(depsgraph, cam)
        params = inspect.signature(fc_render.render_scene).parameters
        if "occluder_depth" in params:
            kwargs["occluder_depth"] = occ
        else:
            kwargs["_fallback_occluder"] = occ
    fallback = kwargs.pop("_fallback_occluder", None)
    norm = fc_render.scene.validate(data)
    result = fc_render.render_scene(norm, **kwargs)
    if fallback is not None:
        # renderer without occluder_depth: hide cloud pixels whose depth is behind geometry
        # (approximate: a cloud partly in front of geometry is lost there, see docs/blender.md)
        hidden = fallback < result.depth
        result.rgba[hidden] = 0.0
        result.transmittance[hidden] = 1.0
        result.depth[hidden] = 1e10
    return result, data


def _view_key(rv3d, w, h):
    return (tuple(tuple(r) for r in rv3d.view_matrix), tuple(tuple(r) for r in
                                                           rv3d.window_matrix), w, h)


def viewport_camera(rv3d, width, height, scene=None):
    """Scene-format camera of a 3D viewport (region_data): its view matrix inverse and the
    field of view / shift read back from its projection (window) matrix, so camera view,
    zoom and lens shift are all honoured."""
    V = np.array(rv3d.view_matrix, dtype=np.float64)
    P = np.array(rv3d.window_matrix, dtype=np.float64)
    M = np.linalg.inv(V)
    L = max(width, height)
    persp = bool(rv3d.is_perspective)
    near, far = 0.01, 1000.0
    if persp:
        # P[2][2] = (f + n)/(n - f), P[2][3] = 2fn/(n - f)
        a, b = P[2][2], P[2][3]
        if abs(a - 1.0) > 1e-12 and abs(a + 1.0) > 1e-12:
            near, far = b / (a - 1.0), b / (a + 1.0)
        fov_y = 2.0 * np.degrees(np.arctan(1.0 / P[1][1]))
        s = 2.0 / (P[1][1] * height)
        shift = [float(P[0][2] / (P[0][0] * L * s)), float(P[1][2] / (P[1][1] * L * s))]
        cam = {"type": "perspective", "fov_y_deg": float(min(max(fov_y, 1e-3), 179.0))}
    else:
        a, b = P[2][2], P[2][3]
        if abs(a) > 1e-12:
            near, far = (b + 1.0) / a, (b - 1.0) / a
        oh = 2.0 / P[1][1]
        s = oh / height
        shift = [float(-P[0][3] / P[0][0] / (L * s)), float(-P[1][3] / P[1][1] / (L * s))]
        cam = {"type": "orthographic", "ortho_height": float(oh)}
        near = max(0.0, near)
    near = float(max(near, 1e-4)) if persp else float(near)
    far = float(max(far, near * 1.0001 + 1e-6))
    cam.update({"matrix_world": [[float(v) for v in row] for row in M], "width": int(width),
                "height": int(height), "near": near, "far": far, "shift": shift})
    return cam


class FunctionalCloudsRenderEngine(bpy.types.RenderEngine):
    bl_idname = ENGINE_ID
    bl_label = "Functional Clouds"
    bl_use_preview = False
    bl_use_postprocess = True
    bl_use_shading_nodes_custom = False

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._vp = None          # viewport: ProgressiveScheduler
        self._vp_key = None      # (view matrix, window matrix, size) of the last export
        self._vp_tex = None      # (generation, level, GPUTexture)
        self._vp_dirty = True

    def __del__(self):
        # Blender may free the engine's RNA before Python collects it: reading an attribute
        # then raises ReferenceError ("Exception ignored in __del__" with a traceback on the
        # console, seen in renders after property edits)
        try:
            vp = self._vp
        except (AttributeError, ReferenceError):
            return
        if vp is not None:
            vp.stop(timeout=0.5)

    # ---- 3D viewport Rendered mode ------------------------------------------------------------
    def view_update(self, context, depsgraph):
        """Scene edited (or viewport just switched to Rendered): export on this (main) thread
        and restart the progressive worker."""
        self._vp_dirty = True
        self._viewport_restart(context, depsgraph)

    def _viewport_restart(self, context, depsgraph):
        from . import viewport
        region, rv3d = context.region, context.region_data
        if region is None or rv3d is None:
            return
        w, h = max(1, region.width), max(1, region.height)
        cam = viewport_camera(rv3d, w, h, depsgraph.scene)
        self._vp_key = _view_key(rv3d, w, h)
        try:
            data = ex.export_scene(depsgraph, size=(w, h), check=False, camera=cam)
        except ex.SyncError as e:
            self._vp_error = "; ".join(e.problems[:3])
            self.update_stats("", "Functional Clouds | " + self._vp_error)
            return
        self._vp_error = None
        if self._vp is None:
            self._vp = viewport.ProgressiveScheduler(on_frame=None)
        self._vp.restart(data)
        self._vp_dirty = False

    def view_draw(self, context, depsgraph):
        """Draw the newest finished pass; re-export when the view or region changed; keep
        asking for redraws until the full-resolution pass is in."""
        region, rv3d = context.region, context.region_data
        if region is None or rv3d is None:
            return
        w, h = max(1, region.width), max(1, region.height)
        if self._vp_dirty or self._vp_key != _view_key(rv3d, w, h):
            self._viewport_restart(context, depsgraph)
        vp = self._vp
        frame = vp.latest() if vp is not None else None
        if frame is not None:
            self._draw_frame(context, depsgraph, frame, w, h)
        if vp is not None:
            if vp.error:
                self.update_stats("", f"Functional Clouds | {vp.error}")
            elif frame is not None:
                lv = "full" if frame.level == 1 else f"1/{frame.level}"
                self.update_stats("", f"Functional Clouds | viewport {lv} "
                                      f"({frame.seconds:.2f} s)")
            if not vp.done():
                self.tag_redraw()

    def _draw_frame(self, context, depsgraph, frame, w, h):
        import gpu
        from gpu_extras.presets import draw_texture_2d
        key = (frame.generation, frame.level)
        if self._vp_tex is None or self._vp_tex[0] != key:
            rgba = np.ascontiguousarray(np.flipud(frame.rgba), dtype=np.float32)
            fh, fw = rgba.shape[:2]
            buf = gpu.types.Buffer("FLOAT", fh * fw * 4, rgba.ravel())
            tex = gpu.types.GPUTexture((fw, fh), format="RGBA16F", data=buf)
            self._vp_tex = (key, tex)
        tex = self._vp_tex[1]
        gpu.state.blend_set("ALPHA_PREMULT")
        self.bind_display_space_shader(depsgraph.scene)
        draw_texture_2d(tex, (0, 0), w, h)
        self.unbind_display_space_shader()
        gpu.state.blend_set("NONE")

    def _fail(self, msg):
        self.report({"ERROR"}, msg)
        if hasattr(self, "error_set"):
            self.error_set(msg)
        print(f"Functional Clouds: {msg}")

    def update_render_passes(self, scene=None, renderlayer=None):
        self.register_pass(scene, renderlayer, "Combined", 4, "RGBA", "COLOR")
        if renderlayer.use_pass_z:
            self.register_pass(scene, renderlayer, "Depth", 1, "Z", "VALUE")
        self.register_pass(scene, renderlayer, TRANSMITTANCE_PASS, 1, "X", "VALUE")

    def render(self, depsgraph):
        scene = depsgraph.scene
        W, H = ex.render_size(scene)
        window = _border_window(scene, W, H)
        if window is not None and not scene.render.use_crop_to_border:
            # Blender keeps the full frame; render the border only and place it
            rx, ry, rw, rh = window
        else:
            rx = ry = 0
            rw, rh = (window[2], window[3]) if window else (W, H)
        t0 = time.perf_counter()
        self.update_stats("", "Functional Clouds | syncing")

        def progress(f):
            self.update_progress(float(f))

        try:
            result, data = render_frame(depsgraph, size=(W, H), window=window,
                                        progress=progress, cancel=self.test_break)
        except ex.SyncError as e:
            self._fail("Functional Clouds: " + "; ".join(e.problems[:6])
                       + (f" (+{len(e.problems) - 6} more)" if len(e.problems) > 6 else ""))
            return
        except Exception as e:  # noqa: BLE001 - any renderer failure must be reported
            name = type(e).__name__
            if name == "RenderCancelled":
                return
            if name == "SceneError":
                self._fail(f"Functional Clouds: scene error: {e}")
                return
            import traceback
            traceback.print_exc()
            self._fail(f"Functional Clouds: render failed: {name}: {e}")
            return
        self._write(result, rx, ry, rw, rh, W, H, window, scene)
        n = len(data["objects"])
        self.update_stats("", f"Functional Clouds | {n} cloud{'s' * (n != 1)} | "
                              f"{time.perf_counter() - t0:.2f} s" + dim_image_note(result.stats))

    def _write(self, result, rx, ry, rw, rh, W, H, window, scene):
        # with a border, Blender's render result is the border rectangle (placed into the
        # full frame by Blender itself unless Crop is on): always write it from (0, 0)
        res = self.begin_result(0, 0, rw, rh)
        layer = res.layers[0]
        rgba = np.ascontiguousarray(np.flipud(result.rgba), dtype=np.float32)
        depth = np.ascontiguousarray(np.flipud(result.depth), dtype=np.float32)
        trans = np.ascontiguousarray(np.flipud(result.transmittance), dtype=np.float32)
        for p in layer.passes:
            if p.name == "Combined":
                p.rect.foreach_set(rgba.ravel())
            elif p.name == "Depth":
                p.rect.foreach_set(depth.ravel())
            elif p.name == TRANSMITTANCE_PASS:
                p.rect.foreach_set(trans.ravel())
        self.end_result(res)


def _compat_panels():
    for p in bpy.types.Panel.__subclasses__():
        compat = getattr(p, "COMPAT_ENGINES", None)
        if compat is not None and "BLENDER_RENDER" in compat and p.__name__ not in _EXCLUDE_PANELS:
            yield p


def register():
    bpy.utils.register_class(FunctionalCloudsRenderEngine)
    _compat_added.clear()
    for p in _compat_panels():
        if ENGINE_ID not in p.COMPAT_ENGINES:
            p.COMPAT_ENGINES.add(ENGINE_ID)
            _compat_added.append(p)


def unregister():
    for p in _compat_added:
        try:
            p.COMPAT_ENGINES.discard(ENGINE_ID)
        except (AttributeError, ReferenceError):
            pass
    _compat_added.clear()
    bpy.utils.unregister_class(FunctionalCloudsRenderEngine)
