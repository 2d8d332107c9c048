"""Render the demo scene at 1280x720 (or --width/--height) and print wall time, rays and samples
per second, and what the subdivision culled.

    .venv/bin/python bench/bench_render.py [--scene examples/cumulus.json] [--runs 3]
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import fclouds
from fclouds import scene as sc


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default=str(Path(__file__).resolve().parent.parent / "examples" / "cumulus.json"))
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args(argv)
    scene = sc.load(a.scene)
    scene["camera"]["width"], scene["camera"]["height"] = a.width, a.height
    base = Path(a.scene).resolve().parent
    times = []
    for _ in range(a.runs):
        t = time.perf_counter()
        res = fclouds.render_scene(scene, base_dir=base)
        times.append(time.perf_counter() - t)
    s = res.stats
    med = statistics.median(times)
    print(f"scene {Path(a.scene).name} {a.width}x{a.height}: median {med:.3f} s over {a.runs} runs "
          f"(min {min(times):.3f} s)")
    print(f"  rays {s['rays']} ({s['rays'] / med / 1e6:.2f} M/s), samples {s['samples']} "
          f"({s['samples'] / med / 1e6:.2f} M/s), interval evaluations {s['interval_evals']}")
    print(f"  cells visited {s['cells_visited']}, culled {s['cells_culled']} "
          f"({100.0 * s['cells_culled'] / max(1, s['cells_visited']):.1f}%), leaves {s['leaves']}, "
          f"perturbation-cell pairs pruned {s['perturbations_pruned']}, "
          f"rays terminated early {s['terminated_rays']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
