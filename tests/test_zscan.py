"""The Z-scan's step formulas against direct numerical integration."""

import numpy as np

from fclouds import zscan


def test_decay_factor_is_the_steps_exact_integral():
    """A source decaying as exp(-beta (x - 1/2)) across a step of optical depth tau: its integral
    against the step's transmittance, relative to the midpoint value's, by a 20000-point
    midpoint rule (beta clamped to |beta| <= 4, as documented)."""
    rng = np.random.default_rng(5)
    beta = np.concatenate([rng.uniform(-6, 6, 400), [0.0, 1e-6, -1e-6, 4.0, -4.0]])
    tau = np.concatenate([rng.uniform(0, 8, 400), [0.0, 0.0, 1e-7, 5.0, 0.0]])
    x = (np.arange(20000) + 0.5) / 20000
    b = np.clip(beta, -4, 4)[:, None]
    t = tau[:, None]
    want = np.exp(-b * (x - 0.5) - t * x).mean(axis=1) / np.exp(-t * x).mean(axis=1)
    got = zscan.decay_factor(beta.astype(np.float32), tau.astype(np.float32))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=2e-6)
