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
import functools
import glob
import os
import threading

import numpy as np


@functools.lru_cache(maxsize=None)
def _controls():
    """(get, set) thread-count functions of every OpenBLAS the process has loaded (numpy's, loaded
    with it: looked up once)."""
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
    return tuple(found)


class HeldSetting:
    """A process-wide setting held while any render runs: ``apply()`` when the first starts,
    ``release(state)`` (state = what apply returned) when the last one ends; nested and
    concurrent renders share it.  Calling the object gives the context manager."""

    def __init__(self, apply, release):
        self._apply, self._release = apply, release
        self._lock = threading.Lock()
        self._depth = 0
        self._state = None

    @contextlib.contextmanager
    def __call__(self):
        with self._lock:
            if self._depth == 0:
                try:
                    self._state = self._apply()
                except Exception:       # noqa: BLE001 - what cannot be set is left as it is
                    self._state = None
            self._depth += 1
        try:
            yield
        finally:
            with self._lock:
                self._depth -= 1
                if self._depth == 0 and self._state is not None:
                    try:
                        self._release(self._state)
                    finally:
                        self._state = None


def _blas_to_one():
    saved = [(put, get()) for get, put in _controls()]
    for put, _ in saved:
        put(1)
    return saved


def _blas_restore(saved):
    for put, n in saved:
        put(max(int(n), 1))


#: ``with single_threaded_blas():`` runs the body with numpy's BLAS on one thread (the count
#: before the first of nested or concurrent uses is restored after the last)
single_threaded_blas = HeldSetting(_blas_to_one, _blas_restore)
