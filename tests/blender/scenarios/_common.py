"""Shared helpers of the Blender scenario scripts (each runs in its own subprocess).

Usage inside a scenario: ``bpy, pkg = install(sys.argv[1])`` then ``emit({...})``.
The pytest side sets HOME to a fresh temporary directory (isolated user config/extensions).
"""
import json
import sys

RESULT_TAG = "FCLOUDS_RESULT "


def install(zip_path):
    import bpy
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                             enable_on_install=True)
    pkg = "bl_ext.user_default.functional_clouds"
    return bpy, pkg


def addon_module(pkg):
    return sys.modules[pkg]


def emit(result):
    sys.stdout.write("\n" + RESULT_TAG + json.dumps(result) + "\n")
    sys.stdout.flush()


def reset_scene(bpy, size=(48, 32)):
    """Empty scene with a camera looking at the origin from -Y, tiny resolution."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "FUNCTIONAL_CLOUDS"
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    from mathutils import Euler
    cd = bpy.data.cameras.new("Camera")
    cam = bpy.data.objects.new("Camera", cd)
    scene.collection.objects.link(cam)
    cam.location = (0.0, -10.0, 0.0)
    cam.rotation_euler = Euler((1.5707963, 0.0, 0.0))
    scene.camera = cam
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    scene.world.color = (0.05, 0.08, 0.12)
    if hasattr(scene.world, "use_nodes"):
        try:
            scene.world.use_nodes = False
        except (AttributeError, TypeError):
            pass
    sun = bpy.data.lights.new("Sun", "SUN")
    sun.energy = 3.0
    so = bpy.data.objects.new("Sun", sun)
    scene.collection.objects.link(so)
    so.rotation_euler = Euler((0.6, 0.2, 0.3))
    bpy.context.view_layer.update()
    return scene


def view3d_override(bpy):
    """Context override dict for operators that want a 3D view (background: none exist)."""
    return {}


def fail(msg):
    emit({"error": msg})
    sys.exit(1)
