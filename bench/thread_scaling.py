"""How numpy work scales across this machine's cores: threads against processes.

    .venv/bin/python bench/thread_scaling.py

1. Single numpy operations (200 k float32 values) run 2n times in one thread and n times in
   each of two threads: the ratio is what two render threads can gain on such an operation.
2. The target cumulus at 320x180 rendered with one render thread, alone and as two processes
   side by side (the hardware's own scaling, no GIL between them).
3. One render split between two worker processes (render.parallel = processes): the whole render
   as one worker would run it alone (renderer.run_shard, one share of one), each worker's half
   alone in this process, the split render's wall time, and the subdivision alone for the whole
   and for a half.  What the halves add up to beyond the whole is the work each worker does for
   the whole image (its light grids, scene set-up, the coarse cells spanning both workers' rows,
   the passes' fixed costs); the wall time beyond the slower half, the two workers slowing each
   other down and the messages.
BLAS is kept on one thread, as during renders."""

import os
import subprocess
import sys
import threading
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def ops_scaling():
    rng = np.random.default_rng(0)
    n = 200000
    a = rng.random(n).astype(np.float32)
    b = rng.random(n).astype(np.float32)
    idx = rng.integers(0, n, n)
    m = a > 0.5
    ops = {"a + b": lambda: a + b, "exp(a)": lambda: np.exp(a), "take": lambda: np.take(a, idx),
           "a[mask]": lambda: a[m], "where": lambda: np.where(m, a, b),
           "cumsum": lambda: np.cumsum(a), "repeat": lambda: np.repeat(idx[:1000] % 7, 30)}
    print("operation      one thread x2n   two threads xn   speedup")
    for name, f in ops.items():
        f()
        k = 200

        def run(times):
            for _ in range(times):
                f()
        t0 = time.perf_counter()
        run(2 * k)
        seq = time.perf_counter() - t0
        ths = [threading.Thread(target=run, args=(k,)) for _ in range(2)]
        t0 = time.perf_counter()
        for t in ths:
            t.start()
        for t in ths:
            t.join()
        par = time.perf_counter() - t0
        print(f"{name:12s} {seq * 1e3:12.1f} ms {par * 1e3:14.1f} ms {seq / par:9.2f}x")


CHILD = r"""
import sys, time
sys.path.insert(0, %r)
import scenes, fclouds
sc = scenes.target(320, 180, tolerance=0.05); sc["render"]["threads"] = 1
fclouds.render_scene(sc, base_dir=scenes.BASE_DIR)
ts = []
end = time.time() + 6
while time.time() < end:
    t0 = time.perf_counter(); fclouds.render_scene(sc, base_dir=scenes.BASE_DIR); ts.append(time.perf_counter() - t0)
ts.sort(); print("%%.3f" %% ts[len(ts) // 2])
"""


def process_scaling():
    code = CHILD % HERE

    def start():
        return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    alone = float(start().communicate()[0])
    p1, p2 = start(), start()
    pair = [float(p.communicate()[0]) for p in (p1, p2)]
    print(f"target 320x180 tol 0.05, one render thread, median: alone {alone:.3f} s; "
          f"two processes side by side {pair[0]:.3f} s and {pair[1]:.3f} s "
          f"(throughput {2 * alone / max(pair):.2f}x of one)")


def _median_seconds(fn, runs):
    fn()                                        # warm: imports, caches, worker processes
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return sorted(ts)[len(ts) // 2]


def split_scaling(names=("target", "wispy"), tol=0.2, runs=9):
    sys.path.insert(0, HERE)
    import fclouds
    import scenes
    from fclouds.allocator import reuse_freed_memory
    from fclouds.renderer import _Renderer
    for name in names:
        sc = scenes.SCENES[name](320, 180, tolerance=tol, parallel="processes", threads=2)
        solo = dict(sc, render=dict(sc["render"], threads=1))

        def share(k, n):
            # as a worker runs it (parallel._serve): the allocator keeping freed memory
            with reuse_freed_memory():
                _Renderer(solo, scenes.BASE_DIR, None, None, 320, 180, None).run_shard(
                    k, n, lambda *a: None)
        # the whole as one share of one (the same steps as a half: grids, then cells, then rays)
        whole = _median_seconds(lambda: share(0, 1), runs)
        halves = [_median_seconds(lambda k=k: share(k, 2), runs) for k in (0, 1)]
        split = _median_seconds(lambda: fclouds.render_scene(sc, base_dir=scenes.BASE_DIR), runs)
        r = _Renderer(solo, scenes.BASE_DIR, None, None, 320, 180, None)
        with reuse_freed_memory():
            sub = [_median_seconds(lambda sh=sh: r._subdivide(share=sh), runs)
                   for sh in (None, (0, 2))]
        print(f"{name} 320x180 tol {tol:g}, median of {runs}: whole as one share {whole:.3f} s; "
              f"halves alone {halves[0]:.3f} + {halves[1]:.3f} s "
              f"({sum(halves) / whole:.2f}x the whole); split in two processes {split:.3f} s "
              f"({split / max(halves):.2f}x the slower half); of which the subdivision: "
              f"whole {sub[0] * 1e3:.1f} ms, a half {sub[1] * 1e3:.1f} ms")


if __name__ == "__main__":
    ops_scaling()
    process_scaling()
    split_scaling()
