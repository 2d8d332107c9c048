"""Build the cross-check scene with bpy, render it with Cycles, save the linear RGB as .npy.

Run in a subprocess (bpy is heavy and keeps global state):

    python tests/cycles_crosscheck_scene.py PARAMS.json OUT.npy

PARAMS (see tests/test_cycles_crosscheck.py): width, height, camera_matrix (4x4 world, Blender
convention), fov_y_deg, radii (ellipsoid, world = object space, object at the origin), sigma
(extinction per unit), albedo, g, sun_direction (the direction the light travels), irradiance, samples, seed.

Mapping (docs/lighting.md): the ellipsoid's density is computed by shader math nodes from the
object-space position, F = (x/a)^2 + (y/b)^2 + (z/c)^2 - 1, density = sigma * (F < 0), inside a box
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

    # box mesh enclosing the ellipsoid (object space = world space)
    a, b, c = (float(r) * 1.05 for r in P["radii"])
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
    terms = []
    for i, r in enumerate(P["radii"]):
        d = nt.nodes.new("ShaderNodeMath")
        d.operation = "DIVIDE"
        nt.links.new(sep.outputs[i], d.inputs[0])
        d.inputs[1].default_value = float(r)
        sq = nt.nodes.new("ShaderNodeMath")
        sq.operation = "MULTIPLY"
        nt.links.new(d.outputs[0], sq.inputs[0])
        nt.links.new(d.outputs[0], sq.inputs[1])
        terms.append(sq)
    s1 = nt.nodes.new("ShaderNodeMath")
    s1.operation = "ADD"
    nt.links.new(terms[0].outputs[0], s1.inputs[0])
    nt.links.new(terms[1].outputs[0], s1.inputs[1])
    s2 = nt.nodes.new("ShaderNodeMath")
    s2.operation = "ADD"
    nt.links.new(s1.outputs[0], s2.inputs[0])
    nt.links.new(terms[2].outputs[0], s2.inputs[1])
    inside = nt.nodes.new("ShaderNodeMath")   # (sum < 1) == (F < 0)
    inside.operation = "LESS_THAN"
    nt.links.new(s2.outputs[0], inside.inputs[0])
    inside.inputs[1].default_value = 1.0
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
