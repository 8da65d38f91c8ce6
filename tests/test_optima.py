"""Another start's optimum weighed against the kept one (`identification._optima`):
the windows' likelihoods, Vuong's statistic over them, and the errors widened
where the log does not tell the two apart."""

import dataclasses
import math

import jax
import numpy as np
import pytest

from identification._fit import DEFAULT_OPTIONS, fit, profile_nll, reweight, simulate_windows
from identification._fitlogs import BASELINE_FREE, models_for, start_values
from identification._optima import RIVAL_Z, rival_optimum, vuong_z, widen, window_nll
from identification._tsa import TSAFitModel
from identification._uncertainty import Uncertainty
from tsa_jax import RigConfig
from tsa_jax.synth import SynthConfig, generate

jax.config.update("jax_enable_x64", True)


def test_vuong_z_is_the_one_sample_t_statistic_of_the_differences():
    rng = np.random.default_rng(0)
    kept, other = rng.normal(size=30), rng.normal(0.3, 1.0, size=30)
    d = other - kept
    t = math.sqrt(d.size) * d.mean() / d.std(ddof=1)
    assert vuong_z(kept, other) == pytest.approx(t, rel=1e-12)
    assert vuong_z(other, kept) == pytest.approx(-t, rel=1e-12)
    assert vuong_z(np.ones(30), np.full(30, 3.0)) == math.inf and vuong_z(kept, kept) == 0.0
    assert math.isnan(vuong_z(kept, np.where(np.arange(30) == 4, np.nan, other)))


def _uncertainty(stderr: dict) -> Uncertainty:
    n = len(stderr)
    return Uncertainty(
        stderr=dict(stderr),
        rel_stderr={k: 0.0 for k in stderr},
        identifiable={k: v is not None for k, v in stderr.items()},
        reasons={k: "" for k in stderr},
        null_directions=[],
        noise_scale=1.0,
        autocorrelation_time=1.0,
        correlation=np.eye(n),
        cov_z=np.eye(n),
        names=tuple(stderr),
        step_z=np.zeros(n),
    )


def test_widen_reaches_an_optimum_the_log_does_not_tell_apart():
    values = {"k_s": 4e4, "J": 3.6e-4, "b": 2e-4, "x_zero": 1e-5, "c_v": 1.0}
    se = {"k_s": 400.0, "J": 1e-7, "b": 1e-5, "x_zero": 1e-6, "c_v": None}
    other = {"k_s": 2.8e4, "J": 3.61e-4, "b": 2.1e-4, "x_zero": 3e-5, "c_v": 3.0}
    rival = {"start": "given", "z": 1.5, "values": other}
    unc = _uncertainty(se)
    names = widen(unc, values, rival, relative={"k_s", "J", "b", "c_v"})
    # b is 1 error away, c_v not identifiable: left; the rest get half the gap
    assert names == ["k_s", "J", "x_zero"] and set(unc.widened) == set(names)
    assert unc.stderr["k_s"] == pytest.approx(6e3) and unc.rel_stderr["k_s"] == pytest.approx(0.15)
    assert unc.stderr["J"] == pytest.approx(5e-7)
    assert unc.stderr["x_zero"] == pytest.approx(1e-5) and unc.stderr["b"] == 1e-5 and unc.stderr["c_v"] is None
    assert "given start" in unc.widened["k_s"] and "1.50" in unc.widened["k_s"]
    assert unc.to_json()["widened"] == unc.widened
    # a gap past half the value, fitted in log coordinates: not identifiable;
    # the rest offset (linear) keeps its number however far
    unc = _uncertainty(se)
    widen(unc, values, {**rival, "values": {**other, "k_s": 1e5, "x_zero": 1.0}}, relative={"k_s"})
    assert unc.stderr["k_s"] is None and not unc.identifiable["k_s"] and "0.5" in unc.reasons["k_s"]
    assert unc.stderr["x_zero"] == pytest.approx((1.0 - 1e-5) / 2)
    # told apart (|z| at the threshold or past it, or not finite), or no rival: nothing
    for z in (RIVAL_Z, -3.0, math.nan, math.inf):
        unc = _uncertainty(se)
        assert widen(unc, values, {**rival, "z": z}, relative={"k_s"}) == [] and unc.stderr == se
    assert widen(_uncertainty(se), values, None) == []


@pytest.fixture(scope="module")
def two_descents():
    """The soft-string equation-error start of test_fit_guards' every-start
    test: two descents, to different optima."""
    rig = RigConfig(load_mass_kg=0.4, spring_k_n_per_m=800.0, spring_free_x_m=-0.01)
    log, _ = generate(SynthConfig(rig=rig, duration_s=12.0, seed=3))
    models, datas = models_for([log])
    values = start_values([log])
    free = tuple(n for n in BASELINE_FREE if n != "L_a")
    guess = {"k_s": 4e3, "f_c": 2.0}
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False, max_steps=10)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(TSAFitModel, "initial_guess", lambda self, d, v: dict(guess))
        both = fit(models, datas, free, values, dataclasses.replace(opts, every_start=True))
    return both, np.stack([d.quanta for d in datas])


def test_the_other_descent_is_kept_and_weighed(two_descents):
    both, quanta = two_descents
    (name, problem, y, sigma), *rest = both.others
    assert not rest and name != both.start["chosen"] and {name, both.start["chosen"]} == set(both.start["nll"])
    win = both.windows
    for p, yy, s, label in ((both.problem, both.solution, both.sigma, both.start["chosen"]), (problem, y, sigma, name)):
        per = window_nll(p, yy, win.log, s, quanta)
        assert per.shape == (win.count,)
        # against the raw errors over each log's channels at their
        # maximum-likelihood levels: sum of (e / sigma)^2 / 2 + log sigma
        out, _ = simulate_windows(p, *yy)
        _, best = reweight(p, yy, win.log, s, quanta)
        e = (np.asarray(out) - np.asarray(p.y)) / best[win.log][:, None, :]
        ref = np.where(np.asarray(p.weight) > 0, 0.5 * e**2 + np.log(best[win.log])[:, None, :], 0.0)
        np.testing.assert_allclose(per, ref.sum(axis=(1, 2)), rtol=1e-10)
        # the same levels as the likelihood the start was chosen by
        assert profile_nll(p, yy, win.log, s, quanta) == pytest.approx(both.start["nll"][label], rel=1e-12)
    rival = rival_optimum(both, quanta)
    kept, other = (
        window_nll(p, yy, win.log, s, quanta)
        for p, yy, s in ((both.problem, both.solution, both.sigma), (problem, y, sigma))
    )
    assert rival["start"] == name and rival["z"] == pytest.approx(vuong_z(kept, other), rel=1e-12)
    assert rival["nll_per_sample"] == pytest.approx(
        (other.sum() - kept.sum()) / np.count_nonzero(np.asarray(problem.weight) > 0)
    )
    assert set(rival["values"]) == set(both.free)
    # one descent: no rival
    assert rival_optimum(dataclasses.replace(both, others=[]), quanta) is None
