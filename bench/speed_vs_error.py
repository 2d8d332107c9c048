"""Issue 5 benchmark: render time against measured error, naive baseline, scaling, memory.

    .venv/bin/python bench/speed_vs_error.py [--quick] [--scenes target,demo,...] [--no-hd]

Writes bench/results/speed_vs_error.md and .svg (``--quick``: *_quick.md/.svg, lower resolution,
fewer settings). References are cached in bench/cache/ (git-ignored) keyed by a hash of the scene.

Error metric: RMSE over all pixels and the 4 channels of the linear premultiplied RGBA image,
divided by the mean of the reference's RGB (what ``render.tolerance`` is meant to bound,
docs/scene-format.md).
"""

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import fclouds  # noqa: E402
import machine_speed  # noqa: E402
import naive  # noqa: E402
import plot_svg  # noqa: E402
import scenes  # noqa: E402

CACHE = HERE / "cache"
# cached references and brute-force crops are keyed by the scene and by the renderer's source,
# so a change to the renderer never reuses images it made before
RENDERER = __import__("hashlib").sha1(b"".join(
    p.read_bytes() for p in sorted((HERE.parent / "addon" / "render").glob("*.py")))).hexdigest()[:12]
RESULTS = HERE / "results"

# the issue's full plan (tolerances down to 1e-4, reference 1e-5) does not fit ~25 min on 2 cores;
# FULL is the reduced version that does (see bench/README.md); --plan issue selects the original
ISSUE = dict(res=(320, 180), tols=[0.1, 0.03, 0.01, 3e-3, 1e-3, 3e-4, 1e-4], ref_tol=1e-5,
             ref_max_step=0.005, naive_steps=[0.4, 0.2, 0.1, 0.05, 0.025], naive_budget=90.0,
             crop=12, bf_step=0.005, hd=(1280, 720), hd_tols=[0.1, 0.03, 0.01, 3e-3, 1e-3],
             hd_ref_tol=1e-4, pix_res=[(160, 90), (320, 180), (640, 360)], blob_ns=[10, 100, 1000],
             densities=[0.25, 1, 4, 16, 50], mem_res=(3840, 2160), runs=3, slow=4.0, sweep_budget=120.0)
FULL = dict(res=(320, 180), tols=[0.5, 0.2, 0.1, 0.05, 0.03, 0.02, 0.01, 3e-3, 1e-3], ref_tol=1e-4,
            ref_max_step=0.005, naive_steps=[0.4, 0.2, 0.1, 0.05], naive_budget=25.0,
            crop=12, bf_step=0.005, hd=(1280, 720), hd_tols=[0.1, 0.05, 0.03, 0.02, 0.01, 3e-3],
            hd_ref_tol=3e-4, sweep_budget=20.0, pix_res=[(160, 90), (320, 180), (640, 360)], blob_ns=[10, 100, 1000],
            densities=[0.25, 1, 4, 16, 50], mem_res=(3840, 2160), runs=3, slow=2.0)
QUICK = dict(res=(160, 90), tols=[0.1, 0.01, 1e-3], ref_tol=1e-4, ref_max_step=0.01,
             naive_steps=[0.4, 0.2, 0.1], naive_budget=15.0, crop=6, bf_step=0.01, hd=(320, 180),
             hd_tols=[0.03, 0.01], hd_ref_tol=1e-4, pix_res=[(80, 45), (160, 90), (320, 180)],
             blob_ns=[10, 100], densities=[1, 50], mem_res=(960, 540), runs=1, slow=2.0, sweep_budget=20.0)


def log(*a):
    print(*a, flush=True)


def err_metric(img, ref):
    img, ref = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    return float(np.sqrt(np.mean((img - ref) ** 2)) / max(ref[..., :3].mean(), 1e-30))


FAST_RUNS = 9          # renders faster than FAST_BUDGET / runs get up to this many runs
# seconds (0.6 until 871f99a: a median of 3 renders of 0.2-0.5 s moved with one slow moment,
# and the sweeps' times did not always fall as the tolerance grew: the fog cloud at tolerance
# 0.05 0.41 / 0.51 s against 0.36 / 0.37 s at 0.03 in two full runs, 0.28 against 0.32 s alone)
FAST_BUDGET = 1.5


def run_count(runs, secs):
    """How many runs a render of secs gets: runs, or up to FAST_RUNS within FAST_BUDGET."""
    return max(runs, min(FAST_RUNS, int(FAST_BUDGET / max(secs, 1e-9))))


def timed_render(scene, runs, slow):
    """(median seconds, result, runs) of `runs` renders; one run when the first is slower than
    slow; more, up to FAST_RUNS, as many as take FAST_BUDGET seconds at the faster of the first
    two (the hundredths of a second the ratios near 10x hang on: a median of 3 moved with one
    slow render)."""
    times, res = [], None
    n = runs
    while len(times) < n:
        t = time.perf_counter()
        res = fclouds.render_scene(scene, base_dir=scenes.BASE_DIR)
        times.append(time.perf_counter() - t)
        if times[0] > slow:
            break
        if len(times) == 2:
            n = run_count(runs, min(times))
    return statistics.median(times), res, len(times)


def _save_pruned(path, stem, save):
    """save(path), then remove the cache's other files for stem (made by other renderer sources
    or scene versions: never read again)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    save(path)
    for old in CACHE.glob(stem + "_*" + path.suffix):
        if old != path and old.stem.count("_") == path.stem.count("_"):
            old.unlink()


def reference(name, builder, res, tol, max_step):
    sc = builder(*res, tolerance=tol, max_step=max_step)
    key = scenes.scene_hash(sc, RENDERER)
    stem = f"ref_{name}_{res[0]}x{res[1]}"
    path = CACHE / f"{stem}_{key}.npy"
    if path.exists():
        return np.load(path), sc, None
    t = time.perf_counter()
    img = fclouds.render_scene(sc, base_dir=scenes.BASE_DIR).rgba
    dt = time.perf_counter() - t
    _save_pruned(path, stem, lambda p: np.save(p, img))
    return img, sc, dt


def pick_crop(ref, size):
    """The size x size window (stride size/2) over the cloud with the most structure."""
    H, W = ref.shape[:2]
    lum = ref[..., :3].mean(axis=2)
    a = ref[..., 3]
    best, bx = -1.0, (0, 0)
    st = max(1, size // 2)
    for y in range(0, H - size + 1, st):
        for x in range(0, W - size + 1, st):
            if a[y:y + size, x:x + size].mean() < 0.3:
                continue
            v = float(lum[y:y + size, x:x + size].std())
            if v > best:
                best, bx = v, (x, y)
    x, y = bx
    return (x, y, x + size, y + size)


def brute_check(name, sc, ref, cfg):
    size = cfg["crop"]
    crop = pick_crop(ref, size)
    # (the cloud of 1000 bulges took twice the step until the runs of 7b2eb4e: its crop's brute
    # force then moved by 0.27 % between h and 2h, too much to check its reference by; 1.3 s at
    # 0.005, 1.1e-4 between h and 2h)
    h = cfg["bf_step"]
    # dense media: at most an optical depth of 0.2 per step
    sig_max = max(o["material"]["density"] for o in sc["objects"] if o["material"]["type"] == "volume")
    h = min(h, 0.2 / sig_max)
    key = scenes.scene_hash(sc, f"bf{crop}{h}cut{RENDERER}")
    path = CACHE / f"bf_{name}_{key}.npz"

    def brute(step):
        nv = naive.Naive(sc, scenes.BASE_DIR)
        nv.cutoff = True
        return nv.render(step, step, crop=crop)

    if path.exists():
        z = np.load(path)
        fine, coarse, secs = z["fine"], z["coarse"], float(z["secs"])
    else:
        t = time.perf_counter()
        fine = brute(h)
        secs = time.perf_counter() - t
        coarse = brute(2 * h)
        _save_pruned(path, f"bf_{name}", lambda p: np.savez(p, fine=fine, coarse=coarse, secs=secs))
    x0, y0, x1, y1 = crop
    rc = ref[y0:y1, x0:x1]
    return dict(crop=crop, step=h, secs=secs, ref_vs_bf=err_metric(rc, fine),
                bf_h_vs_2h=err_metric(coarse, fine), mean_alpha=float(fine[..., 3].mean()))


def interp_time(points, e, hold=False):
    """log-time at log-error e on a curve [(err, time)], linear in log-log; (time, extrapolated)
    (extrapolated: True or False).  hold: where e is looser than every point's error, the time
    of the loosest point (the fastest of a Pareto front: it is within e) and "held" in its place,
    instead of an extrapolation."""
    p = sorted((er, t) for er, t in points if er > 0 and t > 0)
    if hold and p and e >= p[-1][0]:
        return p[-1][1], "held"
    if len(p) < 2:
        return (p[0][1] if p and abs(math.log(p[0][0] / e)) < 1e-9 else float("nan")), True
    le = math.log(e)
    lx = [math.log(q[0]) for q in p]
    ly = [math.log(q[1]) for q in p]
    if le <= lx[0]:
        i, extra = 0, le < lx[0]
    elif le >= lx[-1]:
        i, extra = len(p) - 2, le > lx[-1]
    else:
        i = max(k for k in range(len(p) - 1) if lx[k] <= le)
        extra = False
    if lx[i + 1] == lx[i]:
        return math.exp(min(ly[i], ly[i + 1])), extra
    w = (le - lx[i]) / (lx[i + 1] - lx[i])
    return math.exp(max(min(ly[i] + w * (ly[i + 1] - ly[i]), 700.0), -700.0)), extra


def monotone(points):
    """Pareto front of (error, time): for each error level the fastest setting reaching it."""
    p = sorted(points, key=lambda q: q[1])
    out, best = [], float("inf")
    for er, t in p:
        if er < best:
            out.append((er, t))
            best = er
    return out


def speedups(d):
    """A scene's speedups at 1 % and 0.3 % error (d["speedup"]) and at each point of the
    renderer's Pareto front (d["speedup_points"]).  The renderer's time at an error looser than
    all its renders reached is its fastest render's (held: the speedup a lower bound; a
    log-log extrapolation toward faster renders it never made flattered the target cloud: 17.1x
    against 9.4x at its fastest render within 1 %); the naive march's is extrapolated."""
    rp = monotone([(s["err"], s["secs"]) for s in d["sweep"]])
    npnt = monotone([(s["err"], s["secs"]) for s in d["naive"]])
    sp = {}
    for e in (0.01, 0.003):
        tr, xr = interp_time(rp, e, hold=True)
        tn, xn = interp_time(npnt, e)
        sp[e] = dict(render=tr, naive=tn, speedup=tn / tr if tr > 0 else float("nan"),
                     extrapolated=bool(xn) or xr is True, held=xr == "held")
    # over the renderer's own points
    own = []
    for er, t in rp:
        tn, xn = interp_time(npnt, er)
        own.append((er, t, tn, tn / t, xn))
    d["speedup"] = sp
    d["speedup_points"] = own


def _speedup_text(s):
    """'12.3×', '≥ 9.4×' (held), '17.1×*' (extrapolated)."""
    return f"{'≥ ' if s.get('held') else ''}{s['speedup']:.1f}×{'*' if s['extrapolated'] else ''}"


def mem_child(w, h, mode="processes"):
    """Peak memory of a demo render in a fresh interpreter, render.parallel = mode: the main
    process's and, in processes mode, each worker's (summed: what the render holds at most).

    ru_maxrss is not usable alone: Linux carries the parent's high-water mark over fork + exec, so the
    child first resets its peak (``/proc/self/clear_refs`` = 5) and reads VmHWM at the end (the
    workers are started afresh by the render: their VmHWM is theirs)."""
    code = (
        "import resource, sys, time, json; sys.path.insert(0, %r); import scenes, fclouds;"
        "from fclouds import parallel;"
        "open('/proc/self/clear_refs', 'w').write('5');"
        "hwm = lambda p='self': int([l for l in open('/proc/%%s/status' %% p) if l.startswith('VmHWM')][0].split()[1]);"
        "r0 = hwm(); s = scenes.demo(%d, %d, parallel=%r); t = time.perf_counter();"
        "res = fclouds.render_scene(s, base_dir=scenes.BASE_DIR); dt = time.perf_counter() - t;"
        "wk = [hwm(p.pid) for p in parallel._pool.procs] if parallel._pool is not None else [];"
        "print(json.dumps(dict(before_kb=r0, main_kb=hwm(), workers_kb=wk, peak_kb=hwm() + sum(wk),"
        " ru_maxrss_kb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, mode=res.stats['parallel'],"
        " seconds=dt, tol=s['render']['tolerance'])))" % (str(HERE), w, h, mode))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        return dict(error=out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def _revision():
    """(short commit, whether addon/ or examples/ differ from it), or (None, False)."""
    try:
        rev = subprocess.run(["git", "-C", str(HERE.parent), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(HERE.parent), "status", "--porcelain", "addon", "examples"],
                               capture_output=True, text=True).stdout.strip()
        return rev or None, bool(dirty)
    except OSError:
        return None, False


def _suffix(quick, tag):
    return ("_quick" if quick else "") + (f"_{tag}" if tag else "")


def redo_memory(quick=False, measure=True, tag=""):
    """Re-measure only the peak memory and rewrite the report from the saved results."""
    suffix = _suffix(quick, tag)
    data = json.loads((CACHE / f"results{suffix}.json").read_text())
    for d in data["scenes"].values():
        speedups(d)               # by this version's rule (the saved sweeps are the runs)
    cfg = QUICK if quick else FULL
    mw, mh = cfg["mem_res"]
    if measure:
        data["scaling"]["memory"] = dict(res=f"{mw}x{mh}", **mem_child(mw, mh, "processes"))
        log(data["scaling"]["memory"])
        data["scaling"]["memory_threads"] = dict(res=f"{mw}x{mh}", **mem_child(mw, mh, "threads"))
        log(data["scaling"]["memory_threads"])
    (CACHE / f"results{suffix}.json").write_text(json.dumps(data, indent=1, default=str))
    a = argparse.Namespace(quick=quick, scenes=",".join(scenes.SCENES), no_hd=False, no_scaling=False,
                           tag=tag)
    write_report(data, a, cfg, suffix)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--plan", choices=["full", "issue"], default="full",
                    help="issue: the issue's complete settings (far longer than 25 min on 2 cores)")
    ap.add_argument("--scenes", default=",".join(scenes.SCENES))
    ap.add_argument("--no-hd", action="store_true", help="skip the 1280x720 target sweeps")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--memory-only", action="store_true",
                    help="re-measure the peak memory only and rewrite the report from bench/cache/results.json")
    ap.add_argument("--report-only", action="store_true", help="rewrite the report from bench/cache/results.json")
    ap.add_argument("--tag", default="", help="results in speed_vs_error_TAG.{md,svg} (e.g. a run in "
                    "another environment: --tag bpy5 with .venv-bpy5/bin/python)")
    ap.add_argument("--parallel", choices=["auto", "threads", "processes"], default="processes",
                    help="render.parallel of the renderer's runs (the naive baseline is one thread)")
    a = ap.parse_args(argv)
    scenes.PARALLEL = a.parallel
    if a.report_only:
        return redo_memory(a.quick, measure=False, tag=a.tag) or 0
    if a.memory_only:
        return redo_memory(a.quick, tag=a.tag) or 0
    cfg = QUICK if a.quick else (ISSUE if a.plan == "issue" else FULL)
    names = [n for n in a.scenes.split(",") if n]
    RESULTS.mkdir(parents=True, exist_ok=True)
    CACHE.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    speed_before = machine_speed.run(1)[0]
    W, H = cfg["res"]
    # the worker processes start with the first render that uses them (~0.3-0.5 s): started
    # here, so that no timed render pays for it
    fclouds.render_scene(scenes.target(32, 18, tolerance=0.5), base_dir=scenes.BASE_DIR)
    data = dict(cfg=dict(cfg, parallel=a.parallel), scenes={})
    for name in names:
        b = scenes.SCENES[name]
        log(f"== {name}: reference {W}x{H} tol {cfg['ref_tol']}")
        ref, ref_sc, ref_secs = reference(name, b, (W, H), cfg["ref_tol"], cfg["ref_max_step"])
        log(f"   reference {'cached' if ref_secs is None else f'{ref_secs:.1f} s'}")
        bf = brute_check(name, ref_sc, ref, cfg)
        log(f"   brute force crop {bf['crop']} step {bf['step']}: ref vs bf {bf['ref_vs_bf']:.4f}, "
            f"bf h vs 2h {bf['bf_h_vs_2h']:.4f} ({bf['secs']:.1f} s)")
        sweep = []
        for tol in cfg["tols"]:
            sc = b(W, H, tolerance=tol)
            secs, res, nr = timed_render(sc, cfg["runs"], cfg["slow"])
            e = err_metric(res.rgba, ref)
            sweep.append(dict(tol=tol, secs=secs, runs=nr, err=e, samples=int(res.stats["samples"])))
            log(f"   tol {tol:g}: {secs:.3f} s ({nr} runs) err {e:.5f} {'OK' if e <= tol else 'ABOVE TOL'}")
            if secs > cfg["sweep_budget"]:
                log("   (sweep budget reached: finer tolerances skipped)")
                break
        nsweep = []
        base_sc = b(W, H)
        for hstep in cfg["naive_steps"]:
            t = time.perf_counter()
            nv = naive.Naive(base_sc, scenes.BASE_DIR)
            img = nv.render(hstep)
            secs = time.perf_counter() - t
            nr = 1
            if secs < 1.0 and cfg["runs"] > 1:
                ts = [secs]
                for _ in range(run_count(cfg["runs"], secs) - 1):
                    t = time.perf_counter()
                    naive.Naive(base_sc, scenes.BASE_DIR).render(hstep)
                    ts.append(time.perf_counter() - t)
                secs, nr = statistics.median(ts), len(ts)
            e = err_metric(img, ref)
            nsweep.append(dict(step=hstep, secs=secs, runs=nr, err=e, evals=nv.evaluations))
            log(f"   naive step {hstep}: {secs:.2f} s err {e:.5f} ({nv.evaluations / 1e6:.1f} M density evals)")
            if secs > cfg["naive_budget"]:
                log("   (naive budget reached: finer steps skipped)")
                break
        data["scenes"][name] = dict(ref_secs=ref_secs, bf=bf, sweep=sweep, naive=nsweep)
        (CACHE / ("partial_quick.json" if a.quick else "partial.json")).write_text(json.dumps(data, indent=1))

    # speedups at equal error --------------------------------------------------------------------
    for d in data["scenes"].values():
        speedups(d)

    # 1280x720 targets ---------------------------------------------------------------------------
    hd = {}
    if not a.no_hd:
        hw, hh = cfg["hd"]
        for name in [n for n in ("target", "demo") if n in names]:
            b = scenes.SCENES[name]
            log(f"== {name} {hw}x{hh}: reference tol {cfg['hd_ref_tol']}")
            ref, _, rs = reference(name, b, (hw, hh), cfg["hd_ref_tol"], cfg["ref_max_step"])
            rows = []
            for tol in cfg["hd_tols"]:
                secs, res, nr = timed_render(b(hw, hh, tolerance=tol), cfg["runs"], 8.0)
                e = err_metric(res.rgba, ref)
                rows.append(dict(tol=tol, secs=secs, runs=nr, err=e))
                log(f"   tol {tol:g}: {secs:.3f} s err {e:.5f}")
            hd[name] = dict(ref_secs=rs, rows=rows)
    data["hd"] = hd

    # threads against worker processes ------------------------------------------------------------
    modes = []
    if not a.no_hd:
        for name, (w, h) in (("target", cfg["res"]), ("target", cfg["hd"]), ("demo", cfg["hd"])):
            if name not in names:
                continue
            row = dict(scene=name, res=f"{w}x{h}", tol=0.05)
            for mode in ("threads", "processes"):
                row[mode], res, _ = timed_render(scenes.SCENES[name](w, h, tolerance=0.05, parallel=mode),
                                                 cfg["runs"], 8.0)
                assert res.stats["parallel"] == mode
            modes.append(row)
            log(f"   {name} {w}x{h} tol 0.05: threads {row['threads']:.3f} s, processes {row['processes']:.3f} s")
    data["modes"] = modes

    # scaling ------------------------------------------------------------------------------------
    scal = {}
    if not a.no_scaling:
        tol = 0.01
        log("== scaling (tolerance 0.01)")
        rows = []
        for (w, h) in cfg["pix_res"]:
            sc = scenes.target(w, h, tolerance=tol)
            secs, res, nr = timed_render(sc, cfg["runs"], cfg["slow"])
            covered = int(np.sum(res.rgba[..., 3] > 0.01))
            rows.append(dict(res=f"{w}x{h}", pixels=w * h, covered=covered, secs=secs,
                             rays=int(res.stats["rays"]), samples=int(res.stats["samples"])))
            log(f"   target {w}x{h}: {secs:.3f} s covered {covered}")
        scal["pixels"] = rows
        rows = []
        for n in cfg["blob_ns"]:
            sc = scenes.blobs(n, W, H, tolerance=tol)
            secs, res, nr = timed_render(sc, cfg["runs"], cfg["slow"])
            rows.append(dict(n=n, secs=secs, samples=int(res.stats["samples"]),
                             pruned=int(res.stats.get("perturbations_pruned", 0)),
                             covered=int(np.sum(res.rgba[..., 3] > 0.01))))
            log(f"   blobs {n}: {secs:.3f} s")
        scal["perturbations"] = rows
        rows = []
        for f in cfg["densities"]:
            sc = scenes.dense(f, W, H, tolerance=tol)
            secs, res, nr = timed_render(sc, cfg["runs"], cfg["slow"])
            ref, _, _ = reference(f"dense{f:g}", lambda w, h, f=f, **kw: scenes.dense(f, w, h, **kw),
                                  (W, H), cfg["ref_tol"], cfg["ref_max_step"])
            rows.append(dict(factor=f, sigma0=4.0 * f, secs=secs, samples=int(res.stats["samples"]),
                             terminated=int(res.stats.get("terminated_rays", 0)),
                             err=err_metric(res.rgba, ref),
                             exact=int(res.stats.get("exact_shadow_rays", 0))))
            log(f"   density x{f}: {secs:.3f} s err {rows[-1]['err']:.5f}")
        scal["density"] = rows
        mw, mh = cfg["mem_res"]
        log(f"== memory {mw}x{mh} (subprocess)")
        scal["memory"] = dict(res=f"{mw}x{mh}", **mem_child(mw, mh, "processes"))
        log(f"   {scal['memory']}")
        scal["memory_threads"] = dict(res=f"{mw}x{mh}", **mem_child(mw, mh, "threads"))
        log(f"   {scal['memory_threads']}")
    data["scaling"] = scal
    data["wall"] = time.perf_counter() - t_all
    # the machine's own speed before and after (a slow spell shows here, not only in the figures)
    data["machine_speed"] = [speed_before, machine_speed.run(1)[0]]
    data["rev"] = _revision()            # the renderer that made these figures
    suffix = _suffix(a.quick, a.tag)
    (CACHE / f"results{suffix}.json").write_text(json.dumps(data, indent=1, default=str))
    write_report(data, a, cfg, suffix)
    log(f"done in {data['wall']:.0f} s")
    return 0


# report ----------------------------------------------------------------------------------------
def _targets(data, cfg):
    out = []

    def first_ok(rows, e=0.01):
        ok = [r for r in rows if r["err"] <= e]
        return min(ok, key=lambda r: r["secs"]) if ok else None

    hdres = "x".join(map(str, cfg["hd"]))
    if "target" in data["hd"]:
        r = first_ok(data["hd"]["target"]["rows"])
        out.append((f"untextured cumulus {hdres}, error ≤ 1%: ≤ 1 s",
                    f"{r['secs']:.2f} s (tol {r['tol']:g}, err {100 * r['err']:.2f}%)" if r else "no setting reached 1%",
                    bool(r and r["secs"] <= 1.0)))
    if "target" in data["scenes"]:
        r = first_ok(data["scenes"]["target"]["sweep"])
        res = "x".join(map(str, cfg["res"]))
        out.append((f"untextured cumulus {res}, error ≤ 1%: ≤ 0.15 s",
                    f"{r['secs']:.3f} s (tol {r['tol']:g}, err {100 * r['err']:.2f}%)" if r else "no setting reached 1%",
                    bool(r and r["secs"] <= 0.15)))
    if "demo" in data["hd"]:
        r = first_ok(data["hd"]["demo"]["rows"])
        out.append((f"textured demo {hdres}, error ≤ 1%: ≤ 1.5 s",
                    f"{r['secs']:.2f} s (tol {r['tol']:g}, err {100 * r['err']:.2f}%)" if r else "no setting reached 1%",
                    bool(r and r["secs"] <= 1.5)))
    sps = {n: d["speedup"][0.01] for n, d in data["scenes"].items()}
    if sps:
        txt = ", ".join(f"{n} {_speedup_text(v)}"
                        f"{' (invalid: reference not converged)' if data['scenes'][n]['bf']['ref_vs_bf'] > 0.01 else ''}"
                        for n, v in sps.items())
        out.append(("≥ 10× faster than naive at equal error (1%) on every scene", txt,
                    all(v["speedup"] >= 10 for v in sps.values())))
    sc = data["scaling"]
    if sc.get("perturbations"):
        p = {r["n"]: r["secs"] for r in sc["perturbations"]}
        lo, hi = min(p), max(p)
        out.append((f"{hi} perturbations cost ≤ 3× what {lo} cost",
                    f"{p[hi]:.3f} s / {p[lo]:.3f} s = {p[hi] / p[lo]:.2f}×", p[hi] / p[lo] <= 3.0))
    if sc.get("density"):
        rows = sc["density"]
        thin, dense = rows[0], rows[-1]
        out.append((f"dense (σ0 ×{dense['factor']:g}) no slower than thin (σ0 ×{thin['factor']:g})",
                    f"{dense['secs']:.3f} s vs {thin['secs']:.3f} s (pass = within 5% timing noise)",
                    dense["secs"] <= thin["secs"] * 1.05))
        if all("err" in r for r in rows):
            worst = max(rows, key=lambda r: r["err"])
            out.append(("every density within its tolerance (0.01)",
                        f"worst σ0 ×{worst['factor']:g}: {100 * worst['err']:.2f}%",
                        worst["err"] <= 0.01))
    for key in ("memory", "memory_threads"):
        m = sc.get(key)
        if m and "peak_kb" in m:
            gb = m["peak_kb"] / 2 ** 20
            who = " (caller + workers)" if m.get("workers_kb") else ""
            out.append((f"{m['res']} render under 2 GB peak, {m.get('mode', 'threads')}",
                        f"{gb:.2f} GB peak RSS{who} ({m['seconds']:.1f} s, tol {m['tol']:g})", gb < 2.0))
    return out


def write_report(data, a, cfg, suffix):
    import numpy
    W, H = cfg["res"]
    L = []
    exe = Path(sys.executable)
    try:
        exe = exe.relative_to(HERE.parent)
    except ValueError:
        pass
    cmd = f"{exe} bench/speed_vs_error.py" + (" --quick" if a.quick else "")
    if getattr(a, "plan", "full") != "full":
        cmd += f" --plan {a.plan}"
    if getattr(a, "tag", ""):
        cmd += f" --tag {a.tag}"
    if a.scenes != ",".join(scenes.SCENES):
        cmd += f" --scenes {a.scenes}"
    if a.no_hd:
        cmd += " --no-hd"
    if a.no_scaling:
        cmd += " --no-scaling"
    if getattr(a, "parallel", "processes") != "processes":
        cmd += f" --parallel {a.parallel}"
    L.append("# Speed against error (issue 5)\n")
    L.append(f"Command: `{cmd}` — {data['wall'] / 60:.1f} min wall.  ")
    L.append(f"Machine: nproc = {os.cpu_count()}, {platform.processor() or platform.machine()}, "
             f"Python {platform.python_version()}, numpy {numpy.__version__}.  ")
    if data.get("machine_speed"):
        b, e = data["machine_speed"]
        L.append(f"Machine speed (`bench/machine_speed.py`'s loop, one process; 1.0-1.2 s in a fast "
                 f"hour here, 1.4-1.9 s in a slow one): {b:.2f} s before the run, {e:.2f} s after.  ")
    rev, dirty = data.get("rev") or _revision()
    L.append(f"Renderer: commit {rev}{' + uncommitted changes in addon/ or examples/' if dirty else ''}.\n"
             if rev else "")
    L.append("**Error** = RMSE over all pixels and the four channels of the linear premultiplied RGBA image, "
             "divided by the mean of the reference's RGB (the quantity `render.tolerance` is meant to bound, "
             "docs/scene-format.md). **Time** = wall time of `render_scene` (everything: compile, light grids, "
             f"subdivision, march), median of {cfg['runs']} runs (1 run when the first exceeds {cfg['slow']:g} s, up to {FAST_RUNS} where they take under {FAST_BUDGET:g} s; "
             "every render after a scene's first reuses what that one worked out about its clouds -- noise textures, "
             "the objects' bands, bricks and chord counts --, as any re-render of the same clouds does); "
             f"the renderer's runs with `render.parallel` = {data['cfg'].get('parallel', 'auto')} "
             f"({os.cpu_count()} workers), the naive baseline in one thread.\n")
    L.append(f"**Reference** = our renderer at tolerance {cfg['ref_tol']:g}, max_step {cfg['ref_max_step']}, "
             f"at {W}x{H}, cached in bench/cache/ by scene and renderer-source hash. It is checked on a "
             f"{cfg['crop']}×{cfg['crop']} crop against the brute-force integrator of bench/naive.py (uniform steps h "
             "for camera rays *and* a per-sample shadow march with the same h, h at most an optical depth of 0.2 per "
             "step, no culling but the box; samples behind an optical depth of 25 from the eye skip their shadow "
             "march and shadow marches stop past 25, which changes the result by < 1e-10); `bf h vs 2h` is the "
             "brute force's own convergence (same metric on the crop).\n")
    L.append("## Scenes\n")
    L.append("| scene | what | reference s | crop | brute h | ref vs brute (crop) | brute h vs 2h | crop mean α |")
    L.append("|---|---|---|---|---|---|---|---|")
    what = {"target": "issue 5 untextured cumulus: 2×1.5×1, 12 bulges, edge 0.25, σ0 4, sun + ambient, isotropic",
            "demo": "examples/cumulus.json: textured, sun-lit, dual-lobe HG", "storm": "demo, σ0 ×50 (500)",
            "blobs1000": "1000 small bulges around a small core, volume of `target`, σ0 4, untextured",
            "wispy": "thin shell (interior carved), inverse texture, σ0 1.5, edge 0.05",
            "fog": "demo + second cloud, exp fog + 3 atmosphere layers", "inside": "camera inside the demo cloud (σ0 2), fov 60°"}
    for n, d in data["scenes"].items():
        bf = d["bf"]
        rs = "cached" if d["ref_secs"] is None else f"{d['ref_secs']:.1f}"
        L.append(f"| {n} | {what.get(n, '')} | {rs} | {tuple(bf['crop'])} | {bf['step']} | {100 * bf['ref_vs_bf']:.2f}% | "
                 f"{100 * bf['bf_h_vs_2h']:.2f}% | {bf['mean_alpha']:.2f} |")
    L.append("")
    L.append(f"## Tolerance sweep, {W}x{H}\n")
    L.append("Seconds / measured error; **bold** errors exceed the tolerance asked for.\n")
    tols = cfg["tols"]
    L.append("| scene | " + " | ".join(f"tol {t:g}" for t in tols) + " |")
    L.append("|---|" + "---|" * len(tols))
    for n, d in data["scenes"].items():
        cells = []
        for s in d["sweep"]:
            e = f"{100 * s['err']:.2f}%"
            if s["err"] > s["tol"]:
                e = f"**{e}**"
            cells.append(f"{s['secs']:.3f} s / {e}")
        cells += ["—"] * (len(tols) - len(cells))
        L.append(f"| {n} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("## Naive baseline (bench/naive.py), same resolution\n")
    steps = cfg["naive_steps"]
    L.append("| scene | " + " | ".join(f"h {h:g}" for h in steps) + " |")
    L.append("|---|" + "---|" * len(steps))
    for n, d in data["scenes"].items():
        cells = [f"{s['secs']:.2f} s / {100 * s['err']:.2f}%" for s in d["naive"]]
        cells += ["—"] * (len(steps) - len(cells))
        L.append(f"| {n} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("## Speedup at equal error\n")
    L.append("Each curve reduced to its Pareto front (fastest setting per error level), log-time interpolated "
             "linearly in log-error; `*` = the naive curve extrapolated beyond its measured range; "
             "`≥` = every render of the sweep erred less than that: the fastest of them stands "
             "(a lower bound on the speedup).\n")
    L.append("| scene | renderer s @1% | naive s @1% | speedup @1% | renderer s @0.3% | naive s @0.3% | speedup @0.3% |")
    L.append("|---|---|---|---|---|---|---|")
    for n, d in data["scenes"].items():
        c = []
        for e in (0.01, 0.003):
            s = d["speedup"][e]
            c += [f"{s['render']:.3f}", f"{s['naive']:.2f}", _speedup_text(s)]
        bad = d["bf"]["ref_vs_bf"] > 0.01
        L.append(f"| {n}{' (reference NOT converged)' if bad else ''} | " + " | ".join(c) + " |")
    L.append("")
    bad = [n for n, d in data["scenes"].items() if d["bf"]["ref_vs_bf"] > 0.01]
    if bad:
        L.append(f"**Invalid rows: {', '.join(bad)}** — the reference differs from the brute force by more than 1% on "
                 "the crop (table *Scenes*), so errors measured against it (renderer and naive) are not errors "
                 "against the true image; their speedups are meaningless.\n")
    if data["hd"]:
        hw, hh = cfg["hd"]
        L.append(f"## {hw}x{hh} (reference: tolerance {cfg['hd_ref_tol']:g})\n")
        L.append("| scene | " + " | ".join(f"tol {t:g}" for t in cfg["hd_tols"]) + " |")
        L.append("|---|" + "---|" * len(cfg["hd_tols"]))
        for n, d in data["hd"].items():
            L.append(f"| {n} | " + " | ".join(f"{r['secs']:.3f} s / {100 * r['err']:.2f}%" for r in d["rows"]) + " |")
        L.append("")
    if data.get("modes"):
        L.append("## Threads against worker processes (`render.parallel`)\n")
        L.append(f"The same images (to float round-off); {os.cpu_count()} threads or worker processes, median of "
                 f"{cfg['runs']} runs, workers already started. Inside Blender renders run in threads.\n")
        L.append("| scene | resolution | tolerance | threads s | processes s | threads / processes |")
        L.append("|---|---|---|---|---|---|")
        for r in data["modes"]:
            L.append(f"| {r['scene']} | {r['res']} | {r['tol']:g} | {r['threads']:.3f} | {r['processes']:.3f} | "
                     f"{r['threads'] / r['processes']:.2f}× |")
        L.append("")
    sc = data["scaling"]
    if sc:
        L.append("## Scaling (tolerance 0.01)\n")
        L.append("Covered pixels (untextured target cloud; covered = alpha > 0.01):\n")
        L.append("| resolution | pixels | covered | seconds | rays | samples |")
        L.append("|---|---|---|---|---|---|")
        for r in sc["pixels"]:
            L.append(f"| {r['res']} | {r['pixels']} | {r['covered']} | {r['secs']:.3f} | {r['rays']} | {r['samples']} |")
        L.append(f"\nPerturbation count at equal cloud volume ({W}x{H}, bench/scenes.blobs):\n")
        L.append("| perturbations | seconds | samples | perturbation-cell pairs pruned | covered |")
        L.append("|---|---|---|---|---|")
        for r in sc["perturbations"]:
            L.append(f"| {r['n']} | {r['secs']:.3f} | {r['samples']} | {r['pruned']} | {r['covered']} |")
        L.append(f"\nDensity (target cloud, σ0 = 4 × factor, {W}x{H}):\n")
        L.append("| factor | σ0 | seconds | error | samples | rays terminated early | exact shadow rays |")
        L.append("|---|---|---|---|---|---|---|")
        for r in sc["density"]:
            e = f"{100 * r['err']:.2f}%" if "err" in r else "—"
            L.append(f"| {r['factor']:g} | {r['sigma0']:g} | {r['secs']:.3f} | {e} | {r['samples']} | "
                     f"{r['terminated']} | {r.get('exact', '—')} |")
        for key in ("memory", "memory_threads"):
            m = sc.get(key)
            if m is None:
                continue
            if "peak_kb" not in m:
                L.append(f"\nPeak memory: failed: {m.get('error', '')}\n")
                continue
            mode = m.get("mode", "threads")
            parts = ""
            if m.get("workers_kb"):
                parts = (f": the caller {m['main_kb'] / 2 ** 20:.2f} GB + its {len(m['workers_kb'])} worker "
                         "processes " + " + ".join(f"{k / 2 ** 20:.2f}" for k in m["workers_kb"]) + " GB")
            L.append(f"\nPeak memory, demo scene at {m['res']} in {mode} (its own tolerance {m['tol']:g}), fresh "
                     f"subprocess, VmHWM after resetting the peak: **{m['peak_kb'] / 2 ** 20:.2f} GB**{parts} "
                     f"(after imports {m['before_kb'] / 2 ** 20:.2f} GB), {m['seconds']:.1f} s.\n")
    L.append("## Issue 5 targets\n")
    L.append("| target | measured | pass |")
    L.append("|---|---|---|")
    for t, v, ok in _targets(data, cfg):
        L.append(f"| {t} | {v} | {'PASS' if ok else 'FAIL'} |")
    L.append("")
    L.append(f"Plot: `bench/results/speed_vs_error{suffix}.svg` (time against error, log axes; solid = renderer "
             "tolerance sweep, dashed = naive baseline step sweep).\n")
    (RESULTS / f"speed_vs_error{suffix}.md").write_text("\n".join(L) + "\n")
    series = []
    for i, (n, d) in enumerate(data["scenes"].items()):
        col = plot_svg.PALETTE[i % len(plot_svg.PALETTE)]
        series.append(dict(label=n, color=col, points=[(s["err"], s["secs"]) for s in d["sweep"]]))
        series.append(dict(label=f"{n} naive", color=col, dash=True,
                           points=[(s["err"], s["secs"]) for s in d["naive"]]))
    plot_svg.plot(RESULTS / f"speed_vs_error{suffix}.svg", series,
                  f"Render time against error, {W}x{H} ({os.cpu_count()} cores)",
                  "error: RMSE(RGBA) / mean(reference RGB)", "wall time, s",
                  vlines=[(0.01, "1%")])


if __name__ == "__main__":
    sys.exit(main())
