"""Time to the first Rendered-viewport image: the 1/8 pass of a 480x270 view (60x34) of a
generated cumulus through render_scene, as the viewport scheduler runs it. Target < 0.3 s.

    python bench/viewport_first_image.py [--kind CUMULUS_MEDIOCRIS] [--repeat 5]

Prints the cold time (first call: includes baking the noise texture), the warm median, and the
time from ``restart`` to the first image the scheduler's worker publishes (warm: what an artist
waits for after an edit); the target is checked on that last one.  The renders go through
``addon.render``, the module the scheduler itself renders with, so they share its texture cache.
"""
import argparse
import os
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from addon import generators as g  # noqa: E402
from addon.viewport import ProgressiveScheduler, scaled_scene  # noqa: E402
from addon.render import render_scene, scene as fc_scene  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="CUMULUS_MEDIOCRIS", choices=g.KIND_IDS)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--target", type=float, default=0.3)
    a = ap.parse_args(argv)
    scene = g.preview_scene(g.generate(a.kind, seed=a.seed, size=2.0), 480, 270)
    first = scaled_scene(scene, 8)
    times = []
    for _ in range(max(1, a.repeat)):
        t0 = time.perf_counter()
        r = render_scene(fc_scene.validate(first))
        times.append(time.perf_counter() - t0)
    # end to end through the scheduler's worker thread (restart -> first published image)
    got = {}
    sch = ProgressiveScheduler(on_frame=lambda f: got.setdefault("t", time.perf_counter()))
    t0 = time.perf_counter()
    sch.restart(scene)
    while "t" not in got and time.perf_counter() - t0 < 30:
        time.sleep(0.001)
    sch.stop()
    thread_t = got.get("t", float("nan")) - t0
    warm = statistics.median(times[1:]) if len(times) > 1 else times[0]
    h, w = r.rgba.shape[:2]
    print(f"viewport first image {w}x{h} (1/8 of 480x270, {a.kind}): cold {times[0]:.3f} s, "
          f"warm median {warm:.3f} s, via scheduler thread {thread_t:.3f} s "
          f"(target < {a.target} s: {'OK' if thread_t < a.target else 'MISSED'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
