"""Two versions of the renderer on the same machine, in one run: time and measured error.

    .venv/bin/python bench/compare_versions.py REV [--scenes target,demo] [--size 1280 720]
                                               [--tols 0.1,0.05,0.03,0.01] [--runs 3]

REV is any git revision (the other version is the working tree).  Wall times on shared cores drift
by tens of percent between runs and between machines, so a speed claim against an earlier version
is only meaningful with both measured side by side: the two renders of each setting alternate and
each keeps its fastest of --runs.  The error is measured as in speed_vs_error.py (RMSE of linear
RGBA over the reference's mean RGB) against speed_vs_error.py's 1280x720 reference (the working
tree at tolerance 3e-4, max_step 0.005; cached in bench/cache/ and shared with it).
"""

import argparse
import importlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import fclouds  # noqa: E402
import scenes  # noqa: E402
from speed_vs_error import FULL, err_metric, reference  # noqa: E402


def load_revision(rev, root):
    """Import addon/render of git revision rev as a package of its own (fclouds_<sha>)."""
    sha = subprocess.check_output(["git", "rev-parse", "--short", rev], cwd=HERE.parent,
                                  text=True).strip()
    name = f"fclouds_{sha}"
    pkg = Path(root) / name
    pkg.mkdir()
    tar = subprocess.run(["git", "archive", sha, "addon/render"], cwd=HERE.parent, check=True,
                         capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(pkg), "--strip-components=2"], input=tar, check=True)
    sys.path.insert(0, str(root))
    return importlib.import_module(name), sha


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev")
    ap.add_argument("--scenes", default="target,demo")
    ap.add_argument("--size", nargs=2, type=int, default=(1280, 720))
    ap.add_argument("--tols", default="0.1,0.05,0.03,0.01")
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args(argv)
    W, H = a.size
    with tempfile.TemporaryDirectory() as root:
        old, sha = load_revision(a.rev, root)
        print(f"{sha} against the working tree, {W}x{H}, fastest of {a.runs} (two threads)")
        for name in a.scenes.split(","):
            build = getattr(scenes, name)
            ref = reference(name, build, (W, H), FULL["hd_ref_tol"], FULL["ref_max_step"])[0]
            for tol in (float(t) for t in a.tols.split(",")):
                sc = build(W, H, tolerance=tol)
                best, errs = [np.inf, np.inf], [0.0, 0.0]
                for _ in range(a.runs):
                    for k, mod in enumerate((old, fclouds)):
                        t0 = time.perf_counter()
                        img = mod.render_scene(sc, base_dir=scenes.BASE_DIR).rgba
                        best[k] = min(best[k], time.perf_counter() - t0)
                        errs[k] = err_metric(img, ref)
                print(f"{name:8s} tol {tol:<6g} {sha}: {best[0]:6.3f} s {100 * errs[0]:5.2f} %   "
                      f"working tree: {best[1]:6.3f} s {100 * errs[1]:5.2f} %", flush=True)


if __name__ == "__main__":
    main()
