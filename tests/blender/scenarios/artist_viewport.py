"""Viewport pieces testable headless: the viewport camera read back from view/projection
matrices (a Blender camera's own), and a progressive render of the exported viewport scene."""
import importlib
import json
import os
import sys
import types

sys.path.insert(0, os.path.dirname(__file__))
from _common import emit, install, reset_scene  # noqa: E402

bpy, pkg = install(sys.argv[1])
import numpy as np  # noqa: E402

eng = importlib.import_module(pkg + ".engine")
ex = importlib.import_module(pkg + ".sync.export")
vp = importlib.import_module(pkg + ".viewport")
out = {}
scene = reset_scene(bpy, (64, 36))
bpy.ops.fclouds.add_cloud(kind="SMOKE_PUFF", seed=1, scale=1.0, location=(0, 0, 0))
cam = scene.camera
res = []
for ctype, shift in (("PERSP", (0.0, 0.0)), ("PERSP", (0.1, -0.05)), ("ORTHO", (0.05, 0.02))):
    cam.data.type = ctype
    cam.data.ortho_scale = 5.0
    cam.data.shift_x, cam.data.shift_y = shift
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()
    ref = ex.export_scene(dg)["camera"]
    P = cam.calc_matrix_camera(dg, x=64, y=36)
    rv3d = types.SimpleNamespace(view_matrix=cam.matrix_world.inverted(), window_matrix=P,
                                 is_perspective=(ctype == "PERSP"))
    got = eng.viewport_camera(rv3d, 64, 36)
    k = "fov_y_deg" if ctype == "PERSP" else "ortho_height"
    res.append({"type": ctype, "ref": [ref[k]] + ref["shift"], "got": [got[k]] + got["shift"],
                "mw": float(np.abs(np.array(ref["matrix_world"]) -
                                   np.array(got["matrix_world"])).max()),
                "near": [ref["near"], got["near"]], "far": [ref["far"], got["far"]]})
out["cameras"] = res
# the viewport scene (camera override) renders progressively in the worker thread
cam.data.type = "PERSP"
cam.data.shift_x = cam.data.shift_y = 0.0
bpy.context.view_layer.update()
dg = bpy.context.evaluated_depsgraph_get()
P = cam.calc_matrix_camera(dg, x=96, y=54)
rv3d = types.SimpleNamespace(view_matrix=cam.matrix_world.inverted(), window_matrix=P,
                             is_perspective=True)
data = ex.export_scene(dg, size=(96, 54), check=False,
                       camera=eng.viewport_camera(rv3d, 96, 54))
sch = vp.ProgressiveScheduler()
sch.restart(json.loads(json.dumps(data)))
ok = sch.wait(120)
f = sch.latest()
out["progressive"] = {"done": ok, "error": sch.error,
                      "levels": [lv for g, lv, st in sch.log if st == "done"],
                      "shape": list(f.rgba.shape) if f else None,
                      "alpha": float(f.rgba[..., 3].max()) if f else None}
sch.stop()
emit(out)
