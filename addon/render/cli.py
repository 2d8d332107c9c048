"""Command line: ``fclouds render``, ``fclouds validate``, ``fclouds render-blend``.

Every failure ends with a one-line message on stderr and a non-zero exit status: 2 for bad input
(scene errors, bad arguments), 1 for a failed render or write, 130 when interrupted.
"""

import argparse
import subprocess
import sys
import time
from pathlib import Path

from .errors import RenderCancelled, SceneError


def _progress_printer(stream):
    if not stream.isatty():
        return None
    t0 = time.perf_counter()
    last = [-1.0]

    def show(frac):
        if frac - last[0] < 0.01 and frac < 1.0:
            return
        last[0] = frac
        n = int(frac * 30)
        stream.write(f"\r[{'#' * n}{'.' * (30 - n)}] {frac * 100:5.1f}%  "
                     f"{time.perf_counter() - t0:6.1f} s")
        if frac >= 1.0:
            stream.write("\n")
        stream.flush()
    return show


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
    if v < 1 or v > 32768:
        raise argparse.ArgumentTypeError(f"must be between 1 and 32768, got {v}")
    return v


def _cannot_write(out, e):
    """The SceneError of -o out, which OSError e refused."""
    return SceneError("-o", f"cannot write {str(out)!r}: {e.strerror or e}")


def cmd_render(args):
    from . import image_io, scene as sc
    from .renderer import render_scene
    outs = [Path(o) for o in args.output]
    for out in outs:
        if out.suffix.lower() not in (".exr", ".png"):
            raise SceneError("-o", f"output must end in .exr or .png, got {out.name!r}")
        try:
            image_io.check_writable(out)       # before the render, not after it
        except OSError as e:
            raise _cannot_write(out, e) from None
    data = sc.read(args.scene)
    if args.width or args.height:
        cam = data.get("camera") if isinstance(data, dict) else None
        if isinstance(cam, dict):
            if args.width:
                cam["width"] = args.width
            if args.height:
                cam["height"] = args.height
    if args.samples is not None and isinstance(data, dict):
        data.setdefault("render", {})["samples_per_pixel"] = args.samples
    if args.tolerance is not None and isinstance(data, dict):
        data.setdefault("render", {})["tolerance"] = args.tolerance
    if args.threads is not None and isinstance(data, dict):
        data.setdefault("render", {})["threads"] = args.threads
    if args.parallel is not None and isinstance(data, dict):
        data.setdefault("render", {})["parallel"] = args.parallel
    if args.adaptive_pixels is not None and isinstance(data, dict):
        data.setdefault("render", {})["adaptive_pixels"] = args.adaptive_pixels == "on"
    base_dir = Path(args.scene).resolve().parent
    scene = sc.validate(data, base_dir=base_dir)
    result = render_scene(scene, base_dir=base_dir, progress=_progress_printer(sys.stderr))
    for out in outs:
        rgba = result.rgba
        if out.suffix.lower() == ".png" and not scene["film_transparent"]:
            # the background fills every pixel: the 8-bit view is opaque (the EXR keeps A)
            rgba = rgba.copy()
            rgba[..., 3] = 1.0
        try:
            image_io.write_image(out, rgba, result.depth)
        except OSError as e:
            raise _cannot_write(out, e) from None
    if args.stats:
        s = result.stats
        print(f"{', '.join(map(str, outs))}: {scene['camera']['width']}x{scene['camera']['height']} "
              f"in {s['seconds']:.3f} s ({s['mode']}, {s['threads']} {s['parallel']}), "
              f"rays {s['rays']}, samples {s['samples']}, "
              f"cells visited {s['cells_visited']}, culled {s['cells_culled']}, "
              f"leaves {s['leaves']}")
        ph = s.get("phase_seconds") or {}
        if ph:
            # where the time went (renderer.render_scene; in threads the light grids build
            # beside the cells and batches)
            light = f", light grids {s['light_build_seconds']:.3f} s beside them" \
                if "light_build_seconds" in s and "workers" not in ph else ""
            print("  time: " + ", ".join(f"{k} {v:.3f} s" for k, v in ph.items()) + light)
        for k, w in enumerate(s.get("worker_phase_seconds") or []):
            if w:
                print(f"  worker {k}: " + ", ".join(f"{name} {v:.3f} s" for name, v in w.items()))
        if s.get("tolerance_used", s.get("tolerance")) != s.get("tolerance"):
            print(f"  tolerance {s['tolerance']:g} held against a dim image (brightness "
                  f"{s['brightness_q']:.2f}): rendered at {s['tolerance_used']:.3g}")
    return 0


def cmd_validate(args):
    from . import scene as sc
    try:
        data = sc.read(args.scene)
    except SceneError as e:
        print(f"{args.scene}: {e}", file=sys.stderr)
        return 2
    found = sc.problems(data, base_dir=Path(args.scene).resolve().parent)
    if found:
        for path, msg in found:
            print(f"{args.scene}: {path}: {msg}" if path else f"{args.scene}: {msg}")
        print(f"{args.scene}: {len(found)} problem(s)", file=sys.stderr)
        return 2
    print(f"{args.scene}: valid")
    return 0


def _render_blend_script():
    here = Path(__file__).resolve().parent
    for cand in (here.parent.parent / "tools" / "render_blend.py",):
        if cand.is_file():
            return cand
    return None


def cmd_render_blend(args):
    script = _render_blend_script()
    if script is None:
        raise SceneError("render-blend", "needs the project checkout (tools/render_blend.py "
                         "not found beside this installation)")
    cmd = [sys.executable, str(script), args.blend, "-o", args.output]
    if args.frame is not None:
        cmd += ["--frame", str(args.frame)]
    return subprocess.call(cmd)


def build_parser():
    p = argparse.ArgumentParser(prog="fclouds", description="Functional Clouds renderer")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render a scene description to an EXR or PNG file")
    r.add_argument("scene", help="scene description (.json)")
    r.add_argument("-o", "--output", required=True, action="append",
                   help="output file, .exr or .png (repeat for several files of one render)")
    r.add_argument("--width", type=_positive_int, help="override camera.width")
    r.add_argument("--height", type=_positive_int, help="override camera.height")
    r.add_argument("--samples", type=_positive_int, help="override render.samples_per_pixel")
    r.add_argument("--tolerance", type=float, help="override render.tolerance")
    r.add_argument("--threads", type=int, help="override render.threads (0 = as many as cores, "
                   "at most 4)")
    r.add_argument("--parallel", choices=["auto", "threads", "processes"],
                   help="override render.parallel (processes: worker processes, faster than "
                   "threads; see docs/scene-format.md)")
    r.add_argument("--adaptive-pixels", choices=["on", "off"],
                   help="override render.adaptive_pixels (on: at tolerance 0.02 or more, every "
                   "second pixel first and the others where their neighbours disagree)")
    r.add_argument("--stats", action="store_true", help="print timing and subdivision figures")
    r.set_defaults(func=cmd_render)
    v = sub.add_parser("validate", help="check a scene description and print every problem")
    v.add_argument("scene")
    v.set_defaults(func=cmd_validate)
    b = sub.add_parser("render-blend", help="render a .blend through the bpy package")
    b.add_argument("blend")
    b.add_argument("-o", "--output", required=True)
    b.add_argument("--frame", type=int)
    b.set_defaults(func=cmd_render_blend)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except SceneError as e:
        print(f"fclouds: error: {e}", file=sys.stderr)
        return 2
    except RenderCancelled:
        print("fclouds: cancelled", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("\nfclouds: interrupted", file=sys.stderr)
        return 130
    except (OSError, ValueError) as e:
        print(f"fclouds: error: {e}", file=sys.stderr)
        return 1
    except MemoryError:
        print("fclouds: error: out of memory (lower the resolution or samples)", file=sys.stderr)
        return 1
    except RuntimeError as e:          # a render worker process failed (parallel.py)
        print(f"fclouds: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
