"""numpy's BLAS kept to one thread while a render runs.

The renderer's matrix products are small (points x 10 quadric coefficients): OpenBLAS's own
threads gain nothing on them, and between calls they spin, taking the core that the render's
other worker thread needs.  Measured on this project's 2-core machines (1280x720 untextured
cumulus, tolerance 0.01, two render threads): 1.86 s with numpy's default BLAS threads, 1.43 s
with one (the same as OPENBLAS_NUM_THREADS=1); forked worker processes instead of threads were no
faster once BLAS stopped spinning (1.58 s), so the render's parallelism stays in threads.

OpenBLAS is told through its exported thread-count functions (numpy 1.x wheels: openblas_*64_,
numpy 2.x: scipy_openblas_*64_), found in the libraries the process has loaded; any other BLAS is
left as it is.  The previous count is restored afterwards.
"""

import contextlib
import ctypes
import glob
import os
import threading

import numpy as np

_lock = threading.Lock()
_depth = 0           # renders running now (threads): the count is restored when the last ends
_saved = []


def _controls():
    """(get, set) thread-count functions of every OpenBLAS the process has loaded."""
    paths = set()
    try:
        with open("/proc/self/maps") as f:
            paths = {ln.split()[-1] for ln in f if "openblas" in ln.lower() and "/" in ln}
    except OSError:
        pass
    if not paths:        # not Linux: numpy's wheels keep their BLAS beside the package
        root = os.path.dirname(os.path.dirname(np.__file__))
        for sub in ("numpy.libs", os.path.join("numpy", ".dylibs")):
            paths.update(glob.glob(os.path.join(root, sub, "*openblas*")))
    found = []
    for p in sorted(paths):
        try:
            lib = ctypes.CDLL(p)
        except OSError:
            continue
        for name in ("scipy_openblas_%s_num_threads64_", "openblas_%s_num_threads64_",
                     "openblas_%s_num_threads"):
            get = getattr(lib, name % "get", None)
            put = getattr(lib, name % "set", None)
            if get is not None and put is not None:
                get.restype, get.argtypes = ctypes.c_int, []
                put.restype, put.argtypes = None, [ctypes.c_int]
                found.append((get, put))
                break
    return found


@contextlib.contextmanager
def single_threaded_blas():
    """Run the body with numpy's BLAS on one thread (nested and concurrent uses share one
    setting; the count before the first is restored after the last)."""
    global _depth, _saved
    with _lock:
        if _depth == 0:
            try:
                controls = _controls()
                _saved = [(put, get()) for get, put in controls]
                for put, _ in _saved:
                    put(1)
            except Exception:       # noqa: BLE001 - an unknown BLAS is left as it is
                _saved = []
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for put, n in _saved:
                    put(max(int(n), 1))
                _saved = []
