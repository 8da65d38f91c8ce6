"""Identification: recovery of the rig's parameters from synthetic logs, with
honest standard errors; several logs at once; L_a's identifiability; a
user-defined plant."""

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import identification as I
from identification._thresholds import HIDDEN_NRMSE
from tsa_jax import RigConfig
from tsa_jax._effects import effects_from_public
from tsa_jax.synth import SynthConfig, generate

# A rig where every baseline parameter leaves a trace in 60 s of 100 Hz data: the
# seed's 4000 N/m spring makes the tension vary with the stroke (k_s is otherwise
# confounded with r), a damped guide (c_v = 8 N s/m) makes c_v matter.
RIG = RigConfig(spring_k_n_per_m=4000.0, spring_free_x_m=-0.005)
TRUTH = {"c_v": 8.0}
TIGHT = ("R", "K_t", "K_b", "r", "k_s")  # within 5 % and 3 standard errors
LOOSE = ("J", "b", "f_c", "c_v")  # within 20 %


def _start(truth, seed=0):
    rng = np.random.default_rng(seed)
    return {k: truth[k] * (1 + 0.3 * rng.choice([-1.0, 1.0])) for k in I.BASELINE_FREE}


@pytest.fixture(scope="module")
def recovery():
    log, truth = generate(SynthConfig(rig=RIG, values=TRUTH, duration_s=60.0, seed=101))
    tv = truth["truth"]["values"]
    start = _start(tv)
    result = I.fit_logs([log], start=start, options=I.FitOptions(progress=False))
    return result, tv, start


def test_recovers_the_baseline_from_30_percent_off(recovery):
    result, truth, start = recovery
    unc = result.uncertainty
    assert all(abs(start[k] / truth[k] - 1) == pytest.approx(0.3) for k in TIGHT + LOOSE)
    for k in TIGHT:
        err = result.values[k] - truth[k]
        assert abs(err / truth[k]) < 0.05, (k, result.values[k], truth[k])
        assert unc.stderr[k] is not None and abs(err) < 3 * unc.stderr[k], (k, err, unc.stderr[k])
    for k in LOOSE:
        assert abs(result.values[k] / truth[k] - 1) < 0.20, (k, result.values[k], truth[k])
    assert result.values["p0"] == pytest.approx(truth["p0"], abs=2e-5)
    assert 0.5 < result.loss < 1.5  # explained to the noise


def test_l_a_is_not_identifiable_at_100_hz(recovery):
    result, _, _ = recovery
    unc = result.uncertainty
    assert unc.stderr["L_a"] is None and not unc.identifiable["L_a"]
    assert "sample period" in unc.reasons["L_a"]


def test_params_document_follows_the_schema(recovery):
    result, truth, _ = recovery
    doc = I.params_document(result)
    assert doc["schema"] == "tsa-params/1"
    assert set(doc["params"]) == {"R", "L_a", "K_t", "K_b", "J", "b", "r", "k_s", "c_s", "f_c", "c_v", "p0"}
    assert doc["stderr"]["L_a"] is None and doc["stderr"]["R"] > 0
    assert doc["effects"] == {}
    assert set(doc["k_tau"]) == {"alpha", "beta", "gamma"}
    assert doc["k_tau_quality"]["model_rel_rms"] < 0.1
    assert doc["rig"]["spring_k_n_per_m"] == 4000.0
    assert doc["fit"]["second_path"] is None  # predicted from the data's states, nothing was far off


def test_k_tau_follows_the_string_model(recovery):
    """K_tau(x) = alpha + beta exp(-gamma x) against the true helix's torque over
    force, theta r^2 / p with p = p0 - x, along the noise-free run, binned in x."""
    result, truth, _ = recovery
    k = result.k_tau
    clean, _ = generate(SynthConfig(rig=RIG, values=TRUTH, duration_s=60.0, seed=101, noise_scale=0.0))
    lo, hi = k["quality"]["x_range_m"]
    edges = np.linspace(lo, hi, 6)
    which = np.digitize(clean.x, edges) - 1
    ratio = clean.theta * truth["r"] ** 2 / (truth["p0"] - clean.x)
    x = np.array([clean.x[which == b].mean() for b in range(5)])
    want = np.array([ratio[which == b].mean() for b in range(5)])
    curve = k["alpha"] + k["beta"] * np.exp(-k["gamma"] * x)
    # it grows with the stroke (the helix winds tighter), by far more than the tolerance
    assert want[-1] / want[0] - 1 > 0.3
    np.testing.assert_allclose(curve, want, rtol=0.03)


def test_a_fit_whose_window_corrections_hide_a_held_load_is_made_again():
    """A motor-Coulomb log of the diagnosis's test rig (20 mN m, the friction
    not modelled), fitted on its first 21 s: the fit holds the load in place
    with guide friction (its force, predicted from the data's states, 41 % of
    its spread off), which the windows' state corrections hide. Fitted again
    along the second path, the force is a few per cent off and the guide
    friction the truth's; that fit is kept and said so. (The diagnosis's own
    motor-Coulomb log, 8 mN m, seed 11, showed it until the rest offset was
    fitted; of 48 such logs, 20 and 16 mN m at seed 19 still do.)"""
    rig = RigConfig(spring_k_n_per_m=600.0, spring_free_x_m=-0.01)
    values = effects_from_public({"motor_coulomb": {"tau_c": 0.02}})
    log, truth = generate(SynthConfig(rig=rig, duration_s=30.0, seed=19, values=values))
    result = I.fit_logs([log], spans=[(0, 2100)], options=I.FitOptions(progress=False), with_uncertainty=False)
    done = result.second_path
    assert done["channel"] == "f" and done["train_nrmse"]["f"] > HIDDEN_NRMSE
    assert done["train_nrmse_second_path"]["f"] < 0.05 and done["kept"] == "second path"
    assert result.values["f_c"] == pytest.approx(truth["truth"]["values"]["f_c"], rel=0.1)
    assert I.params_document(result)["fit"]["second_path"] == done


def test_several_logs_share_parameters(tmp_path):
    """Two rigs' logs (other load, other twist range, the linear encoder's grid
    shifted each its own way against the rest) fitted jointly: shared physics,
    each log its own p0 and rest offset."""
    a, ta = generate(SynthConfig(rig=RIG, values=TRUTH, duration_s=30.0, seed=7, x_phase=0.3))
    rig_b = RigConfig(spring_k_n_per_m=4000.0, spring_free_x_m=-0.005, load_mass_kg=1.0)
    b, tb = generate(SynthConfig(rig=rig_b, values=TRUTH, duration_s=30.0, seed=8, pretwist_rev=8.0, x_phase=-0.25))
    result = I.fit_logs([a, b], start=_start(ta["truth"]["values"], 1), options=I.FitOptions(progress=False))
    truth = ta["truth"]["values"]
    for k in TIGHT:
        assert abs(result.values[k] / truth[k] - 1) < 0.05, k
    p0s = [pl["p0"] for pl in result.per_log]
    assert p0s[0] == pytest.approx(truth["p0"], abs=3e-5)
    assert p0s[1] == pytest.approx(tb["truth"]["values"]["p0"], abs=3e-5)
    assert abs(p0s[0] - p0s[1]) > 5e-4  # distinct rigs, distinct p0
    assert result.free[-2:] == ("x_zero", "x_zero_1")
    # each rest reads -phase q (the load rests at x = 0): the offset is +phase q
    for pl, phase in zip(result.per_log, (0.3, -0.25), strict=True):
        assert abs(pl["x_zero"] - phase * 4e-5) < max(3 * pl["x_zero_stderr"], 2e-6), (pl, phase)


def test_the_rest_reading_s_quantisation_is_fitted_not_read_as_stiffness():
    """The linear encoder's grid 0.4 quanta off the rest: the rest reads 16 um
    off, and p0 with it. Without the fitted rest offset, k_s took the blame
    (-32 % here, 9 standard errors, and p0 0.12 mm off); with it, k_s is
    within its error and the offset within its own of the 16 um."""
    log, truth = generate(SynthConfig(rig=RIG, values=TRUTH, duration_s=30.0, seed=101, x_phase=0.4))
    tv = truth["truth"]["values"]
    result = I.fit_logs([log], start=_start(tv), options=I.FitOptions(progress=False))
    unc, off = result.uncertainty, result.per_log[0]
    assert abs(off["x_zero"] - 0.4 * 4e-5) < 3 * off["x_zero_stderr"] and off["x_zero_stderr"] < 4e-6
    for k in ("r", "k_s"):
        err = result.values[k] - tv[k]
        assert abs(err / tv[k]) < 0.05 and abs(err) < 3 * unc.stderr[k], (k, result.values[k], tv[k], unc.stderr[k])
    assert result.values["p0"] == pytest.approx(tv["p0"], abs=1e-5)
    assert I.params_document(result)["fit"]["per_log"][0]["x_zero"] == off["x_zero"]


def test_l_a_is_identified_from_a_fast_current_step_log():
    """Voltage steps sampled at 10 kHz, lightly loaded: the electrical transient
    (L_a / R = 31 us) shows in the current samples."""
    log, truth = generate(
        SynthConfig(duration_s=1.2, rate_hz=10000.0, excitation="steps", rest_s=0.2, step_s=0.02, step_v=4.0, seed=3)
    )
    tv = truth["truth"]["values"]
    free = ("R", "L_a", "K_b", "K_t", "J", "b")
    opts = I.FitOptions(window_s=0.1, burn_in_s=0.0005, substeps=2, progress=False)
    result = I.fit_logs([log], free, start={"L_a": 4e-4}, options=opts)
    unc = result.uncertainty
    assert unc.identifiable["L_a"] and unc.stderr["L_a"] is not None
    assert unc.rel_stderr["L_a"] < 0.1
    assert abs(result.values["L_a"] - tv["L_a"]) < 3 * unc.stderr["L_a"]
    assert abs(result.values["L_a"] / tv["L_a"] - 1) < 0.1


def test_user_defined_plant_linear_stage():
    sys.path.insert(0, str(Path(__file__).parents[1] / "examples"))
    import linear_stage as LS

    truth = {"k_f": 2.5, "c": 8.0, "F_c": 0.7, "m": 1.3}
    data = LS.synthetic_stage({k: jnp.asarray(v) for k, v in truth.items()}, seconds=12.0)
    model = LS.LinearStageModel(plant=LS.LinearStage())
    start = {"k_f": 1.5, "c": 5.0, "F_c": 1.0, "m": 1.3}
    opts = I.FitOptions(window_s=2.0, burn_in_s=0.0, substeps=4, equation_error_start=False, progress=False)
    result = I.fit([model], [data], ("k_f", "c", "F_c"), start, opts)
    unc = I.uncertainty(result)
    for k in ("k_f", "c", "F_c"):
        assert result.values[k] == pytest.approx(truth[k], rel=0.01)
        assert unc.identifiable[k]
    # freeing the mass too: only ratios to m are in x(t), a near-null direction
    both = I.fit([model], [data], ("k_f", "c", "F_c", "m"), start, opts)
    u2 = I.uncertainty(both)
    assert u2.null_directions and not any(u2.identifiable.values())
    d = u2.null_directions[0]
    assert set(d) == {"k_f", "c", "F_c", "m"}
    assert len({np.sign(v) for v in d.values()}) == 1  # all scale together
