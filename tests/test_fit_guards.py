"""Guards that keep a fit where its integrator and its start are valid: the
string-mode barrier, the bounds on equation-error starts, the warm-up, the
descent from every start."""

import dataclasses

import jax
import numpy as np
import pytest
from blind_cases import RUN31_CASE9, blind_log

import identification._fit as F
import identification._stage as S
from identification._fit import (
    DEFAULT_OPTIONS,
    START_TIE,
    build_problem,
    fit,
    initial_point,
    profile_nll,
    residuals,
    reweight,
)
from identification._fitlogs import BASELINE_FREE, models_for, start_values
from identification._stage import _mask, catalogue_models
from identification._tsa import PENALTY_WEIGHT, STRING_OMEGA_H, TSAFitModel, stiffness_warning
from tsa_jax import RigConfig
from tsa_jax.synth import SynthConfig, generate

jax.config.update("jax_enable_x64", True)

RIG = RigConfig(load_mass_kg=0.4, spring_k_n_per_m=800.0, spring_free_x_m=-0.01)
H = 0.01 / DEFAULT_OPTIONS.substeps


def k_at(ratio, rig=RIG, h=H):
    """k_s [N/m] at which omega_s h = ratio * STRING_OMEGA_H (omega_s^2 = n k_s / m)."""
    return (ratio * STRING_OMEGA_H / h) ** 2 * rig.load_mass_kg / rig.n_strands


@pytest.fixture(scope="module")
def short_log():
    log, _ = generate(SynthConfig(rig=RIG, duration_s=12.0, seed=3))
    return log


@pytest.fixture(scope="module")
def problem(short_log):
    models, datas = models_for([short_log])
    values = start_values([short_log])
    free = tuple(n for n in BASELINE_FREE if n != "L_a")
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False)
    return build_problem(models, datas, free, values, opts)[0], values


@pytest.mark.parametrize("ratio", [0.5, 0.99, 1.05, 1.3])
def test_string_barrier_is_zero_inside_and_quadratic_outside(problem, ratio):
    prob, values = problem
    z, nu = initial_point(prob, {**values, "k_s": k_at(ratio)})
    barrier = float(residuals((z, nu), prob)[-1])
    assert barrier == pytest.approx(PENALTY_WEIGHT * max(ratio - 1.0, 0.0) ** 2, rel=1e-9, abs=1e-9)


def test_string_barrier_has_a_finite_derivative(problem):
    prob, values = problem
    z, nu = initial_point(prob, {**values, "k_s": k_at(1.2)})
    k = prob.free.index("k_s")
    g = jax.grad(lambda zz: residuals((zz, nu), prob)[-1])(z)
    # k_s = scale e^z and the ratio goes with sqrt(k_s): d/dz W (ratio - 1)^2 = W (ratio - 1) ratio
    assert float(g[k]) == pytest.approx(PENALTY_WEIGHT * 0.2 * 1.2, rel=1e-9)
    assert np.count_nonzero(np.asarray(g)) == 1


def test_stiffness_warning_only_at_the_limit():
    assert stiffness_warning({"k_s": k_at(0.9)}, RIG, H) is None
    text = stiffness_warning({"k_s": k_at(1.0)}, RIG, H)
    assert "--substeps" in text and f"{k_at(1.0):.3g}" in text


@pytest.mark.parametrize(
    "guess, n_starts", [({"k_s": 3e12}, 1), ({"k_s": 3e12, "R": 11.0}, 2), ({"k_s": 5e4, "R": 11.0}, 2)]
)
def test_equation_error_start_outside_the_bounds_is_dropped(short_log, monkeypatch, guess, n_starts):
    """A k_s estimate of 3e12 N/m (a flat direction of the equation error, seen
    on a soft rig) is no start; estimates inside the bounds still are."""
    models, datas = models_for([short_log])
    values = start_values([short_log])
    free = tuple(n for n in BASELINE_FREE if n != "L_a")
    monkeypatch.setattr(TSAFitModel, "initial_guess", lambda self, d, v: dict(guess))
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False, max_steps=5, reweight=False)
    seen = []  # every start the fit builds a point from
    real = F.initial_point
    monkeypatch.setattr(F, "initial_point", lambda p, c, *a, **k: (seen.append(dict(c)), real(p, c, *a, **k))[1])
    res = fit(models, datas, free, values, opts)
    assert len(res.start["scores"]) == n_starts
    assert seen and all(c["k_s"] < 1e7 for c in seen)
    if n_starts == 2:  # the estimates inside the bounds, taken as estimated
        k_s = guess["k_s"] if guess["k_s"] < 1e7 else values["k_s"]
        assert any(c["R"] == guess["R"] and c["k_s"] == k_s for c in seen)


def test_warm_up_holds_the_string_and_guide(short_log, monkeypatch):
    """The first WARMUP_STEPS run with k_s, c_s, f_c, c_v at their start: seen
    through the masks the LM is given."""
    seen = []
    real = F._minimise

    def spy(problem, y, options, progress):
        seen.append((np.asarray(problem.mask).copy(), {n: float(problem.fixed[n]) for n in ("k_s", "f_c")}))
        return real(problem, y, dataclasses.replace(options, max_steps=5), progress)

    monkeypatch.setattr(F, "_minimise", spy)
    models, datas = models_for([short_log])
    values = {**start_values([short_log]), "k_s": 3.3e4, "f_c": 0.21}
    free = tuple(n for n in BASELINE_FREE if n != "L_a")
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False, equation_error_start=False)
    fit(models, datas, free, values, opts)
    held = [free.index(n) for n in TSAFitModel.hold_first(None)]
    assert len(seen) == 3  # warm-up, then the two passes
    assert np.all(seen[0][0][held] == 0) and np.all(np.delete(seen[0][0], held) == 1)
    assert seen[0][1] == {"k_s": 3.3e4, "f_c": 0.21}
    assert np.all(seen[1][0] == 1) and np.all(seen[2][0] == 1)
    # warm-started fits (y0 given) skip it
    seen.clear()
    prob = build_problem(models, datas, free, values, opts)[0]
    fit(models, datas, free, values, opts, y0=initial_point(prob, values))
    assert len(seen) == 2 and all(np.all(m == 1) for m, _ in seen)


def test_reweight_scales_each_channel_by_its_residual_rms_above_the_quantisation_floor(problem):
    prob, values = problem
    y = initial_point(prob, values)
    W, L, C = prob.weight.shape
    r = np.asarray(residuals(y, prob))[: W * L * C].reshape(W, L, C)
    scored = np.asarray(prob.weight) > 0
    rms = np.array([np.sqrt(np.mean(r[..., c][scored[..., c]] ** 2)) for c in range(C)])
    sigma = 1.0 / np.array([np.asarray(prob.weight)[..., c][scored[..., c]][0] for c in range(C)])[None]
    quanta = np.zeros((1, C))
    quanta[0, 1] = 1e3 * sigma[0, 1] * rms[1]  # this channel's floor lies above its residuals
    new_prob, new = reweight(prob, y, np.zeros(W, int), sigma, quanta)
    want = sigma[0] * rms
    want[1] = quanta[0, 1] / np.sqrt(12.0)
    np.testing.assert_allclose(new[0], want, rtol=1e-12)
    for c in range(C):
        np.testing.assert_allclose(np.asarray(new_prob.weight)[..., c][scored[..., c]], 1 / want[c], rtol=1e-12)
    assert not np.any(np.asarray(new_prob.weight)[~scored])


def test_reweight_of_a_diverged_descent_gives_an_infinite_noise_level_without_warnings(problem, monkeypatch):
    """Residuals past 1e154 (blind run 35's case 17 printed numpy's overflow
    and empty-mean warnings): that channel's noise level is inf, its weight
    zero, and reweighting again (no sample of it scored) gives NaN; nothing is
    printed."""
    import warnings

    prob, values = problem
    y = initial_point(prob, values)
    W, L, C = prob.weight.shape
    r = np.asarray(residuals(y, prob)).copy()
    r.reshape(-1)[: W * L * C].reshape(W, L, C)[..., 2] = 1e160
    monkeypatch.setattr(F, "residuals", lambda *a: r)
    sigma = np.ones((1, C))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        once, s1 = reweight(prob, y, np.zeros(W, int), sigma, np.zeros((1, C)))
        _, s2 = reweight(once, y, np.zeros(W, int), s1, np.zeros((1, C)))
    assert np.isinf(s1[0, 2]) and np.all(np.isfinite(np.delete(s1[0], 2)))
    assert not np.any(np.asarray(once.weight)[..., 2]) and np.isnan(s2[0, 2])


def test_every_start_keeps_the_likelier_descent(short_log, monkeypatch):
    """`every_start` descends from the given start and from the equation-error
    estimates (here a soft string on a stuck load, as a lag reads); each descent
    is the fit from that start alone, and the other start's optimum is kept only
    where it is likelier by more than START_TIE."""
    models, datas = models_for([short_log])
    values = start_values([short_log])
    free = tuple(n for n in BASELINE_FREE if n != "L_a")
    guess = {"k_s": 4e3, "f_c": 2.0}
    monkeypatch.setattr(TSAFitModel, "initial_guess", lambda self, d, v: dict(guess))
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False, max_steps=10)
    both = fit(models, datas, free, values, dataclasses.replace(opts, every_start=True))
    alone = {
        "given": fit(models, datas, free, values, dataclasses.replace(opts, equation_error_start=False)),
        "equation error": fit(models, datas, free, {**values, **guess}, opts),
    }
    nll = both.start["nll"]
    quanta = np.stack([d.quanta for d in datas])
    for name, res in alone.items():
        assert nll[name] == pytest.approx(profile_nll(res.problem, res.solution, res.windows.log, res.sigma, quanta))
    first, other = sorted(alone, key=lambda n: both.start["scores"][n != "given"])
    kept = other if nll[other] < nll[first] - START_TIE else first
    assert both.start["chosen"] == kept
    np.testing.assert_allclose(np.asarray(both.solution[0]), np.asarray(alone[kept].solution[0]), rtol=1e-9)
    # the tie, through the likelihoods the descents are given
    for lead, want in ((0.5 * START_TIE, first), (2.0 * START_TIE, other)):
        calls = iter((0.0, -lead))
        monkeypatch.setattr(F, "profile_nll", lambda *a, calls=calls: next(calls))
        assert fit(models, datas, free, values, dataclasses.replace(opts, every_start=True)).start["chosen"] == want
    # without it, one descent: no likelihoods to compare
    assert "nll" not in fit(models, datas, free, values, opts).start


def test_a_lag_read_as_a_soft_string_does_not_choose_the_baseline():
    """Blind run 31's case 9 (a 27.5 ms lag on the load's channels): the
    equation-error estimates read the lag as a soft string and, as the start
    that explains the data better, led the baseline into a basin (k_s 4082 N/m,
    true 44226) from which the delay's fit found 19.5 ms. Descended from both,
    the given start's optimum is the likelier, and the delay's fit from it
    finds the lag and the string."""
    log, _ = blind_log(RUN31_CASE9)
    truth = RUN31_CASE9["values"]
    models, datas, values0, free = catalogue_models(log)
    span = [(0, int(round(0.7 * len(log))))]
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False)
    base = fit(models, datas, free, values0, dataclasses.replace(opts, every_start=True), span, mask=_mask(free))
    scores, nll = base.start["scores"], base.start["nll"]
    assert scores[1] < scores[0]  # by its start alone, the equation-error estimate is taken
    assert nll["given"] < nll["equation error"] and base.start["chosen"] == "given"
    delay = fit(models, datas, free, {**base.values, "d": 0.02}, opts, span, mask=_mask(free, ("sensor_delay",)))
    assert delay.values["d"] == pytest.approx(truth["d"], rel=0.03)
    assert delay.values["k_s"] == pytest.approx(truth["k_s"], rel=0.2)
    assert delay.values["K_t"] == pytest.approx(truth["K_t"], rel=0.03)


@pytest.fixture(scope="module")
def log_20s():
    log, doc = generate(SynthConfig(rig=RIG, duration_s=20.0, seed=3))
    return log, doc["params"]


def test_a_log_parameter_stuck_near_zero_is_descended_again_from_its_scale(log_20s, monkeypatch):
    """In z = log p a parameter's Jacobian column scales with p: from c_v =
    2e-4 N s/m (true 1) the fit stays there. Started under COLLAPSED of its
    scale and still there at the optimum, it is descended again from that
    optimum with it at its scale, and that optimum is kept where it is the
    likelier and it came back; where it is not the likelier, the first is."""
    log, truth = log_20s
    models, datas = models_for([log])
    free = tuple(n for n in BASELINE_FREE if n != "L_a")
    start = {**start_values([log]), "c_v": 2e-4}
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False, equation_error_start=False)
    both = fit(models, datas, free, start, opts)
    with monkeypatch.context() as m:
        m.setattr(F, "COLLAPSED", 0.0)
        stuck = fit(models, datas, free, start, opts)
    assert stuck.values["c_v"] < 1e-3 * truth["c_v"] and "revived" not in stuck.start
    revived = both.start["revived"]
    assert revived["params"] == revived["came_back"] == ["c_v"] and revived["kept"]
    assert revived["nll"] < revived["nll_without"]
    quanta = np.stack([d.quanta for d in datas])
    assert revived["nll_without"] == pytest.approx(
        profile_nll(stuck.problem, stuck.solution, stuck.windows.log, stuck.sigma, quanta), rel=1e-9
    )
    assert both.values["c_v"] == pytest.approx(truth["c_v"], rel=0.5) and both.loss < stuck.loss
    # not the likelier: the first descent's optimum stays
    calls = iter((0.0, 1e-9))
    monkeypatch.setattr(F, "profile_nll", lambda *a: next(calls))
    kept = fit(models, datas, free, start, opts)
    assert not kept.start["revived"]["kept"]
    np.testing.assert_allclose(np.asarray(kept.solution[0]), np.asarray(stuck.solution[0]), rtol=1e-9)


def test_a_full_refit_revives_a_log_parameter_it_started_near_zero(log_20s, monkeypatch):
    """The learned correction's refits (`_full_refit`, Levenberg-Marquardt with
    window states free) start from the catalogue model, whose c_v can sit near
    zero. With `revive`, a log parameter started under COLLAPSED of its scale and
    still there is refitted from its scale: kept where the sum of squares is
    the lower and it came back; else, and without `revive`, the first refit.
    The catalogue model here: the 20 s log's fit from c_v 2e-4 without revival."""
    log, truth = log_20s
    models, datas = models_for([log])
    free = tuple(n for n in BASELINE_FREE if n != "L_a")
    start = {**start_values([log]), "c_v": 2e-4}
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False, equation_error_start=False)
    with monkeypatch.context() as m:  # the catalogue model: c_v stuck near zero
        m.setattr(F, "COLLAPSED", 0.0)
        catalogue = fit(models, datas, free, start, opts)
    problem, y0 = catalogue.problem, catalogue.solution
    mask = np.ones(len(free))
    _, stuck, ssq = S._full_refit(problem, mask, y0, opts, "refit", "the model")
    p, back, ssq_back = S._full_refit(problem, mask, y0, opts, "refit", "the model", revive=True)
    j = free.index("c_v")
    assert float(F.values_of(p, stuck[0])["c_v"]) < 1e-3 * truth["c_v"]
    assert float(F.values_of(p, back[0])["c_v"]) == pytest.approx(truth["c_v"], rel=0.5)
    assert float(ssq_back) < float(ssq)
    # not come back: the first refit stays, to the last digit
    monkeypatch.setattr(S, "came_back", lambda *a: [])
    _, kept, ssq_kept = S._full_refit(problem, mask, y0, opts, "refit", "the model", revive=True)
    assert float(ssq_kept) == float(ssq)
    np.testing.assert_array_equal(np.asarray(kept[0]), np.asarray(stuck[0]))
    assert kept[0][j] == stuck[0][j]


@pytest.mark.parametrize("at", [-1.0, 1.0])
def test_a_logit_value_at_its_bound_starts_the_next_fit_just_inside(at):
    """A rest offset a fit left at +-q/2 (z far past 37, where the logistic
    rounds to the bound) is a start like any other: its coordinate is finite
    and maps back to within 1e-11 of the bound."""
    coord = ("logit", 2e-5, -2e-5, 2e-5)
    z = F._to_coord(at * 2e-5, coord)
    assert np.isfinite(z) and abs(z) == pytest.approx(-np.log(F.LOGIT_EDGE), rel=1e-6)
    assert float(F._to_value(z, coord)) == pytest.approx(at * 2e-5, abs=4e-5 * 1e-11)
    assert F._to_coord(0.0, coord) == 0.0  # the middle is z = 0
