#!/usr/bin/env python3
"""Render the README gallery (docs/gallery/*.png) headless, through the extension.

Run it with an interpreter that has the bpy wheel (e.g. ``.venv/bin/python``)::

    python examples/make_gallery.py [--size 480 270] [-o docs/gallery] [--only KIND ...]
                                    [--no-blend]

It builds the extension zip (tools/build_extension.py --no-wheels), installs it into an
isolated HOME and, for every cloud generator kind, builds a scene with the extension's own
operators: ``fclouds.add_cloud(kind=..., seed=..., scale=...)``, a camera framing the cloud, a
sun and a sky colour. Each scene is exported with ``fclouds.export_scene`` to a temporary JSON
and rendered by the bundled renderer (``fclouds.render_scene``) to ``<out>/<kind>.png``
(opaque: the sky fills every pixel). Two more pictures:

* ``atmosphere.png``: cumulus clouds at increasing distances in exponential fog and a layered
  atmosphere (scene properties ``use_fog``/``fog_*`` and ``use_layers``/``layers``);
* ``over_blender_scene.png``: examples/make_demo_blend.py's .blend (a cloud composited over a
  Cycles render of a ground plane and a cube) rendered by tools/render_blend.py.

Every picture comes from this script; nothing is edited by hand. The per-picture camera, sun
and sky parameters are in SHOTS below (the generators are used as they are).
"""
import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Per kind: generator seed and size (m), camera elevation (deg, negative = looking up from
# below), azimuth (deg, 0 = from -Y), vertical field of view (deg), framing (fraction of the
# frame height the cloud's box fills), sun direction (the way the light travels, world) and
# strength, sky colour.
SKY = (0.06, 0.14, 0.38)
SUN = (0.6, 0.3, -0.75)             # from the front left, high: lit tops, shaded bases
SHOTS = {
    "CLASSIC": dict(seed=3, size=2.0, elev=8.0, azim=0.0, fov=35.0, fill=0.7,
                    sun=SUN, sun_strength=20.0, sky=SKY),
    "CUMULUS_HUMILIS": dict(seed=2, size=2.0, elev=6.0, azim=0.0, fov=35.0, fill=0.7,
                            sun=SUN, sun_strength=20.0, sky=SKY),
    "CUMULUS_MEDIOCRIS": dict(seed=1, size=2.0, elev=6.0, azim=0.0, fov=35.0, fill=0.7,
                              sun=SUN, sun_strength=20.0, sky=SKY),
    "CUMULUS_CONGESTUS": dict(seed=1, size=2.0, elev=4.0, azim=0.0, fov=35.0, fill=0.8,
                              sun=SUN, sun_strength=20.0, sky=SKY),
    "STRATUS": dict(seed=1, size=2.0, elev=-20.0, azim=0.0, fov=35.0, fill=0.9,
                    sun=(0.3, 0.3, -0.9), sun_strength=15.0, sky=(0.12, 0.16, 0.24)),
    "CIRRUS": dict(seed=1, size=2.0, elev=-75.0, azim=0.0, fov=40.0, fill=0.5,
                   sun=(0.6, 0.6, -0.5), sun_strength=20.0, sky=(0.04, 0.12, 0.42)),
    "FOG_BANK": dict(seed=1, size=2.0, elev=4.0, azim=0.0, fov=35.0, fill=0.8,
                     sun=(0.7, 0.3, -0.5), sun_strength=15.0, sky=(0.10, 0.16, 0.30),
                     ground=True),
    "SMOKE_PUFF": dict(seed=1, size=1.0, elev=5.0, azim=0.0, fov=35.0, fill=0.6,
                       sun=SUN, sun_strength=20.0, sky=(0.20, 0.24, 0.30)),
}


def _build_zip(tmp):
    r = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "build_extension.py"),
                        "--output-dir", tmp, "--no-wheels", "--json"],
                       capture_output=True, text=True)
    if r.returncode:
        sys.exit(r.stdout + r.stderr)
    return json.loads(r.stdout.strip().splitlines()[-1])["zips"][0]


def _new_scene(bpy, size, sky):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "FUNCTIONAL_CLOUDS"
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    world = bpy.data.worlds.new("Sky")
    world.color = sky
    scene.world = world
    scene.fclouds.quality_preset = "FINAL"
    scene.fclouds.ambient_strength = 0.6
    return scene


def _add_ground(bpy, half=60.0, color=(0.06, 0.08, 0.05)):
    """A functional plane (z <= 0, clipped to a box) with an opaque Phong surface."""
    bpy.ops.fclouds.add_primitive(primitive="PLANE", location=(0.0, 0.0, 0.0))
    g = bpy.context.active_object
    g.name = "Ground"
    fc = g.fclouds
    fc.bounds_min, fc.bounds_max = (-half, -half, -1.0), (half, half, 0.0)
    fc.material_type = "SURFACE"
    fc.surface_color = color
    fc.specular = 0.0
    return g


def _look_at(ob, target):
    from mathutils import Vector
    d = Vector(target) - ob.location
    ob.rotation_euler = d.to_track_quat("-Z", "Y").to_euler()


def _add_camera(bpy, scene, target, dist, elev, azim, fov):
    from mathutils import Vector
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    el, az = math.radians(elev), math.radians(azim)
    t = Vector(target)
    cam.location = t + dist * Vector((math.sin(az) * math.cos(el),
                                      -math.cos(az) * math.cos(el), math.sin(el)))
    _look_at(cam, t)
    cam.data.sensor_fit = "VERTICAL"
    cam.data.angle_y = math.radians(fov)
    cam.data.clip_start = 0.01
    cam.data.clip_end = dist * 20.0
    scene.camera = cam
    return cam


def _add_sun(bpy, scene, direction, strength):
    from mathutils import Vector
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = strength
    sun.data.angle = math.radians(0.53)
    sun.rotation_euler = Vector(direction).normalized().to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(sun)
    return sun


def _world_box(ob):
    """World-space (lo, hi) of a cloud's viewport proxy (the surface F = 0)."""
    from mathutils import Vector
    pts = [ob.matrix_world @ Vector(c) for c in ob.bound_box]
    lo = Vector([min(p[i] for p in pts) for i in range(3)])
    hi = Vector([max(p[i] for p in pts) for i in range(3)])
    return lo, hi


def _frame_box(lo, hi, fov, fill, aspect):
    """Centre and camera distance at which the box's bounding sphere fills ``fill`` of the
    frame (of its height, or of its width scaled by the aspect when that is tighter)."""
    centre = (lo + hi) / 2.0
    ext = hi - lo
    # apparent size: the larger of the height and (horizontal extent / aspect)
    horiz = max(ext[0], ext[1])
    apparent = max(ext[2], horiz / aspect)
    dist = (apparent / 2.0) / (math.tan(math.radians(fov) / 2.0) * fill) + ext[1] / 2.0
    return centre, dist


def _render(bpy, scene, path, tmp):
    """Export the scene with the extension's operator and render the JSON with fclouds."""
    import fclouds
    import fclouds.image_io
    import fclouds.scene
    js = os.path.join(tmp, os.path.splitext(os.path.basename(path))[0] + ".json")
    r = bpy.ops.fclouds.export_scene(filepath=js, check_existing=False)
    if "FINISHED" not in r:
        raise RuntimeError(f"fclouds.export_scene failed for {path}")
    data = fclouds.scene.load(js)
    t0 = time.perf_counter()
    result = fclouds.render_scene(data, base_dir=os.path.dirname(js))
    rgba = result.rgba.copy()
    if not data["film_transparent"]:
        rgba[..., 3] = 1.0          # the sky fills every pixel: an opaque picture
    fclouds.image_io.write_png(path, rgba)
    print(f"  {os.path.relpath(path, ROOT)}: {data['camera']['width']}x"
          f"{data['camera']['height']} in {time.perf_counter() - t0:.1f} s", flush=True)


def kind_picture(bpy, kind, size, out, tmp):
    s = SHOTS[kind]
    scene = _new_scene(bpy, size, s["sky"])
    bpy.ops.fclouds.add_cloud(kind=kind, seed=s["seed"], scale=s["size"],
                              location=(0.0, 0.0, 0.0))
    cloud = bpy.context.active_object
    lo, hi = _world_box(cloud)
    if s.get("ground"):
        _add_ground(bpy)
    centre, dist = _frame_box(lo, hi, s["fov"], s["fill"], size[0] / size[1])
    _add_camera(bpy, scene, centre, dist, s["elev"], s["azim"], s["fov"])
    _add_sun(bpy, scene, s["sun"], s["sun_strength"])
    _render(bpy, scene, os.path.join(out, kind.lower() + ".png"), tmp)


def atmosphere_picture(bpy, size, out, tmp):
    """Cumulus humilis at about 12, 29 and 52 m in exponential fog, with a layered atmosphere."""
    from mathutils import Vector
    sky = (0.36, 0.50, 0.74)
    scene = _new_scene(bpy, size, sky)
    for i, (x, y, z, seed) in enumerate(((-4.5, 0.0, 1.0, 2), (5.0, 16.0, 2.5, 5),
                                         (-1.0, 40.0, 7.0, 7))):
        bpy.ops.fclouds.add_cloud(kind="CUMULUS_HUMILIS", seed=seed, scale=2.0 + i,
                                  location=(x, y, z))
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    cam.location = (0.0, -12.0, 0.5)
    _look_at(cam, Vector((0.0, 20.0, 3.5)))
    cam.data.sensor_fit = "VERTICAL"
    cam.data.angle_y = math.radians(32.0)
    cam.data.clip_end = 500.0
    scene.camera = cam
    _add_sun(bpy, scene, SUN, 20.0)
    _add_ground(bpy, half=200.0)
    fc = scene.fclouds
    fc.use_fog = True
    fc.fog_type = "EXP"
    fc.fog_density = 0.006
    fc.fog_color = (0.45, 0.55, 0.72)
    fc.layers.clear()
    for alt, col, att in ((-10.0, (0.75, 0.72, 0.68), 0.01), (2.0, (0.66, 0.72, 0.82), 0.003),
                          (8.0, (0.5, 0.62, 0.85), 0.0)):
        la = fc.layers.add()
        la.altitude, la.color, la.attenuation = alt, col, att
    fc.use_layers = True
    _render(bpy, scene, os.path.join(out, "atmosphere.png"), tmp)


def blend_picture(size, out, tmp):
    """examples/make_demo_blend.py's .blend through tools/render_blend.py (own processes:
    bpy is imported once per interpreter)."""
    blend = os.path.join(tmp, "demo.blend")
    t0 = time.perf_counter()
    for cmd in ([sys.executable, os.path.join(ROOT, "examples", "make_demo_blend.py"),
                 "-o", blend, "--size", str(size[0]), str(size[1])],
                [sys.executable, os.path.join(ROOT, "tools", "render_blend.py"), blend,
                 "-o", os.path.join(out, "over_blender_scene.png")]):
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            sys.exit(f"{' '.join(cmd)} failed:\n{r.stdout}{r.stderr}")
    print(f"  {os.path.relpath(os.path.join(out, 'over_blender_scene.png'), ROOT)}: "
          f"{size[0]}x{size[1]} in {time.perf_counter() - t0:.1f} s", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, nargs=2, default=(480, 270), metavar=("W", "H"))
    ap.add_argument("-o", "--output", default=os.path.join(ROOT, "docs", "gallery"))
    ap.add_argument("--only", nargs="*", default=None,
                    help="render only these pictures (kind ids, 'atmosphere', 'blend')")
    ap.add_argument("--no-blend", action="store_true",
                    help="skip the clouds-over-a-Blender-scene picture")
    a = ap.parse_args(argv)
    out = os.path.abspath(a.output)
    os.makedirs(out, exist_ok=True)
    want = None if a.only is None else {w.upper() for w in a.only}
    t0 = time.perf_counter()
    tmp = tempfile.mkdtemp(prefix="fclouds_gallery_")
    try:
        if want is None or want - {"BLEND"}:
            os.environ["HOME"] = os.path.join(tmp, "home")  # isolated user config, before bpy
            os.makedirs(os.environ["HOME"])
            zip_path = _build_zip(tmp)
            import bpy
            bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                     enable_on_install=True)
            for kind in SHOTS:
                if want is None or kind in want:
                    kind_picture(bpy, kind, a.size, out, tmp)
            if want is None or "ATMOSPHERE" in want:
                atmosphere_picture(bpy, a.size, out, tmp)
        if not a.no_blend and (want is None or "BLEND" in want):
            blend_picture(a.size, out, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"gallery in {os.path.relpath(out, ROOT)} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
