"""The check against an optimum the window corrections hide: which fit it
keeps, from the two fits' predictions from the data's states (the fits
themselves stood in for, so that only the decision is under test; the whole
check runs on a real log in test_identification.py and test_diagnose.py)."""

import math
from types import SimpleNamespace

import pytest

import identification._unhidden as U
from identification import FitOptions
from identification._thresholds import HIDDEN_NRMSE


def _scores(f):
    nrmse = {"theta": 0.01, "i": 0.02, "x": 0.01, "f": f}
    return {"val_nrmse": nrmse, "val_loss": sum(v**2 for v in nrmse.values()) / 4}


def _check(monkeypatch, first_f, second_f):
    first, second = SimpleNamespace(problem="first", solution=(0,)), SimpleNamespace(problem="second", solution=(0,))
    by_problem = {"first": _scores(first_f), "second": _scores(second_f)}
    monkeypatch.setattr(U, "from_states", lambda problem, z: by_problem[problem])
    calls = []

    def fit(models, datas, free, start, options, spans, label, **kw):
        calls.append((options.hold_until_reweighted, label, kw))
        return second

    monkeypatch.setattr(U, "fit", fit)
    said = []
    kept, done = U.unhidden(first, [], [], (), {}, FitOptions(), None, said.append, "fit", mask="m")
    return kept, done, calls, said, first, second


def test_a_fit_within_the_bound_is_kept_without_a_second(monkeypatch):
    kept, done, calls, said, first, _ = _check(monkeypatch, HIDDEN_NRMSE, 0.01)
    assert kept is first and done is None and not calls and not said


@pytest.mark.parametrize(
    ("first_f", "second_f", "kept_second"),
    [(0.4, 0.02, True), (0.4, 0.5, False), (math.nan, 0.02, True), (math.inf, 0.02, True), (0.4, math.nan, False)],
)
def test_the_fit_that_predicts_better_from_the_states_is_kept(monkeypatch, first_f, second_f, kept_second):
    kept, done, calls, said, first, second = _check(monkeypatch, first_f, second_f)
    # the second path holds the string and guide until reweighted, with the first's fit arguments
    assert calls == [(True, "fit, second path", {"mask": "m"})]
    assert kept is (second if kept_second else first)
    assert done["kept"] == ("second path" if kept_second else "first") and done["channel"] == "f"
    assert "misses the force" in said[0]
    assert done["train_nrmse"]["f"] == (first_f if math.isfinite(first_f) else None)  # JSON's numbers
