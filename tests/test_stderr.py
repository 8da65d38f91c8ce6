"""The diagnosis's standard errors of the accepted effects' public parameters
(identification/_stderr.py): the delta method by central differences against
the covariance of the fitted coordinates carried by hand, float64."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import identification._stage as S
from identification._candidates import score_problem
from identification._fit import DEFAULT_OPTIONS, initial_point
from identification._stderr import METHOD, effect_stderr
from identification._uncertainty import uncertainty_at
from tsa_jax import RigConfig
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


def _covariance(train, effects, vals):
    mask = jnp.asarray(S._mask(train.free, effects), train.mask.dtype)
    p = score_problem(dataclasses.replace(train, mask=mask))
    y = initial_point(p, vals)
    unc = uncertainty_at(p, y, vals, int(np.count_nonzero(np.asarray(p.weight))), method=METHOD)
    return p, y, unc


def test_guide_friction_up_and_down_carry_f_c_its_asymmetry_and_their_covariance(start):
    """f_up = f_c + f_asym, f_down = f_c - f_asym: with f_c log-scaled (df_c/dz =
    f_c) and f_asym linear (scale 0.1), var = f_c^2 C_cc + 0.01 C_aa +- 2 f_c 0.1 C_ca."""
    train, vals = start
    effects = ("asymmetric_friction", "deadzone")
    p, y, unc = _covariance(train, effects, vals)
    stage = S.Stage(effects, y, vals, {})
    got = effect_stderr(stage, train)
    i, j = unc.names.index("f_c"), unc.names.index("f_asym")
    C = unc.cov_z
    fc, s = vals["f_c"], 0.1
    both = fc**2 * C[i, i] + s**2 * C[j, j]
    cross = 2 * fc * s * C[i, j]
    assert abs(cross) > 1e-3 * both  # the covariance term matters here
    assert got["asymmetric_friction"]["f_up"] == pytest.approx(np.sqrt(both + cross), rel=1e-5)
    assert got["asymmetric_friction"]["f_down"] == pytest.approx(np.sqrt(both - cross), rel=1e-5)
    # one public parameter, the internal one: uncertainty's own standard error
    assert got["deadzone"]["u_dz"] == pytest.approx(unc.stderr["u_dz"], rel=1e-6)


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
