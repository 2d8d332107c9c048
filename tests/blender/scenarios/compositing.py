"""Clouds composited over Cycles: a cube half inside a cloud in front of a back wall."""
import os
import sys
import tempfile
from importlib import import_module

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from _common import emit, install, reset_scene  # noqa: E402

bpy, pkg = install(sys.argv[1])
eng = import_module(pkg + ".engine")
fcr = import_module(pkg + ".render")
out = {"occluder_depth_supported": "occluder_depth" in
       __import__("inspect").signature(fcr.render_scene).parameters}
tmp = tempfile.mkdtemp()
W, H = 48, 32


def emission_material(name, rgb):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    nt = m.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*rgb, 1.0)
    em.inputs["Strength"].default_value = 1.0
    o = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(em.outputs[0], o.inputs["Surface"])
    return m


def read_rgba(path):
    import OpenEXR
    with OpenEXR.File(path) as f:
        chans = f.channels()
        if "RGBA" in chans:
            return np.array(chans["RGBA"].pixels, dtype=np.float64)
        return np.stack([np.array(chans[c].pixels, dtype=np.float64) for c in "RGBA"], -1)


def render(scene, name):
    ims = scene.render.image_settings
    if hasattr(ims, "media_type"):
        ims.media_type = "IMAGE"
    ims.file_format = "OPEN_EXR"
    ims.color_mode = "RGBA"
    ims.color_depth = "32"
    scene.render.filepath = os.path.join(tmp, name)
    bpy.ops.render.render(write_still=True, scene=scene.name)
    return read_rgba(scene.render.filepath)


scene = reset_scene(bpy, (W, H))
for o in [o for o in bpy.data.objects if o.type == "LIGHT"]:
    bpy.data.objects.remove(o)
scene.world.color = (0.0, 0.0, 0.0)
scene.fclouds.ambient_strength = 0.0
# cloud: plain ellipsoid, uniform density, emissive so it is visible without lights
bpy.ops.fclouds.add_primitive(primitive="ELLIPSOID")
cloud = bpy.context.active_object
fc = cloud.fclouds
fc.radii = (2.0, 1.5, 1.0)
fc.texture_type = "NONE"
fc.density = 0.8
fc.edge = 0.02
fc.albedo = (0.0, 0.0, 0.0)
fc.emission = (1.0, 1.0, 1.0)
cloud.location = (0.0, 0.0, 0.0)
# cube half inside the cloud: x 0.7..1.7, y -1.0..0.0, z -0.7..0.3
bpy.ops.mesh.primitive_cube_add(size=1.0, location=(1.2, -0.5, -0.2))
cube = bpy.context.active_object
cube.data.materials.append(emission_material("Red", (1.0, 0.0, 0.0)))
# back wall far behind the cloud
bpy.ops.mesh.primitive_plane_add(size=40.0, location=(0.0, 6.0, 0.0), rotation=(1.5707963, 0, 0))
wall = bpy.context.active_object
wall.data.materials.append(emission_material("Blue", (0.0, 0.0, 1.0)))
cam = scene.camera
cam.data.lens = 35.0

bpy.ops.fclouds.setup_compositing(base_engine="CYCLES")
base = scene.fclouds.base_scene
base.cycles.samples = 4
base.cycles.use_denoising = False
if hasattr(base.cycles, "use_adaptive_sampling"):
    base.cycles.use_adaptive_sampling = False
base.cycles.pixel_filter_type = "BOX"
base.cycles.filter_width = 0.01
out["base_engine"] = base.render.engine

comp = render(scene, "composite.exr")
base_img = render(base, "base.exr")
# the cloud alone (no occluders, no compositing)
scene.fclouds.use_occluders = False
scene.render.use_compositing = False
clouds_free = render(scene, "clouds_free.exr")
scene.fclouds.use_occluders = True
clouds_occ = render(scene, "clouds_occ.exr")
scene.render.use_compositing = True

# pixel positions: project world points with the camera
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Vector  # noqa: E402


def pix(p):
    v = world_to_camera_view(scene, cam, Vector(p))
    return int(v.x * W), int((1 - v.y) * H)     # (column, row from the top)


pts = {"hidden": (1.6, -1.0, 0.0),    # cube face in front of the cloud surface
       "veiled": (0.85, -1.0, 0.0),   # cube face inside the cloud: 0.37 of cloud in front
       "behind": (-1.0, 0.0, 0.3)}    # only the wall behind the cloud
for k, p in pts.items():
    i, j = pix(p)
    out[k] = {"pix": [i, j], "composite": comp[j, i].tolist(), "base": base_img[j, i].tolist(),
              "clouds_free": clouds_free[j, i].tolist(), "clouds_occ": clouds_occ[j, i].tolist()}
out["composite_shape"] = list(comp.shape)
emit(out)
