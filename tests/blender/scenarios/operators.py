"""Every operator, property round trip through save/load, undo, bad values."""
import json
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(__file__))
from _common import emit, install, reset_scene  # noqa: E402

bpy, pkg = install(sys.argv[1])
out = {}
tmp = tempfile.mkdtemp()
scene = reset_scene(bpy)

# ---- add_cloud / add_primitive -----------------------------------------------------------
out["add_cloud"] = list(bpy.ops.fclouds.add_cloud(seed=7, bumps=12))
cloud = bpy.context.active_object
out["cloud_name"] = cloud.name
out["children"] = len([c for c in cloud.children if c.fclouds.is_perturbation])
out["proxy_faces"] = len(cloud.data.polygons)
out["visible_camera"] = getattr(cloud, "visible_camera", None)
prims = {}
for p in ("ELLIPSOID", "CYLINDER", "CONE", "PARABOLOID", "HYPERBOLOID", "PLANE", "GENERAL"):
    r = bpy.ops.fclouds.add_primitive(primitive=p)
    ob = bpy.context.active_object
    prims[p] = {"result": list(r), "use_bounds": ob.fclouds.use_bounds,
                "faces": len(ob.data.polygons), "primitive": ob.fclouds.primitive}
out["primitives"] = prims

# ---- perturbation list ops ----------------------------------------------------------------
bpy.context.view_layer.objects.active = cloud
n0 = len(cloud.children)
out["add_pert"] = list(bpy.ops.fclouds.add_perturbation(amplitude=-0.5, radius=0.4))
n1 = len(cloud.children)
cloud.fclouds.perturbation_index = 0
out["select_pert"] = list(bpy.ops.fclouds.select_perturbation())
out["selected_is_child"] = bpy.context.active_object.parent == cloud
bpy.context.view_layer.objects.active = cloud
out["remove_pert"] = list(bpy.ops.fclouds.remove_perturbation())
n2 = len(cloud.children)
out["child_counts"] = [n0, n1, n2]
out["update_proxy"] = list(bpy.ops.fclouds.update_proxy())

# ---- proxy handler: moving a perturbation rebuilds the proxy ------------------------------
kid = [c for c in cloud.children if c.fclouds.is_perturbation][0]
v_before = len(cloud.data.vertices)
co_before = [tuple(v.co) for v in cloud.data.vertices[:5]]
kid.location.z += 1.0
kid.scale *= 1.5
bpy.context.view_layer.update()
co_after = [tuple(v.co) for v in cloud.data.vertices[:5]]
out["proxy_rebuilt_by_handler"] = (len(cloud.data.vertices) != v_before) or co_before != co_after

# ---- export / import operators ------------------------------------------------------------
for o in list(bpy.data.objects):
    if o.fclouds.is_cloud and o != cloud:
        for c in list(o.children):
            bpy.data.objects.remove(c)
        bpy.data.objects.remove(o)
path = os.path.join(tmp, "scene.json")
out["export"] = list(bpy.ops.fclouds.export_scene(filepath=path))
with open(path) as f:
    exported = json.load(f)
out["exported_objects"] = len(exported["objects"])
out["exported_perts"] = len(exported["objects"][0]["perturbations"])
reset_scene(bpy)
out["import"] = list(bpy.ops.fclouds.import_scene(filepath=path))
imported = [o for o in bpy.data.objects if o.fclouds.is_cloud]
out["imported_clouds"] = len(imported)
out["imported_perts"] = len([c for c in imported[0].children if c.fclouds.is_perturbation])

# ---- setup_compositing ----------------------------------------------------------------------
out["setup_compositing"] = list(bpy.ops.fclouds.setup_compositing())
base = bpy.context.scene.fclouds.base_scene
out["base_scene"] = base.name if base else None
out["base_engine"] = base.render.engine if base else None
out["base_camera"] = base.camera.name if base and base.camera else None

# ---- property round trip through save/load --------------------------------------------------
scene = reset_scene(bpy)
bpy.ops.fclouds.add_cloud(seed=2, bumps=5)
c = bpy.context.active_object
fc = c.fclouds
vals = {"radii": (1.25, 0.75, 0.5), "density": 3.5, "edge": 0.3, "albedo": (0.5, 0.6, 0.7),
        "phase_g": 0.4, "texture_type": "GRID", "grid_file": "//tex.npy",
        "texture_mode": "INVERSE", "use_bounds": True, "bounds_min": (-1.0, -2.0, -3.0),
        "primitive": "HYPERBOLOID", "sheets": "2", "noise_octaves": 6}
for k, v in vals.items():
    setattr(fc, k, v)
sfc = bpy.context.scene.fclouds
sfc.quality_preset = "FINAL"
sfc.use_fog = True
sfc.fog_type = "LINEAR"
for alt in (0.0, 50.0):
    la = sfc.layers.add()
    la.altitude = alt
fc.keyframe_insert("density", frame=1)
amp_kid = [k for k in c.children if k.fclouds.is_perturbation][0]
amp_kid.fclouds.perturbation_amplitude = -2.5
blend = os.path.join(tmp, "roundtrip.blend")
bpy.ops.wm.save_as_mainfile(filepath=blend)
bpy.ops.wm.open_mainfile(filepath=blend)
c2 = bpy.data.objects[c.name if False else "Cloud"]
fc2 = c2.fclouds
back = {}
for k in vals:
    v = getattr(fc2, k)
    back[k] = list(v) if hasattr(v, "__len__") and not isinstance(v, str) else v
out["saved"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vals.items()}
out["loaded"] = back
s2 = bpy.context.scene.fclouds
out["scene_loaded"] = {"tolerance": s2.tolerance, "samples": s2.samples_per_pixel,
                       "fog": s2.use_fog, "fog_type": s2.fog_type, "layers": len(s2.layers),
                       "preset": s2.quality_preset}
ad = c2.animation_data
out["animated"] = bool(ad and ad.action and any(
    "density" in fcu.data_path for fcu in getattr(ad.action, "fcurves", []) or []))
if not out["animated"] and ad and ad.action is not None:
    # Blender 5 layered actions: fcurves live in channelbags
    try:
        bag = ad.action.layers[0].strips[0].channelbag(ad.action_slot)
        out["animated"] = any("density" in fcu.data_path for fcu in bag.fcurves)
    except (AttributeError, IndexError, TypeError):
        pass
out["kid_amp"] = [k.fclouds.perturbation_amplitude for k in c2.children
                  if k.fclouds.is_perturbation][0]

# ---- undo --------------------------------------------------------------------------------
# Background mode has a window manager with one window; ed.undo runs with it in the context.
try:
    win = bpy.context.window_manager.windows[0]
    bpy.ops.ed.undo_push(message="before")
    n_before = len(bpy.data.objects)
    r_add = bpy.ops.fclouds.add_cloud(seed=9, bumps=3)    # REGISTER|UNDO: pushes its own step
    n_after = len(bpy.data.objects)
    cloud = [o for o in bpy.data.objects if o.fclouds.is_cloud][-1]
    name = cloud.name
    cloud.fclouds.density = 7.5
    bpy.ops.ed.undo_push(message="density")
    cloud.fclouds.density = 1.25
    bpy.ops.ed.undo_push(message="density again")
    with bpy.context.temp_override(window=win):
        bpy.ops.ed.undo()
    dens_undone = bpy.data.objects[name].fclouds.density
    steps = 0
    while len(bpy.data.objects) > n_before and steps < 4:
        with bpy.context.temp_override(window=win):
            if not bpy.ops.ed.undo.poll():
                break
            bpy.ops.ed.undo()
        steps += 1
    out["undo"] = {"add": list(r_add), "before": n_before, "after": n_after,
                   "density_undone": dens_undone, "undone": len(bpy.data.objects),
                   "steps": steps}
except RuntimeError as e:
    out["undo"] = {"error": str(e)}

# ---- bad values: clear reports, no traceback ------------------------------------------------
scene = reset_scene(bpy)
bpy.ops.fclouds.add_cloud(seed=1, bumps=3)
c = bpy.context.active_object
c.name = "BadCloud"
c.fclouds.radii = (2.0, 0.0, 1.0)
from importlib import import_module  # noqa: E402
ex = import_module(pkg + ".sync.export")
try:
    ex.export_scene(bpy.context.evaluated_depsgraph_get())
    out["zero_radii"] = None
except ex.SyncError as e:
    out["zero_radii"] = e.problems
c.fclouds.radii = (2.0, 1.0, 1.0)
# NaN from a driver: Blender replaces a NaN driver result by 0 (and prints a warning), which
# then is a zero radius; NaN assigned from Python stays NaN
drv = c.fclouds.driver_add("radii", 2).driver
drv.type = "SCRIPTED"
drv.use_self = False
drv.expression = "float('nan')"
bpy.app.driver_namespace["float"] = float
bpy.context.view_layer.update()
ev = c.evaluated_get(bpy.context.evaluated_depsgraph_get())
out["nan_driver_value"] = str(ev.fclouds.radii[2])
try:
    ex.export_scene(bpy.context.evaluated_depsgraph_get())
    out["nan_driver"] = None
except ex.SyncError as e:
    out["nan_driver"] = e.problems
c.fclouds.driver_remove("radii", 2)
if c.animation_data is not None:
    c.animation_data_clear()
c.fclouds.radii = (2.0, 1.0, 1.0)
bpy.context.view_layer.update()
kid = [k for k in c.children if k.fclouds.is_perturbation][0]
kid.name = "NanBump"
kid.fclouds.perturbation_amplitude = float("nan")
bpy.context.view_layer.update()
ev = kid.evaluated_get(bpy.context.evaluated_depsgraph_get())
out["nan_value"] = str(ev.fclouds.perturbation_amplitude)
try:
    ex.export_scene(bpy.context.evaluated_depsgraph_get())
    out["nan"] = None
except ex.SyncError as e:
    out["nan"] = e.problems
kid.fclouds.perturbation_amplitude = -1.0
# a perturbation squashed flat (radii further apart than the renderer accepts): the renderer's
# validator refuses it, the message names the empty, not perturbations[j]
kid.name = "FlatBump"
old_scale = tuple(kid.scale)
kid.scale = (1e-6, 1.0, 1.0)
bpy.context.view_layer.update()
try:
    ex.export_scene(bpy.context.evaluated_depsgraph_get())
    out["flat"] = None
except ex.SyncError as e:
    out["flat"] = e.problems
kid.scale = old_scale
bpy.context.view_layer.update()
# render with a bad value: an error, not a silent frame
c.fclouds.radii = (2.0, 0.0, 1.0)
scene.render.filepath = os.path.join(tmp, "bad.png")
try:
    bpy.ops.render.render(write_still=True)
    out["render_bad"] = "no exception"
except RuntimeError as e:
    out["render_bad"] = str(e)
out["bad_png_written"] = os.path.exists(scene.render.filepath)
emit(out)
