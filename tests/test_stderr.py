"""The diagnosis's standard errors of the accepted effects' public parameters
(identification/_stderr.py): the delta method against the covariance of the
fitted coordinates carried by hand, the per-channel sandwich against Monte
Carlo, float64."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import identification._stage as S
from identification._candidates import score_problem
from identification._fit import DEFAULT_OPTIONS, initial_point, jacobian, residuals
from identification._stderr import METHOD, effect_stderr, stage_stderr
from identification._uncertainty import channel_meat, uncertainty_at
from tsa_jax import BASELINE_NAMES, RigConfig
from tsa_jax._effects import effects_from_public
from tsa_jax.synth import SynthConfig, generate


@pytest.fixture(scope="module")
def start():
    values = effects_from_public({"asymmetric_friction": {"f_up": 0.5, "f_down": 0.1}, "deadzone": {"u_dz": 0.4}})
    rig = RigConfig(spring_k_n_per_m=600.0, spring_free_x_m=-0.01)
    log, truth = generate(SynthConfig(rig=rig, duration_s=20.0, seed=4, values=values))
    models, datas, values0, free = S.catalogue_models(log)
    vals = {**values0, **{k: v for k, v in truth["truth"]["values"].items() if k in values0}}
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False)
    n = len(log)
    sigma = np.stack([d.sigma for d in datas])
    train = S._problems(models, datas, free, vals, opts, int(round(0.7 * n)), n, S._mask(free), sigma)[0]
    return train, vals


def _covariance(train, effects, vals, method):
    """At the true values (not the fit's optimum): `uncertainty_at`'s covariance,
    for "channels" plus d d^T, d the Gauss-Newton step to the optimum by least
    squares."""
    mask = jnp.asarray(S._mask(train.free, effects), train.mask.dtype)
    p = score_problem(dataclasses.replace(train, mask=mask))
    y = initial_point(p, vals)
    unc = uncertainty_at(p, y, vals, int(np.count_nonzero(np.asarray(p.weight))), method=method)
    if method != "channels":
        return p, y, unc, unc.cov_z
    n = int(np.prod(p.weight.shape))
    jz, jn = jacobian(y, p)
    cols = [p.free.index(k) for k in unc.names]
    A = np.concatenate([np.asarray(jz)[:n][:, cols], np.asarray(jn)[:n].reshape(n, -1)], axis=1)
    d = np.linalg.lstsq(A, -np.asarray(residuals(y, p))[:n], rcond=None)[0][: len(cols)]
    assert np.max(np.abs(d) / np.sqrt(np.diag(unc.cov_z))) > 0.1  # the step matters here
    return p, y, unc, unc.cov_z + np.outer(d, d)


@pytest.mark.parametrize("method", [METHOD, "channels"])
def test_guide_friction_up_and_down_carry_f_c_its_asymmetry_and_their_covariance(start, method):
    """f_up = f_c + f_asym, f_down = f_c - f_asym: with f_c log-scaled (df_c/dz =
    f_c) and f_asym linear (scale 0.1), var = f_c^2 C_cc + 0.01 C_aa +- 2 f_c 0.1 C_ca."""
    train, vals = start
    effects = ("asymmetric_friction", "deadzone")
    p, y, unc, C = _covariance(train, effects, vals, method)
    stage = S.Stage(effects, y, vals, {})
    got = effect_stderr(stage, train, method)
    i, j = unc.names.index("f_c"), unc.names.index("f_asym")
    fc, s = vals["f_c"], 0.1
    both = fc**2 * C[i, i] + s**2 * C[j, j]
    cross = 2 * fc * s * C[i, j]
    assert abs(cross) > 1e-3 * both  # the covariance term matters here
    assert got["asymmetric_friction"]["f_up"] == pytest.approx(np.sqrt(both + cross), rel=1e-5)
    assert got["asymmetric_friction"]["f_down"] == pytest.approx(np.sqrt(both - cross), rel=1e-5)
    # one public parameter, the internal one, linear with scale 0.5
    k = unc.names.index("u_dz")
    assert got["deadzone"]["u_dz"] == pytest.approx(0.5 * np.sqrt(C[k, k]), rel=1e-5)


def test_an_effect_parameter_that_is_not_identifiable_gets_no_number(start, monkeypatch):
    """Where `uncertainty_at` finds the dead band's parameter not identifiable,
    its public standard error is None, not a number."""
    import identification._stderr as E

    train, vals = start
    real = E.uncertainty_at

    def unresolved(*a, **kw):
        unc = real(*a, **kw)
        unc.identifiable["u_dz"] = False
        return unc

    monkeypatch.setattr(E, "uncertainty_at", unresolved)
    stage = S.Stage(("deadzone",), initial_point(train, vals), vals, {})
    assert effect_stderr(stage, train) == {"deadzone": {"u_dz": None}}


def test_each_channels_own_noise_scale_against_monte_carlo():
    """`channel_meat`'s sandwich from one residual vector against the covariance
    of the least-squares estimate over 3000 noise draws, for an unweighted fit of
    channels whose noise differs 15-fold; the pooled s^2 (A^T A)^-1 misses."""
    rng = np.random.default_rng(0)
    n, C = 3000, 3
    channel = np.tile(np.arange(C), n // C)
    sd = np.array([1.0, 0.2, 3.0])[channel]
    A = rng.standard_normal((n, 4)) * np.array([[1.0, 0.1, 1.0, 0.3]])
    A[channel == 1, 1] *= 30.0  # the second coordinate is seen by the quiet channel
    inv = np.linalg.inv(A.T @ A)
    draws = inv @ A.T @ (sd[:, None] * rng.standard_normal((n, 3000)))
    want = np.std(draws, axis=1)
    r = sd * rng.standard_normal(n)
    r = r - A @ (inv @ A.T @ r)  # one fit's residuals
    dof_ratio = (n - 4) / n
    got = np.sqrt(np.diag(inv @ channel_meat(A, r, channel, [1.0] * C, dof_ratio) @ inv))
    np.testing.assert_allclose(got, want, rtol=0.08)
    pooled = np.sqrt(np.diag(float(r @ r) / (n - 4) * inv))
    assert pooled[1] > 2 * want[1]


def test_the_standard_errors_depend_on_the_channels_relative_weights_only(start):
    """ "channels": a stage solved under noise levels `sigma` gets the errors of
    that weighting, the same for 3 sigma, another with one channel reweighted;
    "gn" keeps the training problem's weights."""
    train, vals = start
    y = initial_point(train, vals)
    sigma = np.asarray(1.0 / np.max(np.asarray(train.weight), axis=(0, 1)))[None, :]

    def se(s, method="channels"):
        return effect_stderr(S.Stage(("deadzone",), y, vals, {}, sigma=s), train, method)["deadzone"]["u_dz"]

    base = se(sigma)
    assert se(3.0 * sigma) == pytest.approx(base, rel=1e-8)
    assert effect_stderr(S.Stage(("deadzone",), y, vals, {}), train, "channels")["deadzone"]["u_dz"] == pytest.approx(
        base, rel=1e-8
    )  # no sigma: the training problem's own weights
    other = sigma * np.array([[1.0, 1.0, 1.0, 1.0]])
    other[0, 0] *= 30.0  # the twist weighed 30 times less
    assert abs(se(other) / base - 1) > 0.05
    assert se(other, METHOD) == pytest.approx(se(sigma, METHOD), rel=1e-12)  # "gn": the training problem's


@pytest.mark.parametrize("method", [METHOD, "channels"])
def test_the_baseline_parameters_not_identifiable_are_uncertainty_ats(start, method):
    """The final model's own parameters that are not identifiable
    (`report.json` final.not_identifiable): `uncertainty_at`'s, with its
    reasons, whichever effects are fitted beside them; on this 20 s log the
    string's damping and the guide's viscous friction among them."""
    train, vals = start
    effects = ("deadzone",)
    _, y, unc, _ = _covariance(train, effects, vals, method)
    got, why = stage_stderr(S.Stage(effects, y, vals, {}), train, method)
    assert got == effect_stderr(S.Stage(effects, y, vals, {}), train, method)
    fitted = [n for n in BASELINE_NAMES if n in train.free and n != "L_a"]
    blind = {n for n in fitted if not unc.identifiable[n]}
    assert {"c_s", "c_v"} <= blind and why == {n: unc.reasons[n] for n in blind}


def test_a_baseline_parameter_that_is_not_identifiable_is_listed_with_its_reason(start, monkeypatch):
    """Where `uncertainty_at` finds R not identifiable, it is listed with the
    reason; the others are as they were."""
    import identification._stderr as E

    train, vals = start
    stage = S.Stage((), initial_point(train, vals), vals, {})
    _, why_before = stage_stderr(stage, train)
    real = E.uncertainty_at

    def unresolved(*a, **kw):
        unc = real(*a, **kw)
        unc.identifiable["R"], unc.reasons["R"] = False, "in a near-null direction"
        return unc

    monkeypatch.setattr(E, "uncertainty_at", unresolved)
    _, why = stage_stderr(stage, train)
    assert "R" not in why_before and why == {**why_before, "R": "in a near-null direction"}
