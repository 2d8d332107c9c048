#!/usr/bin/env python3
"""Build examples/demo.blend: a cumulus cloud over a small ground plane and a cube, a sun and a
camera, composited over Cycles (Setup Compositing). Run with a bpy interpreter:

    python examples/make_demo_blend.py [-o examples/demo.blend] [--size 320 180]

then render it headless with ``python tools/render_blend.py examples/demo.blend -o demo.png``.
The .blend is generated, not committed.
"""
import argparse
import atexit
import json
import os
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("-o", "--output", default=os.path.join(ROOT, "examples", "demo.blend"))
    ap.add_argument("--size", type=int, nargs=2, default=(320, 180))
    a = ap.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix="fclouds_demo_")      # the built zip and its install
    atexit.register(shutil.rmtree, tmp, True)             # after bpy lets go of it
    os.environ["HOME"] = os.path.join(tmp, "home")       # isolated user config, before bpy
    os.makedirs(os.environ["HOME"])
    r = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "build_extension.py"),
                        "--output-dir", tmp, "--no-wheels", "--json"],
                       capture_output=True, text=True)
    if r.returncode:
        sys.exit(r.stdout + r.stderr)
    zip_path = json.loads(r.stdout.strip().splitlines()[-1])["zips"][0]

    import bpy
    from mathutils import Euler
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                             enable_on_install=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.name = "Clouds"
    scene.render.engine = "FUNCTIONAL_CLOUDS"
    scene.render.resolution_x, scene.render.resolution_y = a.size
    scene.render.resolution_percentage = 100
    world = bpy.data.worlds.new("Sky")
    world.color = (0.08, 0.16, 0.4)
    scene.world = world

    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    cam.location = (0.0, -14.0, 3.0)
    cam.rotation_euler = Euler((1.45, 0.0, 0.0))
    cam.data.lens = 35.0
    scene.camera = cam
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 6.0
    sun.data.angle = 0.05
    sun.rotation_euler = Euler((0.7, 0.2, 0.5))
    scene.collection.objects.link(sun)

    bpy.ops.mesh.primitive_plane_add(size=12.0, location=(0.0, 0.0, -1.5))
    ground = bpy.context.active_object
    ground.name = "Ground"
    mat = bpy.data.materials.new("Ground")
    mat.diffuse_color = (0.3, 0.45, 0.2, 1.0)
    ground.data.materials.append(mat)
    bpy.ops.mesh.primitive_cube_add(size=1.2, location=(1.8, -1.0, -0.9))
    cube = bpy.context.active_object
    cube.name = "Cube"
    mat = bpy.data.materials.new("Cube")
    mat.diffuse_color = (0.8, 0.2, 0.1, 1.0)
    cube.data.materials.append(mat)

    bpy.ops.fclouds.add_cloud(seed=3, bumps=12, location=(0.0, 0.0, 1.0))
    cloud = bpy.context.active_object
    cloud.fclouds.density = 2.5
    scene.fclouds.quality_preset = "PREVIEW"
    bpy.ops.fclouds.setup_compositing(base_engine="CYCLES")
    base = scene.fclouds.base_scene
    base.cycles.samples = 16
    base.cycles.use_denoising = False
    bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(a.output), compress=True)
    size = os.path.getsize(a.output)
    print(f"wrote {a.output} ({size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
