"""The render keeps numpy's BLAS on one thread and gives back the count it found."""

import numpy as np
import pytest

from fclouds import blas


def _openblas():
    cfg = np.show_config(mode="dicts") if hasattr(np, "show_config") else {}
    try:
        return "openblas" in str(cfg["Build Dependencies"]["blas"]["name"]).lower()
    except (KeyError, TypeError):
        return False


@pytest.mark.skipif(not _openblas(), reason="numpy is not built on OpenBLAS")
def test_blas_is_single_threaded_inside_and_restored_after():
    np.ones((64, 64)) @ np.ones((64, 64))          # OpenBLAS loaded
    controls = blas._controls()
    assert controls, "numpy's OpenBLAS was not found among the loaded libraries"
    get, put = controls[0]
    put(2)
    with blas.single_threaded_blas():
        assert [g() for g, _ in controls] == [1] * len(controls)
        with blas.single_threaded_blas():           # nested (concurrent renders): still one
            assert get() == 1
        assert get() == 1
    assert get() == 2
