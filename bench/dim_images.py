"""Dim images: the tolerance held against the image's brightness (addon/render/brightness.py).

The benchmark's scenes over black (no background behind the clouds), each at a sweep of
tolerances, rendered as they are now (held: a pre-pass measures the image's brightness Q and
the render runs at a finer tolerance where Q > 2) and at the tolerance as given
(``hold_brightness=False``, what the renderer did before), against a converged reference of
the same scene (tolerance 1e-4, max_step 0.005, not cached).  Error as in speed_vs_error.py
(RMSE of RGBA over the mean of the reference's RGB); time: median of --runs renders.

    .venv/bin/python bench/dim_images.py [--scenes target,demo,wispy] [--tols 0.1,0.03,0.01]
"""

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import scenes  # noqa: E402
from fclouds import render_scene  # noqa: E402
from fclouds import scene as sc  # noqa: E402


def over_black(name, w, h, **render):
    data = copy.deepcopy(scenes.SCENES[name](w, h, **render))
    data["background"] = [0.0, 0.0, 0.0]
    return sc.validate(data, base_dir=scenes.BASE_DIR)


def err(rgba, ref):
    return float(np.sqrt(np.mean((rgba - ref) ** 2)) / ref[..., :3].mean())


def timed(scene, hold, runs):
    times, res = [], None
    for _ in range(runs):
        t = time.perf_counter()
        res = render_scene(scene, base_dir=scenes.BASE_DIR, hold_brightness=hold)
        times.append(time.perf_counter() - t)
    return statistics.median(times), res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="target,demo,wispy")
    ap.add_argument("--tols", default="0.1,0.03,0.01,0.003")
    ap.add_argument("--size", type=int, nargs=2, default=(320, 180))
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args(argv)
    W, H = a.size
    print("| scene | tolerance | Q | tolerance used | held: s / error | as given: s / error |")
    print("|---|---|---|---|---|---|")
    for name in a.scenes.split(","):
        ref = render_scene(over_black(name, W, H, tolerance=1e-4, max_step=0.005),
                           base_dir=scenes.BASE_DIR).rgba
        for tol in (float(x) for x in a.tols.split(",")):
            s = over_black(name, W, H, tolerance=tol)
            render_scene(s, base_dir=scenes.BASE_DIR)              # warm (workers, caches)
            t_h, r_h = timed(s, True, a.runs)
            t_g, r_g = timed(s, False, a.runs)
            e_h, e_g = err(r_h.rgba, ref), err(r_g.rgba, ref)
            q = r_h.stats["brightness_q"]
            print(f"| {name} | {tol:g} | {q if q is None else round(q, 2)} | "
                  f"{r_h.stats['tolerance_used']:.3g} | {t_h:.3f} / {100 * e_h:.2f} %"
                  f"{'' if e_h <= tol else ' (above)'} | {t_g:.3f} / {100 * e_g:.2f} %"
                  f"{'' if e_g <= tol else ' (above)'} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
