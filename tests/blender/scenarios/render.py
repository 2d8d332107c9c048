"""Render through the engine; pass contents vs render_scene of the exported dict; export ->
import -> export identity; resolution %, border; cancel."""
import json
import os
import sys
import tempfile
import time
from importlib import import_module

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from _common import emit, install, reset_scene  # noqa: E402

bpy, pkg = install(sys.argv[1])
ex = import_module(pkg + ".sync.export")
eng = import_module(pkg + ".engine")
fcr = import_module(pkg + ".render")
fcs = import_module(pkg + ".render.scene")
out = {}
tmp = tempfile.mkdtemp()


def read_exr(path):
    """name -> (H, W) array; OpenEXR 3.3+ groups R,G,B,A into one (H, W, 4) channel."""
    import OpenEXR
    ch = {}
    with OpenEXR.File(path) as f:
        for k, v in f.channels().items():
            a = np.array(v.pixels)
            if a.ndim == 3:
                names = "RGBA" if a.shape[2] == 4 else "RGB"
                for i, c in enumerate(names):
                    ch[f"{k}.{c}"] = a[..., i]
            else:
                ch[k] = a
    return ch


def find(ch, suffix):
    for k, v in ch.items():
        if k.endswith(suffix):
            return v
    raise KeyError(f"{suffix} not in {sorted(ch)}")


def render_exr(scene, name):
    ims = scene.render.image_settings
    if hasattr(ims, "media_type"):          # Blender 5: multilayer is a media type
        ims.media_type = "MULTI_LAYER_IMAGE"
        ims.file_format = "OPEN_EXR_MULTILAYER"
    else:
        ims.file_format = "OPEN_EXR_MULTILAYER"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = os.path.join(tmp, name)
    bpy.ops.render.render(write_still=True)
    return read_exr(scene.render.filepath)


scene = reset_scene(bpy, (48, 32))
bpy.ops.fclouds.add_cloud(seed=4, bumps=8)
cloud = bpy.context.active_object
cloud.fclouds.texture_type = "NONE"
cloud.fclouds.density = 2.0
scene.view_layers[0].use_pass_z = True
scene.fclouds.quality_preset = "PREVIEW"
scene.render.film_transparent = True
captured = {}
_orig_write = eng.FunctionalCloudsRenderEngine._write


def _capture(self, result, *a):
    captured["depth"] = np.array(result.depth)
    captured["trans"] = np.array(result.transmittance)
    res = self.begin_result(0, 0, 1, 1)
    captured["passes"] = [p.name for p in res.layers[0].passes]
    self.end_result(res, cancel=True)
    return _orig_write(self, result, *a)


eng.FunctionalCloudsRenderEngine._write = _capture
ch = render_exr(scene, "frame.exr")
eng.FunctionalCloudsRenderEngine._write = _orig_write
out["channels"] = sorted(ch)
out["result_passes"] = captured["passes"]
rgba = np.stack([find(ch, "Combined." + c) for c in "RGBA"], -1)
# Blender 5.x writes only Combined to a multilayer EXR from write_still here: the other
# passes are checked as written by the engine (captured)
out["passes_from_exr"] = any(k.endswith("Depth.Z") for k in ch)
depth = find(ch, "Depth.Z") if out["passes_from_exr"] else captured["depth"]
trans = find(ch, "CloudTransmittance.X") if out["passes_from_exr"] else captured["trans"]
# the same scene through the standalone renderer, from the exported dict
data = ex.export_scene(bpy.context.evaluated_depsgraph_get())
res = fcr.render_scene(fcs.validate(json.loads(json.dumps(data))))
# EXR row 0 is the top row (OpenEXR stores top-down) like RenderResult
out["shape"] = list(rgba.shape)
out["rgba_max_diff"] = float(np.abs(rgba - res.rgba).max())
out["trans_max_diff"] = float(np.abs(trans - res.transmittance).max())
fin = res.depth < 1e9
out["depth_max_diff"] = float(np.abs(depth[fin] - res.depth[fin]).max()) if fin.any() else 0.0
out["depth_empty_ok"] = bool(np.all(depth[~fin] >= 1e9))
out["alpha_max"] = float(rgba[..., 3].max())
out["alpha_min"] = float(rgba[..., 3].min())
out["tolerance"] = float(data["render"]["tolerance"])
out["leaf_tile"] = data["render"]["leaf_tile"]
out["tolerance_used"] = float(res.stats["tolerance_used"])
# what the engine appends to its stats line after the render (RenderEngine.update_stats cannot
# be wrapped from Python: it is RNA's)
out["stats_note"] = eng.dim_image_note(res.stats)
out["trans_alpha"] = float(np.abs(trans - (1 - rgba[..., 3])).max())
# flipped rows would put the cloud's top at the bottom: compare per-row coverage
out["row_coverage_engine"] = rgba[..., 3].sum(1).round(3).tolist()
out["row_coverage_render"] = res.rgba[..., 3].sum(1).round(3).tolist()

# ---- resolution % and border ---------------------------------------------------------------
scene.render.resolution_percentage = 50
ch = render_exr(scene, "half.exr")
out["half_shape"] = list(find(ch, "Combined.A").shape)
scene.render.resolution_percentage = 100
scene.render.use_border = True
scene.render.border_min_x, scene.render.border_max_x = 0.25, 0.75
scene.render.border_min_y, scene.render.border_max_y = 0.0, 0.5
scene.render.use_crop_to_border = True
ch = render_exr(scene, "crop.exr")
crop = find(ch, "Combined.A")
out["crop_shape"] = list(crop.shape)
# the crop is the bottom half (Blender y from the bottom), columns 12..36
out["crop_diff"] = float(np.abs(crop - rgba[16:32, 12:36, 3]).max())
scene.render.use_crop_to_border = False
ch = render_exr(scene, "border.exr")
bord = find(ch, "Combined.A")
out["border_shape"] = list(bord.shape)
out["border_inside_diff"] = float(np.abs(bord[16:32, 12:36] - rgba[16:32, 12:36, 3]).max())
outside = bord.copy()
outside[16:32, 12:36] = 0
out["border_outside_max"] = float(outside.max())
scene.render.use_border = False

# ---- a dim image: the world black (no sky light, nothing behind the film) ---------------------
old_world = tuple(scene.world.color)
scene.world.color = (0.0, 0.0, 0.0)
strengths = []                  # Blender 5 worlds keep their colour in a Background node
for n in (scene.world.node_tree.nodes if getattr(scene.world, "node_tree", None) else []):
    if n.bl_idname == "ShaderNodeBackground":
        strengths.append((n, n.inputs["Strength"].default_value))
        n.inputs["Strength"].default_value = 0.0
dim, dim_data = eng.render_frame(bpy.context.evaluated_depsgraph_get())
out["dim_background"] = dim_data["background"]
out["dim_tolerance"] = float(dim.stats["tolerance"])
out["dim_tolerance_used"] = float(dim.stats["tolerance_used"])
out["dim_note"] = eng.dim_image_note(dim.stats)
scene.world.color = old_world
for n, v in strengths:
    n.inputs["Strength"].default_value = v

# ---- cancel -------------------------------------------------------------------------------
t0 = time.perf_counter()
try:
    eng.render_frame(bpy.context.evaluated_depsgraph_get(), cancel=lambda: True)
    out["cancel"] = "not cancelled"
except Exception as e:  # noqa: BLE001
    out["cancel"] = type(e).__name__
out["cancel_seconds"] = time.perf_counter() - t0

# ---- an engine whose RNA Blender freed before Python collected it ------------------------
class _Freed:
    def __getattr__(self, name):
        raise ReferenceError("StructRNA of type FunctionalCloudsRenderEngine has been removed")


try:
    eng.FunctionalCloudsRenderEngine.__del__(_Freed())
    out["del_freed"] = "quiet"
except Exception as e:  # noqa: BLE001
    out["del_freed"] = type(e).__name__

# ---- export -> import -> export ------------------------------------------------------------
# include a rotated perturbation, a surface material object and a noise texture
kid = [k for k in cloud.children if k.fclouds.is_perturbation][0]
kid.rotation_euler = (0.3, 0.5, 0.7)
cloud.rotation_euler = (0.1, 0.2, 0.3)
cloud.fclouds.texture_type = "NOISE"
scene.fclouds.use_fog = True
bpy.ops.fclouds.add_primitive(primitive="CYLINDER")
cyl = bpy.context.active_object
cyl.fclouds.material_type = "SURFACE"
cyl.location = (3.0, 1.0, 0.0)
bpy.context.view_layer.update()
d1 = json.loads(json.dumps(ex.export_scene(bpy.context.evaluated_depsgraph_get())))
out["d1_quadric_perts"] = sum("quadric" in p for o in d1["objects"] for p in o["perturbations"])
path = os.path.join(tmp, "rt.json")
with open(path, "w") as f:
    json.dump(d1, f)
reset_scene(bpy, (48, 32))
for o in list(bpy.data.objects):
    bpy.data.objects.remove(o)
bpy.ops.fclouds.import_scene(filepath=path)
bpy.context.view_layer.update()
d2 = json.loads(json.dumps(ex.export_scene(bpy.context.evaluated_depsgraph_get())))
out["roundtrip_identical"] = d1 == d2
if d1 != d2:
    diffs = [k for k in d1 if d1[k] != d2.get(k)]
    out["roundtrip_diff_keys"] = diffs
    out["roundtrip_d1"] = {k: d1[k] for k in diffs}
    out["roundtrip_d2"] = {k: d2.get(k) for k in diffs}
emit(out)
