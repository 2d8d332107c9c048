"""tools/render_blend.py and examples/make_demo_blend.py, end to end (small size)."""
import os
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_demo_blend_renders_headless(bpy_python, extension_zip, tmp_path):
    blend = tmp_path / "demo.blend"
    env = dict(os.environ, HOME=str(tmp_path / "home"))
    r = subprocess.run([bpy_python, os.path.join(ROOT, "examples", "make_demo_blend.py"),
                        "-o", str(blend), "--size", "64", "36"],
                       capture_output=True, text=True, timeout=240, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert blend.exists() and blend.stat().st_size < 1_000_000
    out = tmp_path / "demo.exr"
    r = subprocess.run([bpy_python, os.path.join(ROOT, "tools", "render_blend.py"), str(blend),
                        "-o", str(out), "--zip", extension_zip, "--frame", "1"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    import numpy as np
    import OpenEXR
    with OpenEXR.File(str(out)) as f:
        ch = f.channels()
        rgba = np.array(ch["RGBA"].pixels) if "RGBA" in ch else None
    assert rgba is not None and rgba.shape == (36, 64, 4)
    assert np.isfinite(rgba).all() and rgba[..., 3].min() > 0.99    # composited, opaque sky
    # bad file: clear one-line error, exit 1
    r = subprocess.run([bpy_python, os.path.join(ROOT, "tools", "render_blend.py"),
                        str(tmp_path / "missing.blend"), "-o", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "no such file" in r.stderr
