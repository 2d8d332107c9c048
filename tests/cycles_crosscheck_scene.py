"""Build the cross-check scene with bpy, render it with Cycles, save the linear RGB as .npy.

Run in a subprocess (bpy is heavy and keeps global state):

    python tests/cycles_crosscheck_scene.py PARAMS.json OUT.npy

PARAMS (see tests/test_cycles_crosscheck.py): width, height, camera_matrix (4x4 world, Blender
convention), fov_y_deg, radii (ellipsoid, world = object space, object at the origin), sigma
(extinction per unit), albedo, g, sun_direction (the direction the light travels), irradiance, samples, seed;
optional: edge (w > 0: density sigma * clamp(-F/w, 0, 1), else hard), perturbations (list of
{center, radii, amplitude}, F += amplitude * max(1 - |(X - center)/radii|^2, 0)^3), box (half
extents of the enclosing box mesh; default radii + 5 %).

Mapping (docs/lighting.md): the ellipsoid's density is computed by shader math nodes from the
object-space position, F = (x/a)^2 + (y/b)^2 + (z/c)^2 - 1 (+ perturbations), density = sigma * (F < 0)
(or sigma * clamp(-F/w, 0, 1) with a soft edge), inside a box
mesh that encloses it; Volume Scatter (colour = albedo, anisotropy = g) + Volume Absorption
(colour black, density sigma (1 - albedo)) so that sigma_t = sigma, sigma_s = albedo sigma; a Sun
lamp of Strength = irradiance, Angle 0; black world; single scattering = max bounces 0 (Cycles
still evaluates direct light at the first volume scattering event: bounce 0 is direct lighting);
pixel filter Box of width 1 px (like our renderer's samples jittered over the pixel).
"""

import json
import sys

import bpy
import numpy as np
from mathutils import Matrix, Vector


def main(params_path, out_path):
    P = json.load(open(params_path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    cy = sc.cycles
    cy.device = "CPU"
    cy.samples = int(P["samples"])
    cy.seed = int(P["seed"])
    cy.use_denoising = False
    cy.use_adaptive_sampling = False
    cy.max_bounces = 0
    cy.volume_bounces = 0
    cy.diffuse_bounces = cy.glossy_bounces = cy.transmission_bounces = 0
    cy.transparent_max_bounces = 8
    cy.volume_step_rate = float(P.get("volume_step_rate", 0.1))
    cy.volume_max_steps = 4096
    cy.pixel_filter_type = "BOX"
    cy.filter_width = 1.0
    cy.sample_clamp_direct = 0.0
    cy.sample_clamp_indirect = 0.0
    sc.render.threads_mode = "FIXED"
    sc.render.threads = 2
    sc.render.resolution_x = int(P["width"])
    sc.render.resolution_y = int(P["height"])
    sc.render.resolution_percentage = 100
    sc.render.film_transparent = False
    sc.view_settings.view_transform = "Standard"
    sc.view_settings.look = "None"
    sc.view_settings.exposure = 0.0
    sc.view_settings.gamma = 1.0
    sc.render.image_settings.file_format = "OPEN_EXR"
    sc.render.image_settings.color_depth = "32"

    world = bpy.data.worlds.new("black")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    sc.world = world

    # camera
    cam = bpy.data.cameras.new("cam")
    cam.sensor_fit = "VERTICAL"
    cam.angle_y = np.radians(P["fov_y_deg"])
    cam.clip_start = 0.01
    cam.clip_end = 1000.0
    co = bpy.data.objects.new("cam", cam)
    co.matrix_world = Matrix(P["camera_matrix"])
    sc.collection.objects.link(co)
    sc.camera = co

    # box mesh enclosing the cloud (object space = world space); "box" = its half extents
    # (default: the ellipsoid's radii + 5 %)
    a, b, c = (float(r) for r in P.get("box", [1.05 * float(r) for r in P["radii"]]))
    verts = [(x, y, z) for x in (-a, a) for y in (-b, b) for z in (-c, c)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    me = bpy.data.meshes.new("box")
    me.from_pydata(verts, [], faces)
    me.update()
    ob = bpy.data.objects.new("cloud", me)
    sc.collection.objects.link(ob)

    mat = bpy.data.materials.new("cloud")
    mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    tc = nt.nodes.new("ShaderNodeTexCoord")
    sep = nt.nodes.new("ShaderNodeSeparateXYZ")
    nt.links.new(tc.outputs["Object"], sep.inputs[0])

    def math_node(op, x, y=None, clamp=False):
        """A Math node op(x, y); x, y are sockets or numbers."""
        n = nt.nodes.new("ShaderNodeMath")
        n.operation = op
        n.use_clamp = clamp
        for i, v in enumerate((x, y)):
            if v is None:
                continue
            if isinstance(v, (int, float)):
                n.inputs[i].default_value = float(v)
            else:
                nt.links.new(v, n.inputs[i])
        return n.outputs[0]

    def sum_sq(center, radii):
        """Sum_i ((X_i - c_i) / r_i)^2 from the object-space position."""
        acc = None
        for i, (ci, r) in enumerate(zip(center, radii)):
            d = math_node("DIVIDE", math_node("SUBTRACT", sep.outputs[i], float(ci)), float(r))
            sq = math_node("MULTIPLY", d, d)
            acc = sq if acc is None else math_node("ADD", acc, sq)
        return acc

    # F = (x/a)^2 + (y/b)^2 + (z/c)^2 - 1 + sum_i f_i max(Q_i, 0)^3,
    # Q_i = 1 - sum(((X - c_i)/r_i)^2)   (docs/scene-format.md, perturbations)
    F = math_node("SUBTRACT", sum_sq((0.0, 0.0, 0.0), P["radii"]), 1.0)
    for pt in P.get("perturbations", []):
        q = math_node("MAXIMUM", math_node("SUBTRACT", 1.0, sum_sq(pt["center"], pt["radii"])), 0.0)
        q3 = math_node("MULTIPLY", math_node("MULTIPLY", q, q), q)
        F = math_node("ADD", F, math_node("MULTIPLY", q3, float(pt["amplitude"])))
    edge = float(P.get("edge", 0.0))
    if edge > 0:
        inside = math_node("MULTIPLY", F, -1.0 / edge, clamp=True)      # clamp(-F/w, 0, 1)
    else:
        inside = math_node("LESS_THAN", F, 0.0)                         # (F < 0)
    inside = inside.node
    albedo = float(P["albedo"])
    sig_s = nt.nodes.new("ShaderNodeMath")
    sig_s.operation = "MULTIPLY"
    nt.links.new(inside.outputs[0], sig_s.inputs[0])
    sig_s.inputs[1].default_value = float(P["sigma"]) * albedo
    scat = nt.nodes.new("ShaderNodeVolumeScatter")
    scat.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    scat.inputs["Anisotropy"].default_value = float(P["g"])
    nt.links.new(sig_s.outputs[0], scat.inputs["Density"])
    shader = scat
    if albedo < 1.0:
        sig_a = nt.nodes.new("ShaderNodeMath")
        sig_a.operation = "MULTIPLY"
        nt.links.new(inside.outputs[0], sig_a.inputs[0])
        sig_a.inputs[1].default_value = float(P["sigma"]) * (1.0 - albedo)
        absn = nt.nodes.new("ShaderNodeVolumeAbsorption")
        absn.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        nt.links.new(sig_a.outputs[0], absn.inputs["Density"])
        add = nt.nodes.new("ShaderNodeAddShader")
        nt.links.new(scat.outputs[0], add.inputs[0])
        nt.links.new(absn.outputs[0], add.inputs[1])
        shader = add
    nt.links.new(shader.outputs[0], out.inputs["Volume"])
    mat.cycles.volume_sampling = "DISTANCE"
    mat.cycles.homogeneous_volume = False
    ob.data.materials.append(mat)

    # sun: light travels along the lamp's local -Z
    sun = bpy.data.lights.new("sun", "SUN")
    sun.energy = float(P["irradiance"])
    sun.angle = float(P.get("sun_angle", 0.0))
    so = bpy.data.objects.new("sun", sun)
    d = Vector(P["sun_direction"]).normalized()
    so.rotation_euler = d.to_track_quat("-Z", "Y").to_euler()
    sc.collection.objects.link(so)

    exr = out_path + ".exr"
    sc.render.filepath = exr
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(exr)
    w, h = img.size
    px = np.array(img.pixels[:], dtype=np.float32).reshape(h, w, 4)[::-1, :, :3]   # row 0 = top
    np.save(out_path, px)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
