"""Where a render's time goes, phase by phase (render stats "phase_seconds" and, in worker
processes, each worker's "worker_phase_seconds"): the median over several renders of a
benchmark scene, after warm-up renders (the workers started, the caches filled).

    .venv/bin/python bench/phases.py                     # target 320x180 at tolerance 0.1, processes
    .venv/bin/python bench/phases.py demo --tol 0.01 --res 1280 720 --parallel threads --runs 5
    .venv/bin/python bench/phases.py --density 50 --tol 0.01   # the scaling rows' dense target

In processes: this process's setup (scene compiled, brightness checked) and the workers' time;
per worker its setup (the scene compiled again), the light grids (its share and the trades),
its cells, its batches and its CPU time.  In threads the light grids build beside the cells
and the batches (light_build_seconds)."""

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import scenes  # noqa: E402
from fclouds import render_scene  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default="target", choices=sorted(scenes.SCENES))
    ap.add_argument("--density", type=float, default=None, metavar="F",
                    help="the target cloud with its density times F (the scaling rows' scenes)")
    ap.add_argument("--tol", type=float, default=0.1)
    ap.add_argument("--res", type=int, nargs=2, default=(320, 180), metavar=("W", "H"))
    ap.add_argument("--parallel", default="processes", choices=("threads", "processes"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--warmup", type=int, default=3)
    a = ap.parse_args(argv)
    kw = dict(tolerance=a.tol, parallel=a.parallel, threads=a.threads)
    if a.density is not None:
        a.scene = f"target with density x{a.density:g}"
        sc = scenes.dense(a.density, *a.res, **kw)
    else:
        sc = scenes.SCENES[a.scene](*a.res, **kw)
    for _ in range(a.warmup):
        render_scene(sc, base_dir=scenes.BASE_DIR)
    rows = []
    for _ in range(a.runs):
        rows.append(render_scene(sc, base_dir=scenes.BASE_DIR).stats)

    def med(values):
        return 1e3 * statistics.median(values)

    print(f"{a.scene} {a.res[0]}x{a.res[1]} tolerance {a.tol:g}, {a.threads} {a.parallel}, "
          f"median of {a.runs} renders (ms):")
    print(f"  render {med([s['seconds'] for s in rows]):.1f}")
    print("  this process: " + ", ".join(f"{k} {med([s['phase_seconds'][k] for s in rows]):.1f}"
                                         for k in rows[0]["phase_seconds"]))
    if "light_build_seconds" in rows[0] and a.parallel == "threads":
        print(f"  light grids beside them {med([s['light_build_seconds'] for s in rows]):.1f}")
    for k, w in enumerate(rows[0].get("worker_phase_seconds") or []):
        if w:
            print(f"  worker {k}: " + ", ".join(
                f"{name} {med([s['worker_phase_seconds'][k][name] for s in rows]):.1f}" for name in w))
    return 0


if __name__ == "__main__":
    sys.exit(main())
