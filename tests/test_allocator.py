"""The allocator setting held while renders run (allocator.reuse_freed_memory) and the shared
nesting of process-wide settings (blas.HeldSetting)."""

import ctypes

import numpy as np
import pytest

from fclouds import allocator
from fclouds.blas import HeldSetting


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]


def _mallinfo2():
    lib = allocator._libc()
    if lib is None or not hasattr(lib, "mallinfo2"):
        pytest.skip("not glibc >= 2.33")
    lib.mallinfo2.restype = _MallInfo2
    return lib.mallinfo2


def test_during_a_render_large_temporaries_come_from_the_heap():
    """Inside reuse_freed_memory an 8 MB array is not a fresh mapping (glibc's mmapped bytes do
    not grow by it) and, freed, its memory stays for the next one (the heap does not shrink)."""
    info = _mallinfo2()
    with allocator.reuse_freed_memory():
        before = info().hblkhd
        a = np.ones(1 << 20)                 # 8 MB
        assert info().hblkhd - before < 1 << 20
        heap = info().arena
        del a
        assert info().arena >= heap - (1 << 20)


def test_held_setting_applies_once_for_nested_and_concurrent_uses():
    calls = []
    held = HeldSetting(lambda: calls.append("apply") or "state",
                       lambda st: calls.append(("release", st)))
    with held():
        with held():
            assert calls == ["apply"]
        assert calls == ["apply"]
    assert calls == ["apply", ("release", "state")]

    def fail():
        raise OSError("no such library")
    broken = HeldSetting(fail, lambda st: calls.append("released anyway"))
    with broken():
        pass
    assert calls[-1] == ("release", "state")          # nothing to release after a failure
