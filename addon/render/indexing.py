"""Index helpers shared by the renderer's vectorised loops."""

import numpy as np


def ranges(starts, ends):
    """Concatenation of the index ranges [starts[i], ends[i]) (int arrays, ends >= starts)."""
    starts = np.asarray(starts)
    cnt = np.asarray(ends) - starts
    return np.repeat(starts - (np.cumsum(cnt) - cnt), cnt) + np.arange(int(cnt.sum()))
