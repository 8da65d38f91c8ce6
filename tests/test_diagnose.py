"""Diagnose: each catalogue effect is named on a small synthetic case, a control
accepts nothing, an off-catalogue mechanism is located and corrected, and the
report keeps the tsa-diagnosis/1 contract."""

import dataclasses
import json
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from blind_cases import PAIR9_CASE6, RUN32_CASE5, blind_log

import identification._correction_stage as C
import identification._diagnose as D
import identification._stage as S
import identification._withdraw as W
import tsa_jax as T
from identification import _data
from identification._candidates import score_problem
from identification._diagnose import diagnose_log, validation_loss
from identification._filters import noise_std
from identification._fit import START_TIE, initial_point
from identification._report import _summary
from identification._stage import _moved
from identification._stderr import effect_stderr
from identification._thresholds import (
    ACCEPT_REL,
    CORRECTION_REL,
    HIDDEN_NRMSE,
    REFIT_LEADERS,
    REFIT_TOP,
    SECOND_REL,
)
from identification._uncertainty import uncertainty_at
from tsa_jax import RigConfig
from tsa_jax._effects import effects_from_public
from tsa_jax.synth import SynthConfig, generate
from tsa_jax.synth._hidden import CableDrag, StickySpot

# One worker runs them all, so the compiled diagnosis is reused (see Makefile: --dist loadgroup).
# Not split: a diagnosis keeps both cores busy (it compiles ahead beside its fits), and
# with these tests in three groups the suite took 1184 s against 755 s (2026-12-22).
pytestmark = pytest.mark.xdist_group("diagnose")
# Three tests are marked slow (`make test-all` only): the fast set's time is this
# group's, and they took 59, 42 and 41 s of its 740 s (2026-12-22, when a clean run
# took 965 s of the 15-minute budget). Cheaper tests keep part of what they pin: the
# fit's own hidden optimum (test_identification.py), forward selection and the
# pair's refits (below).
RIG = RigConfig(spring_k_n_per_m=600.0, spring_free_x_m=-0.01)
DURATION = 30.0
CASES = {
    "asymmetric_friction": {"f_up": 0.5, "f_down": 0.1},
    "strand_friction": {"mu_s": 0.3},
    "motor_coulomb": {"tau_c": 0.008},
    "deadzone": {"u_dz": 0.8},
    "sensor_delay": {"d": 0.03},
    "current_offset": {"i_off": 0.05},
    "radius_growth": {"rho": 0.006},
    "nonlinear_stiffness": {"kappa": 5000.0},
}
# The string's stiffening only shows against a stiff spring (on the 600 N/m rig
# the string stretches a few encoder steps); and there the fit trades kappa
# against k_s, so only its order of magnitude is asserted (a measured limit).
RIGS = {"nonlinear_stiffness": RigConfig(spring_k_n_per_m=4000.0, spring_free_x_m=-0.01)}
SIZE_REL = {"nonlinear_stiffness": 0.95}
_CACHE = {}
_LOGS = {}
_CORRECTION_CALLS = {}
_STDERR_CALLS = {}


def _diagnose(name, **cfg):
    if name not in _CACHE:
        log, truth = generate(SynthConfig(rig=RIGS.get(name, RIG), duration_s=DURATION, **cfg))
        _LOGS[name] = log
        # the learned correction's fits are recorded, so that a test can fit
        # it again from the same catalogue model without a whole diagnosis
        real, calls = D._fit_correction, []

        def spy(*args, **kw):
            calls.append((args, kw))
            return real(*args, **kw)

        # ... and the stage and training problem the standard errors are taken at
        real_se, se_calls = D.stage_stderr, []

        def se_spy(stage, train):
            se_calls.append((stage, train))
            return real_se(stage, train)

        D._fit_correction, D.stage_stderr = spy, se_spy
        try:
            _CACHE[name] = (diagnose_log(log, f"{name}.csv", progress=False), truth)
        finally:
            D._fit_correction, D.stage_stderr = real, real_se
        _CORRECTION_CALLS[name] = calls
        _STDERR_CALLS[name] = se_calls
    return _CACHE[name]


@pytest.mark.parametrize("effect", list(CASES))
def test_each_catalogue_effect_is_named(effect):
    report, truth = _diagnose(effect, seed=11, values=effects_from_public({effect: CASES[effect]}))
    assert report["final"]["effects"][:1] == [effect], report["summary"]
    first = next(f for f in report["findings"] if f["accepted"])
    # the stiffening's gain, the smallest: 1.9 % (three acceptance margins)
    assert first["effect"] == effect and first["improvement"] > 0.015
    for k, v in CASES[effect].items():  # the size found is the size put in
        rel = SIZE_REL.get(effect, 0.1)
        assert first["params"][k] == pytest.approx(v, rel=rel, abs=0.02 * abs(v) + 1e-9), (k, first["params"])
    assert report["final"]["val_loss"] < report["baseline"]["val_loss"]
    if effect != "nonlinear_stiffness":  # there no single region stands out of the noise
        assert report["mismatch"], "the mismatch is located"


def test_a_named_effect_is_told_apart_from_the_other_refitted_leader():
    """At these sizes the one effect named beats the best other leader,
    refitted alone and physical, by more than ACCEPT_REL (`rival.margin`, from
    the two findings' validation losses), and the summary claims no ambiguity."""
    rivals = []
    for effect in CASES:
        report, _ = _diagnose(effect, seed=11, values=effects_from_public({effect: CASES[effect]}))
        named = [f for f in report["findings"] if f["accepted"]]
        if len(named) != 1 or "rival" not in named[0]:
            continue
        r = named[0]["rival"]
        other = next(f for f in report["findings"] if f["effect"] == r["effect"])
        assert other["physical"] and other["refitted"] and not other["accepted"]
        # the best of the others refitted
        others = [f for f in report["findings"] if f["refitted"] and f["physical"] and not f["accepted"]]
        assert other["val_loss"] == min(f["val_loss"] for f in others)
        assert r["margin"] == pytest.approx(1 - named[0]["val_loss"] / other["val_loss"], rel=1e-12)
        assert (r["improvement"], r["val_loss"]) == (other["improvement"], other["val_loss"])
        assert r["told_apart"] and r["margin"] > ACCEPT_REL, (effect, r)
        assert "cannot tell" not in report["summary"]
        rivals.append(effect)
    assert len(rivals) >= 2, rivals


@pytest.mark.slow
def test_a_delay_and_a_stiffening_the_log_cannot_tell_apart_are_said_so():
    """Blind run 32's case 5: a 2.9 ms delay (its true model 0.91 % better
    than the baseline) was named a stiffening at +0.88 %, the delay refitted
    alone +0.84 %. The report keeps the delay as the stiffening's rival, not
    told apart, and the summary says the log cannot tell them apart."""
    log, _ = blind_log(RUN32_CASE5)
    report = diagnose_log(log, "run32_case5.csv", progress=False)
    named = [f for f in report["findings"] if f["accepted"]]
    assert len(named) == 1
    r = named[0]["rival"]
    assert {named[0]["effect"], r["effect"]} == {"sensor_delay", "nonlinear_stiffness"}
    assert not r["told_apart"] and 0 <= r["margin"] < ACCEPT_REL
    assert "cannot tell the two apart" in report["summary"]


@pytest.mark.slow
def test_a_third_screened_candidate_is_refitted_and_can_be_named_first():
    """Pair run 9's case 6: strand friction (mu_s 0.0615) beside a 13 ms delay
    screened third (+15.6 %), behind a stiffening (+19.9 %) and the delay
    (+18.6 %). With two leaders refitted, it never was, and the delay alone was
    named. Refitted, it predicts 53 % better than the baseline and is named
    first, the delay second, both at their sizes; the second is measured
    against the best other pair beside the first, on SECOND_REL, and the first
    keeps its own rival: the best other refitted leader not named (the
    stiffening; the delay, which refitted next best alone, is the second)."""
    log, _ = blind_log(PAIR9_CASE6)
    report = diagnose_log(log, "pair9_case6.csv", progress=False)
    assert report["final"]["effects"] == ["strand_friction", "sensor_delay"], report["summary"]
    assert sum(f["refitted"] for f in report["findings"] if not f["second"]) == REFIT_LEADERS
    final, truth = report["final"]["params"], PAIR9_CASE6["values"]
    assert final["mu_s"] == pytest.approx(truth["mu_s"], rel=0.01)
    assert final["d"] == pytest.approx(truth["d"], rel=0.02)
    second = next(f for f in report["findings"] if f["second"])
    r = second["rival"]
    assert r["effect"] not in report["final"]["effects"] and r["threshold"] == SECOND_REL
    assert r["margin"] == pytest.approx(1 - second["val_loss"] / r["val_loss"], rel=1e-12)
    assert r["told_apart"] == (r["margin"] > SECOND_REL)
    first = next(f for f in report["findings"] if f["accepted"] and not f["second"])
    others = [f for f in report["findings"] if not f["second"] and f["refitted"] and f is not first]
    r = first["rival"]
    assert r["effect"] == "nonlinear_stiffness" and r["threshold"] == ACCEPT_REL
    assert (
        r["effect"]
        == max((f for f in others if f["effect"] != "sensor_delay"), key=lambda f: f["improvement"])["effect"]
    )
    assert r["margin"] == pytest.approx(1 - first["val_loss"] / r["val_loss"], rel=1e-12) and r["told_apart"]


@pytest.mark.slow
def test_a_baseline_optimum_the_window_corrections_hide_is_fitted_again(monkeypatch):
    """A motor-Coulomb case (20 mN m, seed 19: `test_identification.py`'s),
    its baseline descended from the start that explains the data better alone
    (as every baseline was before it descended from both): that baseline holds
    the load in place with guide friction, which the training windows'
    corrections hide; predicted from the data's states the training force is
    far off. Fitted along the second path it is a few per cent, and that
    baseline is kept. (The motor-Coulomb case above showed it until the rest
    offset was fitted.)"""
    real = D.fit
    one = lambda m, d, free, start, options, *a, **kw: real(  # noqa: E731
        m, d, free, start, dataclasses.replace(options, every_start=False), *a, **kw
    )
    values = effects_from_public({"motor_coulomb": {"tau_c": 0.02}})
    with monkeypatch.context() as m:
        m.setattr(D, "fit", one)
        report, truth = _diagnose("motor_coulomb 20 mN m, one start", seed=19, values=values)
    done = report["statistics"]["baseline_second_path"]
    assert done["channel"] == "f" and done["train_nrmse"]["f"] > HIDDEN_NRMSE
    assert done["train_nrmse_second_path"]["f"] < 0.05 and done["kept"] == "second path"
    # held in place the load took several newtons of guide friction (true 0.3 N)
    # and the force was 41 % of its spread off; kept, 0.37 N and 11 % (the
    # validation span's)
    assert report["baseline"]["params"]["f_c"] == pytest.approx(truth["params"]["f_c"], rel=0.3)
    assert report["baseline"]["val_nrmse"]["f"] < 0.15
    assert not any("wrong optimum" in w for w in report["warnings"])


def test_a_small_dead_band_whose_screening_stays_negligible_is_refitted_and_named(monkeypatch):
    """A 0.03 V dead band: the screening (window states held) stops at about a
    tenth of it, under `_moved`'s hundredth of its scale, yet gains beyond
    REFIT_REL; refitted in full it is found (blind run 25 missed a 0.074 V one
    this way, true model 7.9 % better)."""
    refits, real = [], D._refit

    def spy(models, datas, free, start, effects, *args):
        refits.append((effects, dict(start)))
        return real(models, datas, free, start, effects, *args)

    monkeypatch.setattr(D, "_refit", spy)
    log, _ = generate(
        SynthConfig(rig=RIG, duration_s=DURATION, seed=11, values=effects_from_public({"deadzone": {"u_dz": 0.03}}))
    )
    report = diagnose_log(log, "small dead band.csv", progress=False)
    screened = dict(refits)[("deadzone",)]["u_dz"]  # what the screening left
    assert 0 < screened < 0.01 * T.SPECS["u_dz"].scale and not _moved({"u_dz": screened}, "deadzone")
    assert report["final"]["effects"] == ["deadzone"], report["summary"]
    found = next(f for f in report["findings"] if f["accepted"])
    assert found["params"]["u_dz"] == pytest.approx(0.03, rel=0.02) and found["improvement"] > ACCEPT_REL


def test_the_standard_errors_are_taken_where_the_final_fit_is_an_optimum():
    """The leaders' refit weighs the channels by the log's noise estimates, not
    the baseline's: its solution is stationary under those weights (the
    Gauss-Newton step on u_dz under a twentieth of its standard error), not
    under the training problem's, and "channels" gives `uncertainty_at`'s error
    there."""
    report, _ = _diagnose("deadzone", seed=11, values=effects_from_public({"deadzone": CASES["deadzone"]}))
    ((stage, train),) = _STDERR_CALLS["deadzone"]
    assert stage.effects == ("deadzone",) and stage.sigma is not None

    def linearised(weighted):
        """`uncertainty_at` there, and its Gauss-Newton step on u_dz (checked
        against a least-squares step in test_stderr.py)."""
        p = score_problem(eqx.tree_at(lambda q: q.mask, train, jnp.asarray(S._mask(train.free, stage.effects))))
        if weighted:
            p = eqx.tree_at(lambda q: q.weight, p, jnp.where(p.weight > 0, 1.0 / jnp.asarray(stage.sigma[0]), 0.0))
        unc = uncertainty_at(p, stage.y, stage.values, int(np.count_nonzero(np.asarray(p.weight))), method="channels")
        return unc.step_z[unc.names.index("u_dz")], unc

    step, unc = linearised(True)
    se = unc.stderr["u_dz"]
    got = effect_stderr(stage, train, "channels")["deadzone"]["u_dz"]
    k = unc.names.index("u_dz")
    assert abs(step) < 0.05 * np.sqrt(unc.cov_z[k, k])  # in the fitted coordinate
    assert abs(linearised(False)[0]) > 10 * abs(step)
    assert got == pytest.approx(se, rel=2e-3)  # with the step's d^2 < 0.0025 se^2
    found = next(f for f in report["findings"] if f["accepted"])  # the report's: METHOD's
    assert found["params_stderr"]["u_dz"] == pytest.approx(effect_stderr(stage, train)["deadzone"]["u_dz"])


def test_control_accepts_nothing():
    report, _ = _diagnose("control", seed=12)
    assert report["final"]["effects"] == []
    assert not any(f["accepted"] for f in report["findings"])
    assert "correction" not in report["final"]
    assert "No missing physics" in report["summary"] or "No catalogue effect" in report["summary"]
    assert not any("hardly moves" in w for w in report["warnings"])  # the multisine moves the load


def test_a_control_whose_rest_reads_off_the_grid_reports_no_mismatch():
    """The linear encoder's grid 0.45 quanta off the rest: the rest reads 18 um
    off, and p0 with it. Before the rest offset was fitted, this log's summary
    said the load position ran 0.014 mm higher than predicted (z 30, and the
    force z 5.8); with it, and the rest dwell's reading error (one fixed draw
    within half a quantum) not read as a pattern, nothing is reported."""
    report, _ = _diagnose("control_x_phase", seed=12, x_phase=0.45)
    assert report["final"]["effects"] == [] and "correction" not in report["final"]
    assert report["mismatch"] == [], report["mismatch"]
    assert "Where it differs" not in report["summary"]


@pytest.mark.parametrize("name", ["control", "sensor_delay"])
def test_the_baseline_keeps_the_other_starts_optimum_only_past_the_tie(name):
    """Both starts descended (`statistics.baseline_start`): the one that
    explained the data better keeps its optimum unless the other's is likelier
    by more than START_TIE."""
    cfg = {"seed": 12} if name == "control" else {"seed": 11, "values": effects_from_public({name: CASES[name]})}
    start = _diagnose(name, **cfg)[0]["statistics"]["baseline_start"]
    nll, first = start["nll"], start["scored_better"]
    (other,) = set(nll) - {first}
    assert start["kept"] == (other if nll[other] < nll[first] - START_TIE else first)


def test_a_validation_span_where_the_load_hardly_moves_is_said_so():
    """Open-loop 1 V steps on the soft-spring rig: the force's spread over the
    validation span is under twice its noise. The warning says so with the
    log's own figures, and the baseline is not blamed for the force's nrmse."""
    report, _ = _diagnose("still load", excitation="steps", step_v=1.0, seed=4)
    log = _LOGS["still load"]
    n_train = int(round(0.7 * len(log)))
    spread, noise = float(np.std(log.f[n_train:])), float(noise_std(log.f, log.meta.sensors["f_N"]["quantum"]))
    assert spread < 2.0 * noise
    (w,) = [w for w in report["warnings"] if "hardly moves" in w]
    assert f"force's standard deviation there is {spread:.2g} N, {spread / noise:.1f} times its noise" in w
    assert "load position" not in w  # it moves: more than STILL_RATIO times its quantisation
    assert not any("predicts the validation force poorly" in w for w in report["warnings"])
    assert w in report["summary"]


STICKY = dict(hidden=StickySpot(lo=0.006, hi=0.012), hidden_weights=(0.7,), hidden_info={"kind": "sticky", "f": 0.7})


def test_off_catalogue_mismatch_is_located_and_corrected():
    # seed 5: the validation span crosses the stretch as the training span does
    # (moving inside it 17 % and 20 % of the time)
    spot = STICKY["hidden"]
    report, truth = _diagnose("sticky", seed=5, **STICKY)
    m = report["mismatch"][0]
    assert m["channel"] == "f"
    corr = report["correction"]
    assert corr["accepted"] and corr["improvement"] > 0.3
    friction = corr["groups"].get("load_friction")
    assert friction is not None, corr["description"]
    lo, hi = friction["region"]["x"]
    assert lo < 0.012 and hi > 0.006  # where it acts overlaps the sticky stretch
    assert friction["peak"] == pytest.approx(0.7, rel=0.15)
    assert "guide" in " ".join(corr["mechanism"])
    assert report["final"]["val_loss"] < 0.7 * report["baseline"]["val_loss"]
    # the final model is the corrected one, its guide friction that outside the
    # stretch (the profile's constant moved into f_c: `recentred`)
    assert report["final"]["val_loss"] == corr["val_loss"]
    assert report["final"]["params"]["f_c"] == pytest.approx(truth["truth"]["values"]["f_c"], rel=0.05)
    _check_reference(report)
    # the true model with the stretch in it (the benchmark's off-catalogue
    # oracle): at weight zero it is the plain true model (to the integrator's
    # error: an extra term adds a smoothed 0.5 N s/m to the implicit step's
    # factor, 6e-6 of the loss here), and the stretch helps
    log, tv = _LOGS["sticky"], truth["truth"]["values"]
    plain = validation_loss(log, tv)["val_loss"]
    assert validation_loss(log, tv, hidden=(spot, (0.0,)))["val_loss"] == pytest.approx(plain, rel=1e-4)
    assert validation_loss(log, tv, hidden=(spot, (0.7,)))["val_loss"] < 0.97 * plain


def test_a_sticky_stretch_the_validation_span_never_reaches_is_described_but_not_credited():
    """Seed 13: the training span crosses the stretch, the validation span stays
    below it (0.4-5.2 mm). The correction finds the stretch; over the catalogue
    model at the correction's parameters, weights zeroed (its guide friction
    the friction outside the stretch), it gains nothing where it is judged, so
    it is not accepted, and the summary says where it acts and why the
    validation cannot confirm it."""
    report, truth = _diagnose("sticky, not validated", seed=13, **STICKY)
    corr = report["correction"]
    assert not corr["accepted"] and corr["improvement"] <= CORRECTION_REL
    ref = corr["reference"]
    assert ref["adopted"] and ref["source"] == "correction fit, weights zeroed", ref
    assert report["final"]["params"]["f_c"] == pytest.approx(truth["truth"]["values"]["f_c"], rel=0.1)
    assert "extra friction on the load" in report["summary"]
    assert "the validation span does not go there" in report["summary"]
    # and the improvement is the final fit's, over the baseline's catalogue model
    assert report["final"]["val_loss"] == pytest.approx(ref["val_loss"], rel=1e-12)


def test_an_asymmetry_beside_a_sticky_stretch_is_tested_under_the_correction_and_kept():
    """Guide friction 0.5 N up, 0.1 N down, and a 0.7 N sticky stretch: the
    asymmetry is named, the load's friction correction takes the stretch, and
    the asymmetry, which that profile (odd in the velocity) cannot represent,
    is tested for withdrawal and kept, at its size: both frictions, not only
    their difference (the profile's constant is moved into f_c)."""
    values = effects_from_public({"asymmetric_friction": CASES["asymmetric_friction"]})
    report, _ = _diagnose("asymmetry and sticky", seed=5, values=values, **STICKY)
    corr = report["correction"]
    assert corr["accepted"] and list(corr["groups"]) == ["load_friction"], corr["description"]
    assert report["final"]["effects"] == ["asymmetric_friction"], report["summary"]
    found = next(f for f in report["findings"] if f["accepted"])
    assert found.get("gain_over_correction", -1.0) > SECOND_REL, "tested for withdrawal and kept"
    final = report["final"]["params"]
    assert final["f_up"] == pytest.approx(0.5, rel=0.05) and final["f_down"] == pytest.approx(0.1, abs=0.03), final
    assert f"rises against {final['f_up']:.2f} N" in report["summary"]


def _check_reference(report):
    """The correction is judged against the catalogue model refitted the way it
    was: its improvement is over that refit where the refit did better."""
    corr, ref = report["correction"], report["correction"]["reference"]
    if not report["final"]["effects"]:  # the catalogue model under the correction is the baseline
        assert ref["improvement"] == pytest.approx(1 - ref["val_loss"] / report["baseline"]["val_loss"], rel=1e-9)
        before = ref["val_loss"] if ref["adopted"] else report["baseline"]["val_loss"]
        assert corr["improvement"] == pytest.approx(1 - corr["val_loss"] / before, rel=1e-9)
    assert ref["adopted"] == (ref["physical"] and ref["improvement"] > 0)
    # the summary's correction share is over that refit: it says both
    said = f"cuts what is left by {100 * corr['improvement']:.0f} %"
    assert (said in report["summary"]) == (ref["adopted"] and corr["accepted"]), report["summary"]


def _cable():
    return _diagnose(
        "cable",
        seed=14,
        hidden=CableDrag(x_h=0.008),
        hidden_weights=(250.0,),
        hidden_info={"kind": "cable", "k": 250.0},
    )[0]


def test_cable_is_located_and_its_pull_recovered():
    # The chosen correction group is refitted with the windows' initial states
    # free: held where the catalogue model left them, they had absorbed the
    # cable's pull (on this log the held fit alone recovers under half of it).
    report = _cable()
    corr = report["correction"]
    assert corr["accepted"] and corr["improvement"] > 0.3, corr
    static = corr["groups"].get("load_static")
    assert static is not None, corr["description"]
    # read as a ramp: where it sets in (the knee, not the top of the stroke where
    # it is largest), which way and how steeply, against the cable's own
    ramp = static["ramp"]
    assert ramp["side"] == "above" and ramp["knee"] == pytest.approx(0.008, abs=1.5e-3), ramp
    assert ramp["slope"] == pytest.approx(-250.0, rel=0.15), ramp
    assert static["region"]["x"][0] == ramp["knee"]
    assert "pulling the load down" in corr["description"] and "cable" in " ".join(corr["mechanism"])
    _check_reference(report)
    # its size: the pull at the top of the training span's 1-99 % range of x
    log = _LOGS["cable"]
    top = np.quantile(log.x[: int(round(0.7 * len(log)))], 0.99)
    assert static["peak"] == pytest.approx(250.0 * (top - 0.008), rel=0.2)
    # an effect accepted before the correction stays only if it adds to it
    for f in report["findings"]:
        if f["accepted"]:
            assert f["gain_over_correction"] > 0.01, f
        if f.get("withdrawn"):
            assert f["effect"] not in report["final"]["effects"] and "withdrawn" in report["summary"]


def test_a_right_group_ranked_second_on_training_is_refitted(monkeypatch):
    # The held group fits can rank the right group second on the training span
    # (blind run 9's second cable: shaft_static fitted best held, the cable's
    # load_static second). Here the ranking is made wrong on purpose: the held
    # shaft_static fit is reported as the best fit. Only refitting another
    # group too (the second best fit; here, in float64, load_static also
    # predicts best; in float32 it predicted worst) finds the cable's pull.
    # The correction is fitted again on the cable log's catalogue model, as
    # its diagnosis did (which groups are refitted: test_correction.py).
    _cable()
    (args, kw), *_ = _CORRECTION_CALLS["cable"]
    assert kw.get("start") is None and len(kw.get("groups", C.GROUPS)) == len(C.GROUPS)
    real = C.fit_groups

    def ranked_wrong(problem, masks, z0, nu, **kw):
        zs, ssqs = real(problem, masks, z0, nu, **kw)
        ssqs = np.array(ssqs)
        honest = int(np.argmin(ssqs))
        ssqs[C.GROUPS.index("shaft_static")] = ssqs.min() - 1.0
        ranked.append(C.GROUPS[honest])
        return zs, ssqs

    ranked = []
    monkeypatch.setattr(C, "fit_groups", ranked_wrong)
    corr = C._fit_correction(*args, **kw)
    assert ranked and ranked[0] != "shaft_static", ranked  # the ranking was made wrong
    assert corr["gain"] > 0.3, corr["gain"]
    assert list(corr["groups"]) == ["load_static"], corr["groups"]
    static = corr["groups"]["load_static"]  # `describe`'s: the hinge's fields beside the rest
    assert static.get("side") == "above", {k: v for k, v in static.items() if np.ndim(v) == 0}
    assert static["knee"] == pytest.approx(0.008, abs=1.5e-3)
    assert static["slope"] == pytest.approx(-250.0, rel=0.15)


def _check(obj, shape, where="report"):
    """A small structural validator for the tsa-diagnosis/1 contract."""
    if isinstance(shape, dict):
        assert isinstance(obj, dict), where
        for k, sub in shape.items():
            assert k in obj, f"{where}.{k} missing"
            _check(obj[k], sub, f"{where}.{k}")
    elif isinstance(shape, list):
        assert isinstance(obj, list), where
        for j, item in enumerate(obj):
            _check(item, shape[0], f"{where}[{j}]")
    elif shape is float:
        assert isinstance(obj, (int, float)) and math.isfinite(obj), where
    else:
        assert isinstance(obj, shape), (where, type(obj))


NRMSE = {"theta": float, "i": float, "x": float, "f": float}
SCHEMA = {
    "schema": str, "log": str,
    "split": {"train": [float], "validation": [float]},
    "baseline": {"params": dict, "val_nrmse": NRMSE, "val_loss": float},
    "mismatch": [{"channel": str, "where": str, "intervals_s": [[float]], "state_region": dict, "share": float}],
    "findings": [{"effect": str, "params": dict, "val_loss": float, "accepted": bool, "evidence": str}],
    "final": {"effects": [str], "params": dict, "val_nrmse": NRMSE, "val_loss": float},
    "summary": str,
}  # fmt: skip


@pytest.mark.parametrize("case", ["asymmetric_friction", "control"])
def test_report_follows_the_schema(case, tmp_path):
    report, _ = _diagnose(
        case,
        seed=11 if case != "control" else 12,
        values=effects_from_public({case: CASES[case]}) if case in CASES else {},
    )
    back = json.loads(json.dumps(report))  # JSON-serialisable as written
    _check(back, SCHEMA)
    assert back["schema"] == "tsa-diagnosis/1"
    assert back["split"]["train"][1] < back["split"]["validation"][0]
    for m in back["mismatch"]:
        assert m["channel"] in ("theta", "i", "x", "f") and 0 <= m["share"] <= 1
    for f in back["findings"]:
        assert f["effect"] in CASES
    nr = back["baseline"]["val_nrmse"]
    assert back["baseline"]["val_loss"] == pytest.approx(sum(v * v for v in nr.values()) / 4)
    assert back["warnings"] == [], "a sound baseline raises no warning"
    # the final catalogue model's parameters not identifiable, each with its reason
    why = back["final"]["not_identifiable"]
    assert set(why) <= set(back["final"]["params"]) and all(isinstance(w, str) and w for w in why.values())


def test_the_final_models_parameters_the_log_does_not_pin_down_are_said():
    """On the asymmetric-friction log, the effect named, the guide's viscous
    friction (1.29 against a true 1 N s/m; 0.032 before the rest offset was
    fitted) and the string's damping are not identifiable at the final model
    (`stage_stderr` there), and the report and the summary say so; the motor's
    constants are."""
    report, truth = _diagnose(
        "asymmetric_friction",
        seed=11,
        values=effects_from_public({"asymmetric_friction": CASES["asymmetric_friction"]}),
    )
    ((stage, train),) = _STDERR_CALLS["asymmetric_friction"]
    why = report["final"]["not_identifiable"]
    assert why == D.stage_stderr(stage, train)[1] and set(why) == {"c_s", "c_v"}
    final, true = report["final"]["params"], truth["truth"]["values"]
    assert final["R"] == pytest.approx(true["R"], rel=1e-3)
    assert "Not identifiable from this log, so not to be relied on: strand internal damping c_s" in report["summary"]


def test_validation_loss_reproduces_the_report_and_the_truth_reaches_the_final_fit():
    report, truth = _diagnose(
        "asymmetric_friction",
        seed=11,
        values=effects_from_public({"asymmetric_friction": CASES["asymmetric_friction"]}),
    )
    log = _LOGS["asymmetric_friction"]
    base = report["baseline"]["val_loss"]
    again = validation_loss(log, {**report["baseline"]["params"], "x_zero": report["baseline"]["rest_offset_m"]})
    assert again["val_loss"] == pytest.approx(base, rel=1e-9)
    assert again["val_nrmse"] == pytest.approx(report["baseline"]["val_nrmse"], rel=1e-9)
    # the true model predicts the validation span about as well as the final fit,
    # and without its effect (the rest still true) much worse
    oracle = validation_loss(log, truth["truth"]["values"], ("asymmetric_friction",))["val_loss"]
    assert oracle == pytest.approx(report["final"]["val_loss"], rel=0.2)
    assert validation_loss(log, truth["truth"]["values"])["val_loss"] > 2 * oracle
    with pytest.raises(ValueError, match="unknown effects"):
        validation_loss(log, truth["truth"]["values"], ("cable_drag",))


def test_friction_that_pushes_the_load_is_not_accepted():
    # f_up = f_c + f_asym, f_down = f_c - f_asym: both must stay >= 0
    assert _moved({"f_c": 0.3, "f_asym": 0.2}, "asymmetric_friction")
    assert not _moved({"f_c": 0.3, "f_asym": 0.5}, "asymmetric_friction")  # f_down = -0.2 N
    assert not _moved({"f_c": 0.3, "f_asym": -0.4}, "asymmetric_friction")  # f_up = -0.1 N
    assert not _moved({"f_c": 0.3, "f_asym": 1e-6}, "asymmetric_friction")  # too small to count


def _catalogue_start(seed):
    """A fresh log and what the diagnosis starts from (`catalogue_models`), with
    quiet options, its length, the training span's and the noise levels."""
    from identification._fit import DEFAULT_OPTIONS

    log, _ = generate(SynthConfig(rig=RIG, duration_s=DURATION, seed=seed))
    models, datas, values0, free = S.catalogue_models(log)
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False)
    n = len(log)
    return log, models, datas, values0, free, opts, n, int(round(0.7 * n)), np.stack([d.sigma for d in datas])


def test_dropping_an_effect_under_the_correction_refits_the_correction_without_it(monkeypatch):
    """The withdrawal trial (`_without`) refits the correction's own problem
    with the effect's parameters held at the catalogue model's values without
    it: here the refit is stopped at its start, so what it is handed and what
    it returns can be checked against the problems `correction_problems`
    builds afresh for the model without the effect."""

    import equinox as eqx
    import jax.numpy as jnp

    log, models, datas, values0, free, opts, n, n_train, sigma = _catalogue_start(21)
    catalogue = S._problems(models, datas, free, values0, opts, n_train, n, S._mask(free), sigma)[0]
    effect = ("asymmetric_friction",)
    with_e = C.correction_problems(log, free, {**values0, "f_asym": 0.3}, effect, opts, n_train, n, sigma)
    without = C.correction_problems(log, free, values0, (), opts, n_train, n, sigma)
    mask = C.group_masks(with_e, len(free), ("load_static",))[0]
    k_asym = with_e.train.free.index("f_asym")
    assert mask[k_asym] == 1.0
    weights = [k for k, name in enumerate(with_e.train.free) if name.startswith("load_static")]
    z = with_e.z0.at[jnp.asarray(weights)].set(jnp.linspace(-2.0, 3.0, len(weights)))
    # the correction's problem was reweighted: its weights are not the catalogue model's
    train = eqx.tree_at(lambda q: q.weight, with_e.train, 1.7 * with_e.train.weight)
    nu = jnp.full((with_e.train.u.shape[0], len(with_e.train.nuis_idx)), 0.01)
    corr = {
        "train": train,
        "val_problem": with_e.val,
        "mask": mask,
        "z": z,
        "nu": nu,
        "groups": {"load_static": {}},
        "x_range": with_e.x_range,
        "theta_range": with_e.theta_range,
        "starts": (with_e.starts_t, with_e.starts_v),
        "z0": with_e.z0,
    }
    F = len(free)
    rest = S.Stage((), (without.z0[:F], None), dict(values0), {"val_loss": 2.0})
    handed = []

    def stopped(problem, mask, y0, opts, label, what):
        handed.append((problem, np.asarray(mask), y0))
        return eqx.tree_at(lambda q: q.mask, problem, jnp.asarray(mask)), y0, 0.0

    monkeypatch.setattr(W, "_full_refit", stopped)
    out = W._without(corr, "asymmetric_friction", rest, catalogue, opts)
    ((problem, m, (z_start, nu_start)),) = handed
    np.testing.assert_array_equal(m, np.where(np.arange(mask.size) == k_asym, 0.0, mask))
    np.testing.assert_array_equal(np.asarray(problem.weight), np.asarray(train.weight))  # its own weighting
    np.testing.assert_array_equal(np.asarray(nu_start), np.asarray(nu))
    assert float(problem.fixed["f_asym"]) == values0["f_asym"] == out["values"]["f_asym"]
    # away from the effect's coordinate it starts where the correction ended
    np.testing.assert_array_equal(np.delete(np.asarray(z_start), k_asym), np.delete(np.asarray(z), k_asym))
    want = S._validation(without.val, z_start, m)["val_loss"]
    assert out["val"]["val_loss"] == pytest.approx(want, rel=1e-12)
    assert out["gain"] == pytest.approx(1.0 - want / 2.0, rel=1e-12)
    assert out["effects"] == () and list(out["groups"]) == ["load_static"]
    np.testing.assert_allclose(np.asarray(out["z0"]), np.asarray(without.z0), rtol=1e-12, atol=1e-12)

    # a log-scaled parameter that the catalogue fit drove to 0.0 (its coordinate
    # below exp's range) keeps its coordinate: there is none to map 0.0 back to
    k_cv = free.index("c_v")
    rest = S.Stage((), (without.z0[:F].at[k_cv].set(-800.0), None), {**values0, "c_v": 0.0}, {"val_loss": 2.0})
    handed.clear()
    out = W._without(corr, "asymmetric_friction", rest, catalogue, opts)
    assert float(out["z0"][k_cv]) == -800.0 and np.isfinite(out["val"]["val_loss"])


def test_a_located_range_reads_from_to_and_a_rest_position_as_zero():
    """The pattern's words: a range that starts below zero by encoder noise reads
    '0 to 4.67 mm', not '-0.00323-4.67 mm'; a real negative end keeps its sign."""
    from identification._locate import _regions

    n = 300
    x = np.linspace(-3.23e-6, 0.014, n)
    states = {
        "v": np.where(np.arange(n) % 2, 0.01, -0.01),
        "omega": np.zeros(n),
        "theta": np.linspace(-30.0, 90.0, n),
        "x": x,
        "u": np.linspace(-6.0, 6.0, n),
        "t": np.arange(n) * 0.01,
    }
    words = [w for _, w, _, _ in _regions(states)]
    third = 1e3 * float(np.quantile(x, 1 / 3))
    assert f"load position 0 to {third:.3g} mm (low third)" in words
    assert f"the load rises at load position 0 to {third:.3g} mm (low third)" in words
    assert "twist -30 to 10 rad (low third)" in words and "voltage -6 to -2 V (low third)" in words


def test_a_better_optimum_found_by_the_correction_fit_is_not_credited_to_the_correction(monkeypatch):
    """The correction is judged against the better of the catalogue refit and
    its own fit with the weights zeroed: a correction whose term is zero gains
    nothing over the latter, which becomes the catalogue model (the findings'
    parameters follow), as on blind run 15's dead band."""

    import jax.numpy as jnp

    from tsa_jax._effects import effect_to_public

    log, models, datas, values0, free, opts, n, n_train, sigma = _catalogue_start(22)
    effect = ("asymmetric_friction",)
    values = {**values0, "f_asym": 0.05}
    cp = C.correction_problems(log, free, values, effect, opts, n_train, n, sigma)
    mask_c = C.group_masks(cp, len(free), ("load_friction",))[0]
    train, _, val, _ = S._problems(models, datas, free, values, opts, n_train, n, S._mask(free, effect), sigma)
    nu = jnp.zeros((train.u.shape[0], len(train.nuis_idx)))
    own = S._validation(val, initial_point(train, values)[0], S._mask(free, effect))
    corr = {
        "train": cp.train,
        "val_problem": cp.val,
        "mask": mask_c,
        "z": cp.z0,  # every weight zero
        "nu": nu,
        "z0": cp.z0,
        "val": S._validation(cp.val, cp.z0, mask_c),
        "group_gains": {"load_friction": 0.9},
    }

    def worse(k):
        return {**own, "val_loss": k * own["val_loss"]}

    final = S.Stage(effect, (None, nu), values, worse(10.0))
    monkeypatch.setattr(W, "_refit_without_weights", lambda *a: S.Stage(effect, (None, nu), values, worse(5.0)))
    findings = [{"effect": "asymmetric_friction", "accepted": True, "params": {"f_up": 9.0, "f_down": 9.0}}]
    got = W._against_refit(corr, final, effect, train, val, findings, opts, lambda *a: None)
    ref = corr["reference"]
    assert ref["source"] == "correction fit, weights zeroed" and ref["adopted"] and ref["physical"]
    assert ref["val_loss"] == pytest.approx(own["val_loss"], rel=1e-12)
    assert ref["improvement"] == pytest.approx(0.9, rel=1e-12)
    assert abs(corr["gain"]) < 1e-3, corr["gain"]  # nothing left for the correction
    assert got.val["val_loss"] == pytest.approx(own["val_loss"], rel=1e-12) and got.effects == effect
    assert findings[0]["params"] == pytest.approx(effect_to_public("asymmetric_friction", got.values))
    assert findings[0]["params_first_fit"] == {"f_up": 9.0, "f_down": 9.0}


def test_a_narrow_sticky_stretch_stands_out_in_a_sixth_of_the_stroke_by_direction():
    """Friction on a 4 mm stretch of a 35 mm stroke, opposing the motion (so of
    opposite signs rising and falling), fills 69 % of the sixth of the stroke
    that holds it and 34 % of the third: the strongest pattern is that sixth
    by direction, its z about 1.4 times the best third's."""
    from identification._locate import patterns

    rng = np.random.default_rng(3)
    t = np.arange(6000) * 0.01
    x = 0.035 * (1.0 - np.abs(2.0 * ((t / 12.0) % 1.0) - 1.0))  # 0-35 mm and back, 12 s
    v = np.gradient(x, t)
    band = (x > 0.012) & (x < 0.016)
    e = 0.1 * np.sign(v) * band + rng.normal(0.0, 0.05, t.size)
    theta = 60.0 + 50.0 * np.sin(t / 7.0)
    states = {"v": v, "omega": np.gradient(theta, t), "theta": theta, "x": x, "u": 2.0 * np.sin(t), "t": t}
    found = patterns({"f": e}, states, {"f": 0.05})
    top = found[0]
    rises = top.where == "the load rises at load position 11.7 to 17.5 mm"
    assert rises or top.where == "the load falls at load position 11.7 to 17.5 mm"
    assert top.region["x"][0] < 0.012 < 0.016 < top.region["x"][1]
    assert np.sign(top.mean) == (1 if rises else -1)  # the friction opposes the motion
    thirds = max(abs(p.z) for p in found if "third" in p.where)
    assert abs(top.z) > 1.25 * thirds


def test_a_replaced_first_effect_is_said_and_the_pair_figure_stated_once():
    """The summary of a pair whose first effect replaced another: the
    replacement is said, the pair's cut is stated once (alone the replacing
    effect predicted worse than the baseline), the sizes are the final
    model's; with the second withdrawn, the first's own figure comes back."""
    nrmse = lambda x: {"theta": 0.1, "i": 0.1, "x": x, "f": 0.1}  # noqa: E731
    report = {
        "baseline": {"val_loss": 1.0e-3, "val_nrmse": nrmse(0.05)},
        "final": {"val_loss": 0.8e-3, "val_nrmse": nrmse(0.01), "params": {"rho": 1.41e-3, "tau_c": 1.78e-3}},
        "warnings": [],
    }

    def finding(effect, params, loss, x, **kw):
        return {"effect": effect, "params": params, "val_loss": loss, "val_nrmse": nrmse(x), "second": False, **kw}

    findings = [
        finding("nonlinear_stiffness", {"kappa": 4.1e3}, 0.9e-3, 0.03, improvement=0.1, accepted=False,
                replaced_by={"effect": "radius_growth", "beside": "motor_coulomb", "improvement": 0.021}),
        finding("radius_growth", {"rho": 1.49e-3}, 1.9e-3, 0.04, improvement=-0.9, accepted=True,
                in_place_of="nonlinear_stiffness", together=True),
        finding("motor_coulomb", {"tau_c": 1.78e-3}, 0.8e-3, 0.01, improvement=0.58, accepted=True, second=True),
    ]  # fmt: skip
    words = _summary(report, [], ("radius_growth", "motor_coulomb"), findings, None, None)
    assert "String stiffening was accepted first, then replaced: beside motor Coulomb friction, radius growth " in words
    assert "modelling it together with motor Coulomb friction cuts the validation error by 80 % on the load " in words
    assert "position (20 % overall)" in words and words.count("cuts the validation error") == 1
    assert "0.14 % per revolution" in words and "0.15 %" not in words  # the final model's rho
    findings[2].update(accepted=False, withdrawn="dropping it changes the validation loss by +0.1 %")
    words = _summary(report, [], ("radius_growth",), findings, None, None)
    assert "modelling it cuts the validation error by 20 % on the load position (-90 % overall)" in words


def test_the_candidates_plot_labels_what_forward_selection_did():
    from identification._plots_diagnose import _candidate_label

    replaced = {"effect": "nonlinear_stiffness", "accepted": False, "replaced_by": {"effect": "radius_growth"}}
    swapped = {"effect": "radius_growth", "accepted": True, "together": True, "in_place_of": "nonlinear_stiffness"}
    joint = {"effect": "motor_coulomb", "accepted": True, "together": True}
    assert _candidate_label(replaced, "motor_coulomb") == "nonlinear_stiffness\n(replaced by radius_growth)"
    assert _candidate_label(swapped, "motor_coulomb") == (
        "radius_growth\n(named beside motor_coulomb, in place of nonlinear_stiffness)"
    )
    assert _candidate_label(joint, "asymmetric_friction") == "motor_coulomb\n(named beside asymmetric_friction)"
    assert _candidate_label({"effect": "deadzone", "accepted": True}, None) == "deadzone"
    close = {"sensor_delay": "nonlinear_stiffness"}  # a rival not told apart from the one named
    delay = {"effect": "sensor_delay", "accepted": False}
    assert _candidate_label(delay, None, close) == "sensor_delay\n(not told apart from nonlinear_stiffness)"
    assert _candidate_label({"effect": "deadzone", "accepted": True}, None, close) == "deadzone"


@pytest.mark.parametrize("gains", [(0.88, 0.84, -0.01), (84.0, 0.3, -0.5), (1.2, 0.6, -45.0)])
def test_the_candidates_plot_keeps_every_score_inside_the_axes(gains):
    """Small gains (blind run 32's 0.88 % stiffening), a large one (the
    demo's 84 %), and a candidate drawn at the -20 % floor with its value
    written: each bar's text ends inside the axes."""
    import matplotlib.pyplot as plt

    from identification._plots_diagnose import candidates_figure

    effects = ["nonlinear_stiffness", "sensor_delay", "motor_coulomb"]
    findings = [
        {"effect": e, "improvement": g / 100, "score": 2.7, "accepted": k == 0}
        for k, (e, g) in enumerate(zip(effects, gains, strict=True))
    ]
    fig = candidates_figure(findings, ACCEPT_REL)
    fig.canvas.draw()
    ax = fig.axes[0]
    box = ax.get_window_extent()
    texts = list(ax.texts)
    assert len(texts) == 3 and ("alone -45 %" in texts[2].get_text()) == (gains[2] < -20)
    for t in texts:
        b = t.get_window_extent()
        assert box.x0 <= b.x0 and b.x1 <= box.x1, (t.get_text(), b, box)
    # the longest bar takes at least half the axis: no wide empty margin
    lo, hi = ax.get_xlim()
    assert (max(gains) - lo) / (hi - lo) > 0.5
    plt.close(fig)


def test_the_candidates_plot_hatches_the_bars_of_screening_fits_only():
    """A candidate not refitted in full shows its screening fit's gain, which
    understates a refit's: its bar is hatched, and the legend says why."""
    import matplotlib.pyplot as plt

    from identification._plots_diagnose import candidates_figure

    findings = [
        {"effect": e, "improvement": g, "score": 2.0, "accepted": e == "strand_friction", "refitted": r}
        for e, g, r in [("strand_friction", 0.53, True), ("sensor_delay", 0.19, True), ("deadzone", 0.01, False)]
    ]
    fig = candidates_figure(findings, ACCEPT_REL)
    ax = fig.axes[0]
    assert [bool(p.get_hatch()) for p in ax.patches] == [False, False, True]
    assert "screening fit only (window states held)" in [t.get_text() for t in ax.get_legend().get_texts()]
    plt.close(fig)


def test_a_candidate_gaining_only_at_unphysical_values_is_not_called_noise():
    """The summary when nothing is accepted: a best candidate that beats the
    margin only at values outside its bounds is said to be so, with its
    values, not 'within what noise gives'; one under the margin is."""
    report = {"baseline": {"val_loss": 3.3e-4}, "final": {"val_loss": 3.3e-4}, "warnings": []}

    def finding(improvement, physical=False):
        return {
            "effect": "strand_friction",
            "params": {"mu_s": -0.02},
            "improvement": improvement,
            "accepted": False,
            "physical": physical,
        }

    def summary(improvement, physical):
        return _summary(report, [], (), [finding(improvement, physical)], None, None)

    words = summary(0.021, False)
    assert "gains only at values outside its physical range" in words and "mu_s = -0.02" in words
    assert "within what noise gives" not in words
    assert "is within what noise gives" in summary(0.0002, True)
    assert "is within what noise gives" in summary(0.021 * ACCEPT_REL, False)
    # under the margin, the size it was fitted at and the margin are said
    assert "strand_friction at mu_s = -0.02, +0.0 %" in summary(0.0002, True)
    where = [{"channel": "x", "mean_residual": -1.5e-5, "where": "the load rises (v > 0)"}]
    located = _summary(report, where, (), [finding(0.004, True)], None, None)
    assert located.startswith("Where it differs: the measured load position runs 0.015 mm lower")
    assert "(best: strand_friction at mu_s = -0.02, +0.4 %, under the 0.5 % margin)" in located


def test_two_effects_are_named_by_forward_selection_a_small_second_too():
    """Asymmetric guide friction with a 0.03 V dead band beside it: the first is
    named, then the dead band by forward selection, though its held screening
    beside the first gains only about 0.3 % (under SECOND_REL) at a tenth of
    its size; refitted, it clears SECOND_REL and both sizes are found."""
    truth = {"asymmetric_friction": CASES["asymmetric_friction"], "deadzone": {"u_dz": 0.03}}
    log, _ = generate(SynthConfig(rig=RIG, duration_s=DURATION, seed=11, values=effects_from_public(truth)))
    report = diagnose_log(log, "two effects.csv", progress=False, allow_correction=False)
    assert sorted(report["final"]["effects"]) == sorted(truth), report["summary"]
    second = next(f for f in report["findings"] if f["accepted"] and f["second"])
    assert second["effect"] == "deadzone" and second["improvement"] > SECOND_REL  # over the first alone
    final = report["final"]["params"]
    assert final["u_dz"] == pytest.approx(0.03, rel=0.02)
    for k, v in CASES["asymmetric_friction"].items():
        assert final[k] == pytest.approx(v, rel=0.05), (k, final[k])


def _diagnosed_spying_refits(
    monkeypatch, rig: dict, values: dict, seed: int, input_blind_noise: bool = False, unweighted=()
):
    """The report (no learned correction) of a 60 s pair-benchmark log, rebuilt
    from its rig (`RigConfig` fields), true values and seed, and every full
    refit made on the way, by its effects. `input_blind_noise`: the log's noise
    levels as estimated before the input was taken out (the current's twice
    its true level), under which the case was found. `unweighted`: single
    effects whose refits are made as before the refits were reweighted, under
    the log's noise estimates alone (that is how the case's premise arose)."""
    log, _ = generate(SynthConfig(rig=RigConfig(**rig), values=values, duration_s=60.0, seed=seed))
    if input_blind_noise:
        monkeypatch.setattr(_data, "noise_std", lambda y, quantum, u=None: noise_std(y, quantum))
    real_fit, labels = S.fit, {f"refit {e}" for e in unweighted}

    def fit(models, datas, free, start, opts, *args, label="fit", **kw):
        if label in labels:
            opts = dataclasses.replace(opts, reweight=False)
        return real_fit(models, datas, free, start, opts, *args, label=label, **kw)

    monkeypatch.setattr(S, "fit", fit)
    real, refits = D._refit, {}

    def spy(models, datas, free, start, effects, *args, **kw):
        st = real(models, datas, free, start, effects, *args, **kw)
        refits.setdefault(effects, []).append(st)
        return st

    monkeypatch.setattr(D, "_refit", spy)
    return diagnose_log(log, "pair.csv", progress=False, allow_correction=False), refits


@pytest.mark.slow
def test_a_second_effect_is_refitted_from_its_own_fit_where_the_first_took_its_part(monkeypatch):
    """pair_benchmark.py's miss (its case 10, entropy
    146107431508383259283489336636900427148): strand friction beside a 39 mA
    current offset, on a stiff-spring rig. The offset is named first, and its
    refit raises the guide friction to stand in for the strands' (f_c 1.9 N,
    true 0.33), so from there every pair screens better by moving the guide
    back, and strand friction screened fourth: a sensor delay was named second.
    Strand friction, the other leader, refitted from its own fit with the
    offset added, is named with both sizes. The case needs the input-blind
    noise levels and the offset's refit under the log's noise estimates
    alone: with the current weighted at its true noise the refit keeps the
    guide friction (0.36 N), and reweighted by its own residuals it raises it
    to 0.69 N only, and the miss does not arise. Since the rest offset is
    fitted (session 32) it does not arise here either: the offset's refit keeps
    the guide friction (0.36 N), and the pair is found from the offset's fit,
    so this log no longer exercises the other leader's refit from its own fit;
    what is asserted is that the pair is named, at its sizes."""
    rig = dict(
        load_mass_kg=0.43083195955357184, spring_k_n_per_m=2617.171590728637, spring_free_x_m=-0.0061372454430371195
    )
    values = {
        "R": 9.246444710748147, "K_t": 0.11218572324260159, "K_b": 0.06308219342019436,
        "J": 0.00042162215125170785, "b": 0.0001919358130317141, "r": 0.0008971044797223205,
        "k_s": 62602.60526024564, "c_s": 8.191704216221385, "f_c": 0.3329583407169351,
        "c_v": 1.6299883847385743, "mu_s": 0.1300689825248473, "i_off": 0.039220316457499974,
    }  # fmt: skip
    report, refits = _diagnosed_spying_refits(
        monkeypatch, rig, values, seed=54282830, input_blind_noise=True, unweighted=("current_offset",)
    )
    # the first's refit no longer bends the guide friction
    assert refits[("current_offset",)][0].values["f_c"] < 0.5
    assert sorted(report["final"]["effects"]) == ["current_offset", "strand_friction"], report["summary"]
    final = report["final"]["params"]
    assert final["mu_s"] == pytest.approx(values["mu_s"], rel=0.01)
    assert final["i_off"] == pytest.approx(values["i_off"], rel=0.01)
    assert final["f_c"] == pytest.approx(values["f_c"], rel=0.05)


@pytest.mark.slow
def test_a_first_effect_that_stood_in_for_another_is_replaced_beside_the_second(monkeypatch):
    """probe_refit_reweight_pair_run1.json's case 5 (pair_benchmark.py, entropy
    146107431508383259283489336636900427148): 1.41e-3 /rev of radius growth
    beside 0.18 N of asymmetric guide friction. Before the rest offset was
    fitted (session 32), the stiffening alone predicted better than the radius
    growth, was named first, and was replaced by radius growth refitted beside
    the asymmetry. Now radius growth is named first (the stiffening is not
    accepted), the asymmetry second, at both true sizes; this log no longer
    exercises the replacement (a finding's `replaced_by`)."""
    rig = dict(
        load_mass_kg=0.40185289589460693, spring_k_n_per_m=1175.6929648782982, spring_free_x_m=-0.007832230662721408
    )
    values = {
        "R": 8.963747152904352, "K_t": 0.11266493767220036, "K_b": 0.06509251648531851,
        "J": 0.00040638493139555235, "b": 0.0001725372252302735, "r": 0.0007993627074635003,
        "k_s": 37589.62595918128, "c_s": 3.957926543584345, "f_c": 0.31360404694883004,
        "c_v": 2.2228891081050466, "f_asym": 0.1823166184304278, "rho": 0.0014142135623730942,
    }  # fmt: skip
    report, refits = _diagnosed_spying_refits(monkeypatch, rig, values, seed=1901130591)
    stiff = next(f for f in report["findings"] if f["effect"] == "nonlinear_stiffness")
    assert not stiff["accepted"]
    assert report["final"]["effects"] == ["radius_growth", "asymmetric_friction"], report["summary"]
    final = report["final"]["params"]
    assert final["rho"] == pytest.approx(values["rho"], rel=0.01)
    assert final["f_up"] == pytest.approx(values["f_c"] + values["f_asym"], rel=0.02)
    assert final["f_down"] == pytest.approx(values["f_c"] - values["f_asym"], rel=0.05)
    assert refits[("radius_growth", "asymmetric_friction")][0].val["val_loss"] == pytest.approx(
        report["final"]["val_loss"]
    )
    assert "The helix radius grows by 0.14 %" in report["summary"], report["summary"]
    assert "the guide friction is asymmetric" in report["summary"], report["summary"]


def test_two_effects_that_only_help_together_are_named_together(monkeypatch):
    """pair_benchmark_run3.json's miss (case 7, entropy
    267198884138122115426791495954479404097): 0.097 N of asymmetric guide
    friction beside 4.2 mN m of motor Coulomb friction on a soft-spring rig.
    Each alone predicts worse than the baseline (its true model too), so
    forward selection had no first effect, and nothing was named; the two
    refitted leaders fitted together are named, at their true sizes. The
    leaders' refits are made under the log's noise estimates alone, as they
    were then: reweighted by their own residuals, asymmetric friction alone
    predicts 49 % better than the baseline, and is named first."""
    rig = dict(
        load_mass_kg=1.0343852412741583, spring_k_n_per_m=223.3274480088461, spring_free_x_m=-0.015105053206301521
    )
    values = {
        "R": 10.095893959380364, "K_t": 0.11762831538354146, "K_b": 0.06414714800268845,
        "J": 0.0003764271209209187, "b": 0.00016469412964504275, "r": 0.0006979112305188261,
        "k_s": 41663.053156955364, "c_s": 2.245384116441735, "f_c": 0.40781969788188255,
        "c_v": 1.177200632196385, "f_asym": 0.09696137237434288, "tau_c": 0.004189582902259527,
    }  # fmt: skip
    report, refits = _diagnosed_spying_refits(
        monkeypatch, rig, values, seed=411349478, unweighted=("asymmetric_friction", "motor_coulomb")
    )
    base = report["baseline"]["val_loss"]
    # the case as described: both refitted alone, neither past the margin
    for e in ("asymmetric_friction", "motor_coulomb"):
        assert refits[(e,)][0].val["val_loss"] > (1 - ACCEPT_REL) * base, e
    assert sorted(report["final"]["effects"]) == ["asymmetric_friction", "motor_coulomb"], report["summary"]
    final = report["final"]["params"]
    assert final["tau_c"] == pytest.approx(values["tau_c"], rel=0.01)
    assert final["f_up"] == pytest.approx(values["f_c"] + values["f_asym"], rel=0.01)
    assert final["f_down"] == pytest.approx(values["f_c"] - values["f_asym"], rel=0.01)
    assert report["final"]["val_loss"] < 0.5 * base
    first = next(f for f in report["findings"] if f["accepted"] and not f["second"])
    assert first["together"] and first["improvement"] < ACCEPT_REL
    assert "Alone, neither improves the prediction by the margin; together they do." in report["summary"]


def test_a_second_effect_whose_refit_leaves_the_pair_unphysical_is_not_accepted(monkeypatch):
    """The screening's pair passed its gate, but its full refit is what would be
    accepted: there both effects must stay physical. On a log with guide
    friction asymmetric and motor Coulomb friction, each pair's refit comes
    back with the guide friction pushing the load on its way down (f_down =
    -0.3 N): the diagnosis keeps the first effect alone."""
    truth = {"asymmetric_friction": CASES["asymmetric_friction"], "motor_coulomb": CASES["motor_coulomb"]}
    log, _ = generate(SynthConfig(rig=RIG, duration_s=DURATION, seed=11, values=effects_from_public(truth)))
    real, pairs = D._refit, []

    def pushing(models, datas, free, start, effects, *args, **kw):
        st = real(models, datas, free, start, effects, *args, **kw)
        if len(effects) == 2:
            pairs.append(effects)
            st = dataclasses.replace(st, values={**st.values, "f_asym": st.values["f_c"] + 0.3})
        return st

    monkeypatch.setattr(D, "_refit", pushing)
    report = diagnose_log(log, "pair.csv", progress=False, allow_correction=False)
    # the true pair among the REFIT_TOP that screened best, refitted first
    # (which of the two screens first moves with the machine's rounding: on
    # an AVX-512 EPYC the strand friction's, 0.00172 against 0.00187); at
    # most REFIT_TOP pairs, and the first's other leaders from their own fits
    assert set(truth) in [set(p) for p in pairs[:REFIT_TOP]], pairs
    assert len(pairs) <= REFIT_TOP + REFIT_LEADERS - 1, pairs
    assert report["final"]["effects"] == ["asymmetric_friction"], report["summary"]
    assert [f["effect"] for f in report["findings"] if f["accepted"]] == ["asymmetric_friction"]


def test_a_better_optimum_of_the_model_without_effects_becomes_the_final_fit(monkeypatch, tmp_path):
    """No effect accepted, and the catalogue model refitted as the correction is
    (window states free) predicts better than the baseline: that refit is the
    final fit, as the summary says (blind run 18's case 19 reported the
    baseline's loss as final while saying so), the baseline stays the
    report's baseline, and the plots' "after" residuals are the refit's. On a
    control log, the correction forced and said to clear its margin, the
    refit is stood in for by the baseline with 5 % more resistance at half its
    validation loss: restated over that, the correction gains nothing."""
    import identification._plots_diagnose as P

    real, real_plot, seen = D._fit_correction, P.plot_diagnosis, {}

    def clearing(*args, **kw):
        return {**real(*args, **kw), "gain": 1.0}

    def better(corr, final, effects, train, val, opts, say):
        z, nu = final.y
        y = (z.at[train.free.index("R")].add(0.05), nu)
        return dataclasses.replace(final, y=y, val={**final.val, "val_loss": 0.5 * final.val["val_loss"]})

    def spy(plots, log, states, before, after, *a, **kw):
        seen.update(before=before, after=after)
        return real_plot(plots, log, states, before, after, *a, **kw)

    monkeypatch.setattr(D, "_fit_correction", clearing)
    monkeypatch.setattr(W, "_refit_without_weights", better)
    monkeypatch.setattr(P, "plot_diagnosis", spy)
    log, _ = generate(SynthConfig(rig=RIG, duration_s=DURATION, seed=12))
    report = diagnose_log(log, "control.csv", progress=False, force_correction=True, plots=tmp_path)
    ref = report["correction"]["reference"]
    assert ref["adopted"] and ref["source"] == "catalogue refit", ref
    assert report["final"]["effects"] == [] and not report["correction"]["accepted"], report["summary"]
    assert report["final"]["val_loss"] == pytest.approx(0.5 * report["baseline"]["val_loss"], rel=1e-12)
    assert "that is the final fit" in report["summary"]
    # before: the baseline's residuals; after: the refit's, 5 % more resistance
    scored = np.isfinite(seen["before"])
    assert np.array_equal(scored, np.isfinite(seen["after"]))
    # 5 % more resistance slows the motor: the twist, predicted to a few
    # mrad by the baseline, drifts tens of times further
    b, a = seen["before"][:, 0], seen["after"][:, 0]
    twist = np.isfinite(b)
    assert np.sqrt(np.mean((a - b)[twist] ** 2)) > 10 * np.sqrt(np.mean(b[twist] ** 2))


def test_a_withdrawal_whose_refit_leaves_another_effect_unphysical_is_not_taken(monkeypatch):
    """Two effects accepted under the correction: without guide friction the
    correction's refit would predict better, but with the motor's Coulomb
    friction negative there, so guide friction stays; without the motor's
    friction the refit is physical but worse by more than the margin, so
    that stays too. Unpatched, guide friction would be withdrawn (checked by
    the trial with the motor's friction physical)."""
    both = ("asymmetric_friction", "motor_coulomb")
    base = {"f_c": 0.4, **{n: 0.0 for e in both for n in S.EFFECTS[e].internal}}

    def trial(tau_c, loss):
        def without(corr, effect, rest, catalogue, opts):
            rest_effects = tuple(a for a in both if a != effect)
            values = {**base, "tau_c": tau_c} if effect == "asymmetric_friction" else {**base, "f_asym": 0.3}
            return {"val": {"val_loss": loss[effect]}, "values": values, "effects": rest_effects, "accepted": False}

        return without

    corr = {"groups": {"load_static": {}}, "val": {"val_loss": 1.0}, "effects": both, "accepted": True}
    loss = {"asymmetric_friction": 0.9, "motor_coulomb": 1.5}
    said = []
    monkeypatch.setattr(W, "_without", trial(-0.004, loss))
    findings = [{"effect": e, "accepted": True} for e in both]
    stages = {("motor_coulomb",): None, ("asymmetric_friction",): None, (): None}  # what _without is handed
    kept, out = W._withdraw(both, stages, dict(corr), findings, None, None, said.append)
    assert kept == both and out["effects"] == both, said
    assert any("leaves motor_coulomb unphysical: kept" in m for m in said), said
    assert all(f["accepted"] for f in findings)
    # the same trial with the motor's friction physical: guide friction goes
    monkeypatch.setattr(W, "_without", trial(0.004, loss))
    findings = [{"effect": e, "accepted": True} for e in both]
    kept, _ = W._withdraw(both, stages, dict(corr), findings, None, None, said.append)
    assert kept == ("motor_coulomb",)
    assert [f["effect"] for f in findings if not f["accepted"]] == ["asymmetric_friction"]


def test_a_correction_that_no_longer_clears_its_margin_after_a_withdrawal_is_not_accepted(monkeypatch):
    """Restated after a withdrawal over the catalogue model it now sits on, the
    correction gains -0.2 %: it is not accepted, and the final fit is that
    model (here the correction's parameters with its weights zeroed), as the
    summary says, with where the correction acts that the validation span
    does not reach (blind run 22's case 8: a cable above 11.2 mm, validation
    up to 10.2 mm, reported as accepted and cutting the loss by -0 %). The
    correction's fit, its two judgements and the withdrawal are stood in for."""
    calls = []

    def fitted(log, accepted, final, *a, **kw):
        group = {"variable": "x", "active_range": [0.5, 0.6], "peak": 2.0, "unit": "N", "sign": -1.0}
        return {
            "val": {**final.val, "val_loss": 0.5 * final.val["val_loss"]},
            "gain": 0.5,
            "groups": {"load_static": group},
            "group_gains": {"load_static": 0.5},
            "accepted": False,
            "effects": tuple(accepted),
        }

    def judged(corr, final, accepted, train, val, findings, opts, say):
        calls.append(tuple(accepted))
        if len(calls) == 1:
            return final
        corr["gain"] = -0.002
        corr["reference"] = {
            "val_loss": 0.9 * final.val["val_loss"],
            "improvement": 0.1,
            "physical": True,
            "adopted": True,
            "source": "correction fit, weights zeroed",
        }
        return dataclasses.replace(final, val={**final.val, "val_loss": 0.9 * final.val["val_loss"]})

    def withdrawn(accepted, stages, corr, findings, *a):
        for f in findings:
            if f["accepted"]:
                f.update(accepted=False, withdrawn="with the learned correction in, dropping it changes nothing")
        return (), dict(corr, accepted=True, effects=())

    monkeypatch.setattr(D, "_fit_correction", fitted)
    monkeypatch.setattr(D, "_against_refit", judged)
    monkeypatch.setattr(D, "_withdraw", withdrawn)
    log, _ = generate(
        SynthConfig(
            rig=RIG,
            duration_s=DURATION,
            seed=11,
            values=effects_from_public({"current_offset": CASES["current_offset"]}),
        )
    )
    report = diagnose_log(log, "offset.csv", progress=False, force_correction=True)
    summary = report["summary"]
    assert calls == [("current_offset",), ()], calls
    assert not report["correction"]["accepted"] and report["final"]["effects"] == [], summary
    assert report["final"]["val_loss"] == pytest.approx(0.9 * report["baseline"]["val_loss"], rel=1e-9)
    assert "the correction itself adds -0.2 % to it" in summary
    assert "but the validation span does not go there (its load position stays within" in summary
    assert "No catalogue effect" not in summary and "No missing physics" not in summary


def test_the_first_effect_is_replaced_by_the_leader_that_beats_the_pair(monkeypatch):
    """`_replace_first`, the floating step (the slow pair tests' logs no longer
    reach it): each other leader inside its bounds is refitted beside the
    second from its own refit with the second's parameters from the pair; the
    one taken beats the pair by ACCEPT_REL and the second alone by SECOND_REL,
    physical, the lowest validation loss of those that do."""
    a, b = "nonlinear_stiffness", "asymmetric_friction"
    leaders = (a, b, "radius_growth", "deadzone", "sensor_delay")
    # (values beside the baseline's guide friction, which the asymmetry is read against)
    stage = lambda effects, values, loss: S.Stage(effects, None, {"f_c": 0.3, **values}, {"val_loss": loss})  # noqa: E731
    singles = {
        (a,): stage((a,), {"kappa": 5000.0}, 1.0),
        (b,): stage((b,), {"f_asym": 0.1}, 0.9),
        ("radius_growth",): stage(("radius_growth",), {"rho": 0.002}, 0.95),
        ("deadzone",): stage(("deadzone",), {"u_dz": 0.3}, 0.97),
        ("sensor_delay",): stage(("sensor_delay",), {"d": -0.01}, 0.5),  # a negative delay: not a start
    }
    pair = stage((a, b), {"kappa": 5000.0, "f_asym": 0.12}, 0.8)

    def run(losses, moved=None):
        starts = {}

        def refit(models, datas, free, start, effects, *args, **kw):
            starts[effects[0]] = dict(start)
            values = {**start, **((moved or {}).get(effects[0], {}))}
            return stage(effects, values, losses[effects[0]])

        monkeypatch.setattr(D, "_refit", refit)
        got = D._replace_first(None, None, (), a, b, pair, leaders, singles, None, None, None, 0)
        return got, starts

    got, starts = run({"radius_growth": 0.70, "deadzone": 0.75})
    assert got[0] == "radius_growth" and got[1].val["val_loss"] == 0.70
    # the first, the second and the leader outside its bounds were not refitted
    assert set(starts) == {"radius_growth", "deadzone"}
    assert starts["radius_growth"] == {"f_c": 0.3, "rho": 0.002, "f_asym": 0.12}  # the second's size from the pair
    # an unphysical refit is not taken: its radius growth past its bound
    got, _ = run({"radius_growth": 0.70, "deadzone": 0.75}, moved={"radius_growth": {"rho": 0.5}})
    assert got[0] == "deadzone"
    # the margins: over the pair by ACCEPT_REL, over the second alone by SECOND_REL
    just = pair.val["val_loss"] * (1 - ACCEPT_REL)
    assert run({"radius_growth": just * 1.0001, "deadzone": 0.9})[0] is None
    assert run({"radius_growth": just * 0.9999, "deadzone": 0.9})[0][0] == "radius_growth"
    strong = stage((b,), {"f_asym": 0.1}, 0.70 / (1 - SECOND_REL))
    monkeypatch.setitem(singles, (b,), strong)
    assert run({"radius_growth": 0.70 * 1.0001, "deadzone": 0.9})[0] is None
    assert run({"radius_growth": 0.70 * 0.9999, "deadzone": 0.9})[0][0] == "radius_growth"
