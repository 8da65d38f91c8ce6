"""The locate step's noise statistics (identification/_locate.py), on series
with known properties; NumPy only."""

import numpy as np
import pytest

from identification._locate import beyond_quantum, correlation_time, noise_correlation_time, patterns
from identification._thresholds import STRUCTURE_Z


def _ar1(rng, n, rho, sigma):
    e = np.empty(n)
    e[0] = rng.normal(0.0, sigma)
    w = rng.normal(0.0, sigma * np.sqrt(1 - rho**2), n)
    for k in range(1, n):
        e[k] = rho * e[k - 1] + w[k]
    return e


@pytest.mark.parametrize("rho", [0.0, 0.6])
def test_on_noise_the_block_median_is_the_ar1_correlation_time(rho):
    """For AR(1) noise the integrated autocorrelation time is (1 + rho) / (1 - rho)
    samples; over blocks and over the whole series both estimates find it."""
    e = _ar1(np.random.default_rng(5), 8000, rho, 0.04)
    want = (1 + rho) / (1 - rho)
    assert noise_correlation_time(e) == pytest.approx(want, rel=0.2)
    assert noise_correlation_time(e) == pytest.approx(correlation_time(e), rel=0.2)


def _crossed_once(seed=7):
    """A training span that crosses a sticky stretch (10.5-15.5 mm) on three
    excursions to a far range (20-30 mm), 90 of its 4000 samples: friction of
    0.33 N opposing the motion there, force noise 0.041 N (blind run 17's case
    28, whose span crossed its stretch for 100 samples)."""
    rng = np.random.default_rng(seed)
    t = np.arange(4000) * 0.01
    x = 0.0045 + 0.0045 * np.sin(2 * np.pi * t / 6.0)
    for k0 in (500, 1700, 2900):
        ramp = np.linspace(0.0, 1.0, 60)
        far = 0.025 - 0.005 * np.cos(2 * np.pi * np.arange(400) / 300.0)
        seg = np.concatenate([x[k0] + (0.02 - x[k0]) * ramp, far, 0.02 + (x[k0 + 520] - 0.02) * ramp])
        x[k0 : k0 + seg.size] = seg
    v = np.gradient(x, t)
    band = (x > 0.0105) & (x < 0.0155)
    e = 0.33 * np.sign(v) * band + rng.normal(0.0, 0.041, t.size)
    theta = 40.0 * x / 0.01
    states = {"v": v, "omega": np.gradient(theta, t), "theta": theta, "x": x, "u": np.sin(t), "t": t}
    return e, states, band


def test_a_mismatch_in_one_stretch_is_not_taken_for_correlated_noise():
    """Over the whole series the stretch's residual is read as noise correlated
    over ~10 samples, which divides every z by its square root. Over blocks
    the noise is white, as it was made, and the pattern over the stretch has
    the z that the true correlation time (1 sample) gives."""
    e, states, band = _crossed_once()
    assert band.sum() > 60
    assert correlation_time(e) > 8.0
    assert noise_correlation_time(e) == pytest.approx(1.0, abs=0.3)

    def top(tau):
        return patterns({"f": e}, states, {"f": 0.041}, {"f": tau})[0]

    found, true = top(noise_correlation_time(e)), top(1.0)
    assert found.where == true.where and found.z == pytest.approx(true.z, rel=0.15)
    assert abs(found.z) > 2 * STRUCTURE_Z
    assert abs(top(correlation_time(e)).z) < 0.5 * abs(found.z)
    assert found.region["x"][0] < 0.0155 and found.region["x"][1] > 0.0105
    assert np.mean(band[found.mask]) > 0.1  # it holds the stretch, not only the rest


def test_a_short_series_is_one_block():
    e = _ar1(np.random.default_rng(2), 300, 0.5, 1.0)
    assert noise_correlation_time(e) == correlation_time(e)


def test_over_a_dwell_only_the_residual_beyond_half_a_quantum_counts():
    """Readings on a 1-unit grid: a 30-sample dwell (one fixed quantisation
    error), a 5-sample run (short: unchanged), then moving readings."""
    q = 1.0
    reading = np.concatenate([np.zeros(30), np.full(5, 1.0), np.arange(2.0, 12.0)])
    e = np.concatenate([np.full(10, 0.4), np.full(10, -0.7), np.full(10, 1.3), np.full(5, 0.45), np.full(10, 0.3)])
    out = beyond_quantum(e, reading, q)
    want = np.concatenate([np.zeros(10), np.full(10, -0.2), np.full(10, 0.8), np.full(5, 0.45), np.full(10, 0.3)])
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(beyond_quantum(e, reading, 0.0), e)  # quantum unknown: as it was
    np.testing.assert_array_equal(beyond_quantum(e, reading, q, min_len=31), e)  # no run that long
