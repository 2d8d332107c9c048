# SPDX-License-Identifier: GPL-3.0-or-later
"""Scene description v1 -> Blender objects (clouds with perturbation children, camera, lights,
scene settings). The inverse of :mod:`.export`: export -> import -> export is identical (the
exact imported values are remembered in ``fclouds.roundtrip`` and reused while an object's
transform is unchanged)."""
import json
import math
import os

import bpy
import numpy as np
from mathutils import Matrix

from . import export as ex
from . import functions as fn

PRIM_ENUM = {"ellipsoid": "ELLIPSOID", "cylinder": "CYLINDER", "cone": "CONE",
             "paraboloid": "PARABOLOID", "hyperboloid": "HYPERBOLOID", "plane": "PLANE",
             "general": "GENERAL"}


def _matrix(rows):
    return Matrix([list(map(float, r)) for r in rows])


def _set_matrix_roundtrip(ob, rows, extra=None):
    """Set matrix_world from JSON rows and remember (resulting matrix -> JSON rows)."""
    ob.matrix_world = _matrix(rows)
    rec = dict(extra or {})
    # the matrix Blender reports back after decomposing into loc/rot/scale
    bpy.context.view_layer.update()
    rec["matrix_key"] = ex._mat(ob.matrix_world)
    rec["matrix_value"] = [[float(v) for v in r] for r in rows]
    ob.fclouds.roundtrip = json.dumps(rec)


def apply_primitive(fc, prim):
    fc.primitive = PRIM_ENUM[prim["type"]]
    t = prim["type"]
    if "radii" in prim:
        r = list(prim["radii"]) + [fc.radii[2]] * (3 - len(prim["radii"]))
        fc.radii = r[:3]
    if t == "hyperboloid":
        fc.sheets = str(int(prim.get("sheets", 1)))
    if t == "plane":
        fc.plane_normal = prim["normal"]
        fc.plane_offset = prim["offset"]
    if t == "general":
        fc.coefficients = [float(prim["coefficients"].get(k, 0.0)) for k in fn.COEFF_NAMES]


def apply_material(fc, mat, base_dir=None):
    if mat["type"] == "surface":
        fc.material_type = "SURFACE"
        col = mat.get("color", [1.0, 1.0, 1.0])
        if isinstance(col, dict):   # colour ramp: not editable in Blender, use its last stop
            col = col["ramp"][-1][1]
        fc.surface_color = col
        fc.surface_shading = mat.get("shading", "flat").upper()
        for k in ("ambient", "diffuse", "specular", "shininess"):
            if k in mat:
                setattr(fc, k, mat[k])
        return
    fc.material_type = "VOLUME"
    fc.density = mat["density"]
    fc.edge = mat.get("edge", 0.0)
    alb = mat.get("albedo", [1.0, 1.0, 1.0])
    if isinstance(alb, dict):
        alb = alb["ramp"][-1][1]
    fc.albedo = alb
    fc.emission = mat.get("emission", [0.0, 0.0, 0.0])
    fc.texture_mode = mat.get("texture_mode", "proportional").upper()
    fc.phase_g = mat.get("phase_g", 0.0)
    fc.phase_g2 = mat.get("phase_g2", 0.0)
    fc.phase_blend = mat.get("phase_blend", 0.0)
    tex = mat.get("texture")
    if not tex:
        fc.texture_type = "NONE"
    elif tex["type"] == "noise":
        fc.texture_type = "NOISE"
        fc.noise_seed = int(tex.get("seed", 0))
        fc.noise_frequency = tex.get("frequency", 1.0)
        fc.noise_octaves = int(tex.get("octaves", 4))
        fc.noise_gain = tex.get("gain", 0.5)
        fc.noise_lacunarity = tex.get("lacunarity", 2.0)
        fc.noise_offset = tex.get("offset", [0.0, 0.0, 0.0])
        fc.noise_stretch = tex.get("stretch", [1.0, 1.0, 1.0])
        fc.noise_resolution = int(tex.get("resolution", 64))
    else:
        fc.texture_type = "GRID"
        path = tex["file"]
        if base_dir and not os.path.isabs(path):
            path = os.path.normpath(os.path.join(base_dir, path))
        fc.grid_file = path
        fc.grid_size = tex["size"]
        fc.grid_wrap = tex.get("wrap", "repeat").upper()


def add_perturbation_child(cloud, collection, p, name=None):
    """Create a SPHERE empty child of ``cloud`` for a scene-format perturbation ``p``."""
    A, t, amp = fn.ellipsoid_from_perturbation(p)
    emp = bpy.data.objects.new(name or f"{cloud.name}.bump", None)
    emp.empty_display_type = "SPHERE"
    emp.empty_display_size = 1.0
    collection.objects.link(emp)
    emp.parent = cloud
    emp.matrix_parent_inverse = Matrix.Identity(4)
    M = np.eye(4)
    M[:3, :3] = A
    M[:3, 3] = t
    emp.matrix_basis = _matrix(M.tolist())
    emp.fclouds.is_perturbation = True
    emp.fclouds.perturbation_amplitude = amp
    # remember the exact record for the export of this child while it is not moved
    rel = ex._np(emp.matrix_parent_inverse) @ ex._np(emp.matrix_basis)
    key = [float(v) for v in rel.ravel()] + [float(emp.fclouds.perturbation_amplitude)]
    emp.fclouds.roundtrip = json.dumps({"key": key, "value": p})
    emp.hide_render = False
    return emp


def build_cloud(spec, collection, base_dir=None):
    from .. import proxy
    name = spec.get("name", "Cloud")
    me = bpy.data.meshes.new(name + "_proxy")
    ob = bpy.data.objects.new(name, me)
    collection.objects.link(ob)
    fc = ob.fclouds
    fc.is_cloud = True
    apply_primitive(fc, spec["primitive"])
    b = spec.get("bounds")
    fc.use_bounds = b is not None
    if b:
        fc.bounds_min = b["min"]
        fc.bounds_max = b["max"]
    apply_material(fc, spec["material"], base_dir)
    proxy.setup_proxy_object(ob)
    _set_matrix_roundtrip(ob, spec.get("matrix_world", np.eye(4).tolist()))
    for i, p in enumerate(spec.get("perturbations") or []):
        add_perturbation_child(ob, collection, p, name=f"{name}.bump.{i:03d}")
    proxy.update_proxy(ob, force=True)
    return ob


def build_camera(cam, scene, collection):
    cd = bpy.data.cameras.new("Camera")
    ob = bpy.data.objects.new("Camera", cd)
    collection.objects.link(ob)
    W, H = int(cam["width"]), int(cam["height"])
    scene.render.resolution_x, scene.render.resolution_y = W, H
    scene.render.resolution_percentage = 100
    cd.sensor_fit = "AUTO"
    if cam["type"] == "perspective":
        cd.type = "PERSP"
        half_y = math.tan(math.radians(cam["fov_y_deg"]) / 2)
        half_larger = half_y * max(W, H) / H
        cd.lens = (cd.sensor_width / 2) / half_larger
    else:
        cd.type = "ORTHO"
        cd.ortho_scale = cam["ortho_height"] * max(W, H) / H
    cd.shift_x, cd.shift_y = cam.get("shift", [0.0, 0.0])
    cd.clip_start = cam.get("near", 0.01)
    cd.clip_end = cam.get("far", 1000.0)
    _set_matrix_roundtrip(ob, cam["matrix_world"])
    scene.camera = ob
    return ob


def _look_down(direction):
    """Rotation matrix whose -Z axis is ``direction``."""
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    z = -d
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2] = x, y, z
    return M


def build_lights(lights, scene, collection):
    made = []
    for i, li in enumerate(lights):
        if li["type"] == "ambient":
            continue   # comes from the world colour × Sky Ambient
        if li["type"] == "sun":
            ld = bpy.data.lights.new(f"Sun.{i}", "SUN")
            ld.energy = li.get("irradiance", 1.0)
            ld.angle = li.get("angle", 0.0)
            M = _look_down(li["direction"])
        else:
            ld = bpy.data.lights.new(f"Point.{i}", "POINT")
            ld.energy = li.get("power", 1000.0)
            ld.shadow_soft_size = li.get("radius", 0.0)
            M = np.eye(4)
            M[:3, 3] = li["position"]
        ld.color = li.get("color", [1.0, 1.0, 1.0])
        ob = bpy.data.objects.new(ld.name, ld)
        collection.objects.link(ob)
        ob.matrix_world = _matrix(M.tolist())
        if li["type"] == "sun":
            bpy.context.view_layer.update()
            z = ex._np(ob.matrix_world)[:3, 2]
            ob.fclouds.roundtrip = json.dumps({
                "direction_key": [float(v) for v in -z / np.linalg.norm(z)],
                "direction_value": [float(v) for v in li["direction"]]})
        made.append(ob)
    return made


def apply_settings(data, scene):
    sfc = scene.fclouds
    r = data.get("render") or {}
    sfc.quality_preset = "CUSTOM"
    for k in ("samples_per_pixel", "transmittance_epsilon", "tolerance", "jitter", "seed",
              "adaptive_pixels"):
        if k in r and r[k] is not None:
            setattr(sfc, k, r[k])
    if r.get("max_step") is not None:
        sfc.use_max_step = True
        sfc.max_step = r["max_step"]
    else:
        sfc.use_max_step = False
    if "leaf_tile" in r:
        sfc.leaf_tile = "AUTO" if r["leaf_tile"] == "auto" else str(int(r["leaf_tile"]))
    ms = r.get("multiple_scattering")
    sfc.use_multiple_scattering = ms is not None
    if ms is not None:
        sfc.ms_octaves = int(ms.get("octaves", 4))
        sfc.ms_a, sfc.ms_b, sfc.ms_c = (float(ms.get(k, 0.5)) for k in ("a", "b", "c"))
    scene.render.film_transparent = bool(data.get("film_transparent", False))
    bg = data.get("background", [0.0, 0.0, 0.0])
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    world = scene.world
    world.color = bg
    nt = getattr(world, "node_tree", None)
    if nt is not None:
        for n in nt.nodes:
            if n.bl_idname == "ShaderNodeBackground":
                n.inputs["Color"].default_value = list(bg) + [1.0]
                n.inputs["Strength"].default_value = 1.0
    amb = [li for li in data.get("lights", []) if li["type"] == "ambient"]
    if amb:
        maxbg = max(bg) if max(bg) > 0 else 0.0
        sfc.ambient_strength = (max(amb[0]["color"]) / maxbg) if maxbg > 0 else 1.0
        sfc.ambient_occlusion = bool(amb[0].get("occlusion", False))
    else:
        sfc.ambient_strength = 0.0
    atm = data.get("atmosphere") or {}
    fog = atm.get("fog")
    sfc.use_fog = fog is not None
    if fog:
        sfc.fog_type = fog["type"].upper()
        sfc.fog_color = fog["color"]
        sfc.fog_start = fog.get("start", 0.0)
        sfc.fog_end = fog.get("end", 100.0)
        sfc.fog_density = fog.get("density", 0.01)
    layers = atm.get("layers")
    sfc.use_layers = bool(layers)
    sfc.layers.clear()
    for la in layers or []:
        item = sfc.layers.add()
        item.altitude = la["altitude"]
        item.color = la["color"]
        item.attenuation = la["attenuation"]


def import_scene(data, context, base_dir=None, with_camera=True, with_lights=True,
                 with_settings=True):
    """Build the objects of a (validated) scene description into ``context.scene``.

    Returns the list of created cloud objects."""
    scene = context.scene
    coll = context.collection or scene.collection
    clouds = [build_cloud(spec, coll, base_dir) for spec in data.get("objects", [])]
    if with_camera and data.get("camera"):
        build_camera(data["camera"], scene, coll)
    if with_lights:
        build_lights(data.get("lights", []), scene, coll)
    if with_settings:
        apply_settings(data, scene)
    return clouds
