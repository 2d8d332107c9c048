"""glibc's malloc told to keep freed memory for reuse while a render runs.

A render allocates and frees many temporaries of a few hundred kB to a few MB (arrays over a
batch's rays and samples).  By default glibc maps the large ones afresh (mmap) or hands freed
memory at the top of the heap back to the system, so each new temporary page-faults again, and
in a process with two render threads the page faults of both contend.  During a render the
allocator keeps blocks below 32 MB in its heaps and trims only above 256 MB of free memory;
after the last render it goes back to returning free memory above 64 MB (what glibc's own
adaptive thresholds tend to: twice the largest block it mapped).  Measured here (target
cumulus 320x180, tolerance 0.05, two threads, median over 5 s of renders, alternating): 0.169 /
0.186 s without, 0.149 / 0.144 s with it; setting only one of the two thresholds was slower than
neither (0.21-0.24 s).  Other C libraries (macOS, Windows, musl) are left as they are.
"""

import ctypes
import ctypes.util
import functools

from .blas import HeldSetting

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
RENDER_MMAP_THRESHOLD = 32 << 20       # glibc's upper limit for it on 64-bit systems
RENDER_TRIM_THRESHOLD = 256 << 20
IDLE_TRIM_THRESHOLD = 64 << 20


@functools.lru_cache(maxsize=None)
def _libc():
    """glibc, or None (no mallopt); looked up once (find_library runs ldconfig in a
    subprocess: ~2 ms a render, more in a large process)."""
    try:
        lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    if not (hasattr(lib, "mallopt") and hasattr(lib, "gnu_get_libc_version")):
        return None
    lib.mallopt.argtypes, lib.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return lib


def _keep():
    lib = _libc()
    if lib is None:
        return None
    lib.mallopt(M_MMAP_THRESHOLD, RENDER_MMAP_THRESHOLD)
    lib.mallopt(M_TRIM_THRESHOLD, RENDER_TRIM_THRESHOLD)
    return lib


def _give_back(lib):
    # the next free() returns what lies above the threshold (trimming everything here with
    # malloc_trim made back-to-back renders page-fault afresh: 1280x720 ~10 % slower)
    lib.mallopt(M_TRIM_THRESHOLD, IDLE_TRIM_THRESHOLD)


#: ``with reuse_freed_memory():`` runs the body with the allocator keeping freed memory (nested
#: and concurrent uses share it)
reuse_freed_memory = HeldSetting(_keep, _give_back)
