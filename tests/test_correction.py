"""The learned correction's description: a ramp is read by its knee."""

import numpy as np
import pytest

from identification._correction import hinge

X = np.linspace(0.002, 0.03, 200)


def _smooth(y, width=7):
    # the correction's Gaussian bumps round a knee off: so does this
    k = np.exp(-0.5 * (np.arange(-3 * width, 3 * width + 1) / width) ** 2)
    pad = np.pad(y, 3 * width, mode="edge")
    return np.convolve(pad, k / k.sum(), mode="valid")


@pytest.mark.parametrize("side", ["above", "below"])
def test_hinge_finds_the_knee_and_slope_of_a_ramp(side):
    knee, slope = 0.011, -180.0
    h = np.maximum(X - knee, 0) if side == "above" else np.maximum(knee - X, 0)
    rng = np.random.default_rng(0)
    profile = _smooth(0.3 + slope * h) + 0.01 * rng.standard_normal(X.size)
    r = hinge(X, profile)
    assert r is not None and r["side"] == side
    assert r["knee"] == pytest.approx(knee, abs=7e-4)
    assert r["slope"] == pytest.approx(slope, rel=0.08)
    assert r["reach"] == pytest.approx(X[-1] - r["knee"] if side == "above" else r["knee"] - X[0])


def test_a_bump_or_a_constant_is_no_ramp():
    bump = 0.8 * np.exp(-0.5 * ((X - 0.015) / 0.002) ** 2)
    assert hinge(X, bump) is None
    assert hinge(X, np.full_like(X, 0.4)) is None
    # a straight line over the whole range (an extra spring) has no knee
    assert hinge(X, 50.0 * X) is None


def test_the_correction_plot_draws_the_ramp_it_was_read_by(tmp_path):
    import matplotlib.image as mpimg

    from identification._plots_diagnose import plot_correction

    profile = _smooth(0.3 - 180.0 * np.maximum(X - 0.011, 0))
    ramp = hinge(X, profile)
    d = {"grid": X, "profile": profile, "variable": "x", "unit": "N", "active_range": [ramp["knee"], X[-1]], **ramp}
    path = plot_correction(tmp_path, {"groups": {"load_static": d}})
    assert path == tmp_path / "correction.png"
    assert mpimg.imread(path).shape[:2] == (int(2.8 * 110), 8 * 110)
