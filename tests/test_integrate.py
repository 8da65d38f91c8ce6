"""The fast integrator against diffrax (adaptive Kvaerno5, tight tolerances) and
against its NumPy twin."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import rest_state

import tsa_jax as T
from tsa_jax.numpy_plant import NumpyTSA

DT = 0.01

EFFECTS_ON = dict(f_asym=0.15, mu_s=0.1, tau_c=0.003, u_dz=0.3, d=0.013, i_off=0.02, rho=0.003, kappa=1500.0)


@pytest.fixture(scope="module")
def cases(plant):
    base = rest_state(plant, T.Params.nominal(jnp.float64))
    effects = rest_state(plant, T.Params.nominal(jnp.float64, **EFFECTS_ON))
    return {"baseline": base, "all effects": effects}


@pytest.fixture(scope="module")
def references(plant, cases, excitation):
    """diffrax (Kvaerno5, rtol 1e-9) on the 10 s excitation, per case."""
    return {
        name: np.asarray(T.simulate_reference(plant, p, excitation, y0, DT, rtol=1e-9, atol=1e-11).outputs)
        for name, (p, y0) in cases.items()
    }


@pytest.mark.parametrize("case", ["baseline", "all effects"])
def test_fast_integrator_matches_diffrax_on_10s(plant, cases, references, excitation, case):
    """10 s at 100 Hz, 10 substeps (1 kHz): x within 10 um, current within 1 mA."""
    params, y0 = cases[case]
    f = np.asarray(T.simulate(plant, params, excitation, y0, DT, substeps=10).outputs)
    r = references[case]
    assert np.isfinite(r).all()
    x_err = np.abs(f[:, 2] - r[:, 2]).max()
    i_err = np.abs(f[:, 1] - r[:, 1]).max()
    assert x_err <= 10e-6, x_err
    assert i_err <= 1e-3, i_err
    # the motion is not trivial: the twist travels tens of radians
    assert np.ptp(r[:, 0]) > 20.0


def test_five_substeps_keep_the_twist_within_a_fraction_of_a_count(plant, cases, references, excitation):
    """The leapfrog scheme with the mean current: at 5 substeps (2 ms) the twist
    stays within 0.2 encoder counts of diffrax over 10 s, x within 0.1 um."""
    params, y0 = cases["baseline"]
    f = np.asarray(T.simulate(plant, params, excitation, y0, DT, substeps=5).outputs)
    err = np.abs(f - references["baseline"]).max(axis=0)
    count = 2 * np.pi / (64 * 19)
    assert err[0] < 0.2 * count, err
    assert err[2] < 1e-7 and err[1] < 1e-4 and err[3] < 5e-3, err


def test_stable_at_1khz_with_stiff_friction(plant, cases):
    """Guide friction smoothing (v_eps = 1 mm/s) at 1 N and L/R = 30 us: an
    explicit Euler step of 1 ms would blow up; the scheme stays bounded."""
    params, y0 = cases["baseline"]
    params = params.replace(f_c=1.0, c_s=50.0)
    u = np.where(np.arange(500) % 100 < 50, 3.0, -2.0)
    out = np.asarray(T.simulate(plant, params, u, y0, DT, substeps=10).outputs)
    assert np.isfinite(out).all()
    assert np.abs(out[:, 1]).max() < 2.0  # current below stall


def test_numpy_twin_matches_jax(plant, cases, excitation):
    """Same scheme in NumPy: agreement to rounding (no sensor delay there)."""
    params, y0 = cases["all effects"]
    params = params.replace(d=0.0)
    rig = plant.rig
    np_plant = NumpyTSA(
        params.to_dict(),
        n=float(rig.n),
        l0=float(rig.l0),
        m=float(rig.m),
        k_ext=float(rig.k_ext),
        x_ext=float(rig.x_ext),
        g=float(rig.g),
    )
    out_np = np_plant.simulate(excitation[:300], np.asarray(y0), DT, 10)
    out_jax = np.asarray(T.simulate(plant, params, excitation[:300], y0, DT, 10).outputs)
    np.testing.assert_allclose(out_np, out_jax, rtol=1e-9, atol=1e-12)
    # and batched: the same inputs in a (3, N) batch
    batch = np_plant.simulate(np.stack([excitation[:300]] * 3), np.asarray(y0), DT, 10)
    np.testing.assert_allclose(batch[1], out_np, rtol=0, atol=0)
