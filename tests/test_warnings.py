"""The report's warnings about the log and the baseline (identification/_warnings.py):
a validation span where the load hardly moves, and a baseline's poor channel; NumPy only."""

import numpy as np
import pytest

from identification._thresholds import POOR_NRMSE, STILL_RATIO
from identification._warnings import poor_fit_warnings, still_channels, still_warnings

RNG = np.random.default_rng(5)
NOISE = {"x": 4e-5 / np.sqrt(12), "f": 0.042}


def _force(amplitude, n=3000):
    t = np.arange(n) / 100.0
    return 9.0 + amplitude * np.sin(2 * np.pi * 0.3 * t) + NOISE["f"] * RNG.standard_normal(n)


def test_a_channel_is_still_below_its_ratio_of_spread_to_noise_only():
    # spread^2 = a^2 / 2 + noise^2: the ratio crosses STILL_RATIO at a = noise sqrt(2 (R^2 - 1))
    a_edge = NOISE["f"] * np.sqrt(2 * (STILL_RATIO**2 - 1))
    still = still_channels({"f": _force(0.8 * a_edge), "x": 1e-3 * np.sin(np.arange(3000) / 50.0)}, NOISE)
    assert list(still) == ["f"]
    spread, noise = still["f"]
    assert spread == pytest.approx(np.std(_force(0.8 * a_edge)), rel=0.05) and noise == NOISE["f"]
    assert still_channels({"f": _force(1.2 * a_edge)}, NOISE) == {}


def test_the_still_warning_states_the_spread_the_ratio_and_the_noise_floor():
    assert still_warnings({}) == []
    (w,) = still_warnings({"f": (0.07, 0.0406), "x": (3.0e-5, 1.155e-5)})
    assert w.startswith("over the validation span the load hardly moves")
    assert "the force's standard deviation there is 0.07 N, 1.7 times its noise (0.041 N)" in w
    assert "noise alone makes its error 58 % of its spread" in w
    assert "the load position's standard deviation there is 0.03 mm, 2.6 times its noise (0.012 mm)" in w


def test_a_poor_channel_is_not_blamed_on_the_baseline_where_the_load_is_still():
    nrmse = {"theta": 0.05, "i": 0.1, "x": POOR_NRMSE + 0.1, "f": POOR_NRMSE + 0.3}
    words = poor_fit_warnings(nrmse, {"f": (0.07, 0.04)})
    assert len(words) == 1 and "the validation load position poorly (RMS error 60 %" in words[0]
    assert len(poor_fit_warnings(nrmse, {})) == 2
