#!/usr/bin/env python3
"""Render a .blend through the ``bpy`` package, without a Blender binary.

    python tools/render_blend.py FILE.blend -o OUT.(exr|png) [--frame N] [--zip EXT.zip]
                                 [--samples N] [--json]

Run it with an interpreter that has the bpy wheel (Python 3.11 for bpy 4.2-5.0, 3.13 for
5.1+). It makes a temporary HOME (isolated user config), installs and enables the Functional
Clouds extension — from ``--zip`` if given, else a zip built from this source tree with
tools/build_extension.py (without the OpenEXR wheels) — opens the file, renders the frame with
the scene's engine and compositing (F12 semantics; the base scene of a composited file renders
with its own engine, e.g. Cycles), and writes OUT: ``.exr`` as RGBA float OpenEXR, ``.png`` as
8-bit RGBA. Exit status: 0 written, 1 render/file error (message on stderr), 2 bad arguments.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG = "bl_ext.user_default.functional_clouds"


def _build_zip(tmp: str) -> str:
    r = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "build_extension.py"),
                        "--output-dir", tmp, "--no-wheels", "--json"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError("could not build the extension:\n" + r.stdout + r.stderr)
    return json.loads(r.stdout.strip().splitlines()[-1])["zips"][0]


def _child(args) -> int:
    """Runs in a fresh interpreter with HOME set (bpy may only be imported once)."""
    import bpy
    bpy.ops.extensions.package_install_files(filepath=args.zip, repo="user_default",
                                             enable_on_install=True)
    if PKG not in bpy.context.preferences.addons.keys():
        print("render_blend: the Functional Clouds extension did not enable", file=sys.stderr)
        return 1
    try:
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend), load_ui=False)
    except RuntimeError as e:
        print(f"render_blend: cannot open {args.blend}: {e}", file=sys.stderr)
        return 1
    scene = bpy.context.scene
    if args.frame is not None:
        scene.frame_set(args.frame)
    if args.samples:
        scene.fclouds.samples_per_pixel = args.samples
    out = os.path.abspath(args.output)
    ims = scene.render.image_settings
    if hasattr(ims, "media_type"):
        ims.media_type = "IMAGE"
    if out.lower().endswith(".exr"):
        ims.file_format = "OPEN_EXR"
        ims.color_depth = "32"
    else:
        ims.file_format = "PNG"
        ims.color_depth = "8"
    ims.color_mode = "RGBA"
    scene.render.use_file_extension = False
    scene.render.filepath = out
    try:
        bpy.ops.render.render(write_still=True)
    except RuntimeError as e:
        print(f"render_blend: render failed: {str(e).strip()}", file=sys.stderr)
        return 1
    if not os.path.exists(out):
        print(f"render_blend: nothing was written to {out}", file=sys.stderr)
        return 1
    r = scene.render
    info = {"output": out, "frame": scene.frame_current, "engine": r.engine,
            "width": r.resolution_x * r.resolution_percentage // 100,
            "height": r.resolution_y * r.resolution_percentage // 100}
    print("RENDER_BLEND " + json.dumps(info))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("blend")
    ap.add_argument("-o", "--output", required=True, help="output .exr or .png")
    ap.add_argument("--frame", type=int, default=None)
    ap.add_argument("--zip", default=None, help="extension zip (default: build from source)")
    ap.add_argument("--samples", type=int, default=None, help="override samples per pixel")
    ap.add_argument("--json", action="store_true", help="print a JSON summary")
    ap.add_argument("--_child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if not a.output.lower().endswith((".exr", ".png")):
        print("render_blend: the output must end in .exr or .png", file=sys.stderr)
        return 2
    if a._child:
        return _child(a)
    if not os.path.exists(a.blend):
        print(f"render_blend: no such file: {a.blend}", file=sys.stderr)
        return 1
    tmp = tempfile.mkdtemp(prefix="fclouds_render_blend_")
    try:
        z = a.zip or _build_zip(tmp)
        env = dict(os.environ, HOME=os.path.join(tmp, "home"))
        os.makedirs(env["HOME"])
        cmd = [sys.executable, os.path.abspath(__file__), a.blend, "-o", a.output,
               "--zip", z, "--_child"]
        if a.frame is not None:
            cmd += ["--frame", str(a.frame)]
        if a.samples:
            cmd += ["--samples", str(a.samples)]
        r = subprocess.run(cmd, env=env, capture_output=True, text=True)
        summary = [ln for ln in r.stdout.splitlines() if ln.startswith("RENDER_BLEND ")]
        if r.returncode != 0 or not summary:
            err = r.stderr.strip().splitlines()
            msgs = [ln for ln in err if ln.startswith("render_blend:")] or err[-5:]
            print("\n".join(msgs) or "render_blend: render failed", file=sys.stderr)
            return 1
        info = json.loads(summary[-1][len("RENDER_BLEND "):])
        print(json.dumps(info) if a.json else f"wrote {info['output']}")
        return 0
    except RuntimeError as e:
        print(f"render_blend: {e}", file=sys.stderr)
        return 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
