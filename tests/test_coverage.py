"""The report's warning when the validation span leaves the training span's
range (identification/_warnings.py); NumPy only."""

import numpy as np

from identification._warnings import COVERAGE_SHARE, coverage_warnings


def _stroke(top_train, top_val, n=1000, n_train=700):
    t = np.arange(n)
    x = np.empty(n)
    x[:n_train] = top_train * (1 - np.cos(2 * np.pi * t[:n_train] / 100.0)) / 2
    x[n_train:] = top_val * (1 - np.cos(2 * np.pi * t[n_train:] / 100.0)) / 2
    return x


def test_a_validation_span_inside_the_training_range_gives_no_warning():
    x = _stroke(0.03, 0.02)
    assert coverage_warnings({"x": x, "theta": 4000 * x}, 700) == []


def test_a_validation_span_beyond_the_training_range_is_said_with_its_share_and_reach():
    x = _stroke(0.02, 0.03)
    # the share of validation samples above 20 mm (+2 % of the range), counted directly
    share = np.mean(x[700:] > 0.02 * 1.02)
    assert share > COVERAGE_SHARE
    (w,) = coverage_warnings({"x": x}, 700)
    assert w.startswith(f"for {100 * share:.0f} % of the validation span the load position is above")
    assert "to 30 mm, against 20 mm" in w and "first 70 %" in w


def test_twist_below_the_training_range_and_a_small_excursion():
    theta = np.concatenate([np.linspace(10.0, 100.0, 700), np.linspace(10.0, -50.0, 300)])
    (w,) = coverage_warnings({"theta": theta}, 700)
    assert "twist is below" in w and "to -50 rad, against 10 rad" in w
    # beyond by less than the margin, or for too few samples: nothing
    theta_near = np.concatenate([np.linspace(10.0, 100.0, 700), np.full(300, 10.0 - 0.01 * 90)])
    assert coverage_warnings({"theta": theta_near}, 700) == []
    few = np.concatenate([np.linspace(10.0, 100.0, 700), np.full(285, 50.0), np.full(15, 200.0)])
    assert coverage_warnings({"theta": few}, 700) == []


def test_a_correction_is_said_unconfirmed_only_where_the_validation_span_does_not_reach_it():
    from identification._report import _unconfirmed

    cable = {"variable": "x", "active_range": [0.0112, 0.0196], "peak": 3.2, "unit": "N", "sign": -1.0}
    corr = {"groups": {"load_static": cable}}
    (w,) = _unconfirmed(corr, {"x": (0.00088, 0.0102)})
    assert "extra force pulling the load down" in w and "stays within 0.88 to 10.2 mm" in w
    assert _unconfirmed(corr, {"x": (0.00088, 0.015)}) == []  # it reaches 45 % of the range
    # the validation reaches into a tenth of the range or more: it can judge it
    assert len(_unconfirmed(corr, {"x": (0.00088, 0.0115)})) == 1  # 4 % of it
    assert _unconfirmed(corr, {"x": (0.00088, 0.0125)}) == []  # 15 %
    assert _unconfirmed({"groups": {"load_static": {**cable, "active_range": None}}}, {"x": (0.0, 0.01)}) == []
