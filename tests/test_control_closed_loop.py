"""Closed-loop behaviour of the JAX controllers on the seed's section-5 rig
(`tsa_jax.control.scenario.seed_case`), float64, 100 Hz control."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from tsa_jax.control import design as D
from tsa_jax.control import from_document, references, simulate
from tsa_jax.control import scenario as S
from tsa_jax.control.closed_loop import evaluate_jit

RATE = 100.0


def _run(kind, sc, model, sigma, gains=None, record=False):
    doc = D.design(
        kind,
        model,
        sc.rig,
        sc.ref,
        RATE,
        gains=gains,
        theta_rest=float(sc.y0[0]),
        max_rev=S.SEED_MAX_REV,
        default_sigma=sigma,
    )
    ctrl = from_document(doc, jnp.float64)
    args = (
        ctrl,
        sc.plant,
        sc.params,
        sc.y0,
        jnp.asarray(sc.ref),
        sc.dt,
        sc.substeps,
        jnp.asarray(sc.quanta),
        jnp.asarray(sc.noise),
    )
    if record:
        return simulate(*args, limits=sc.limits), doc
    return evaluate_jit(*args, limits=sc.limits)


def test_exact_parameters_no_disturbance_error_tends_to_zero():
    """Model = plant, ideal sensors, no catalogue effect: after a 20 mm move the
    corrected ARC's error decays towards zero (and keeps decaying)."""
    t = np.arange(int(12 * RATE)) / RATE
    v = 0.02 / 1.5
    ref = references.velocity_profile(t, [(1.5, 0.0, v), (1.5, v, 0.0), (9.0, 0.0, 0.0)], periodic=False)
    sc, _, _ = S.seed_case("nominal", "sine", RATE, 1)
    sc = dataclasses.replace(sc, ref=ref, noise=np.zeros((len(t), 4)), quanta=np.zeros(4))
    (cl, m), _ = _run("arc", sc, dict(sc.values), 0.1, record=True)
    e = np.abs(np.asarray(cl.y)[:, 3] - ref[:, 0])
    windows = e.reshape(12, int(RATE)).max(axis=1)
    assert windows[:3].max() > 5e-6  # the move does leave an error to remove
    assert windows[-1] < 1e-6
    assert windows[-1] < 0.05 * windows[:3].max()
    assert np.all(np.diff(windows[4:]) < 0)  # monotone decay once the move has ended


@pytest.fixture(scope="module")
def cases():
    """Seed sinusoid (one period): nominal, +-30 % mixed model error, and the
    concealed asymmetric + strand friction."""
    out = {}
    for case in ("nominal", "params_mixed_30", "concealed_effects"):
        sc, model, sigma = S.seed_case(case, "sine", RATE, periods=1)
        out[case] = {kind: _run(kind, sc, model, sigma) for kind in ("arc", "arc_seed", "lqr")}
    return out


def test_corrected_arc_beats_seed_faithful_arc_and_lqr(cases):
    for case, m in cases.items():
        arc, seed, lqr = (float(m[k].max_err) for k in ("arc", "arc_seed", "lqr"))
        assert arc < lqr and arc < seed, (case, arc, seed, lqr)
        assert arc <= 2e-3, case  # the seed's rig result, with the seed's gains


def test_lqr_degrades_where_the_arc_holds(cases):
    nominal, perturbed = cases["nominal"], cases["params_mixed_30"]
    assert float(perturbed["lqr"].max_err) > 2.0 * float(nominal["lqr"].max_err)
    assert float(perturbed["arc"].max_err) <= 2e-3


def test_twist_stays_in_the_safe_range(cases):
    sc, _, _ = S.seed_case("nominal", "sine", RATE, 1)
    for m in cases.values():
        for kind in ("arc", "lqr"):
            assert sc.limits[1] <= float(m[kind].theta_min) and float(m[kind].theta_max) <= sc.limits[2]


def test_estimates_stay_inside_their_bounds_in_closed_loop():
    """Fast adaptation on a wrong model: the projection still holds every
    estimate of both steps inside its box at every sample, and some hit it."""
    sc, model, sigma = S.seed_case("params_plus_30", "sine", RATE, periods=1)
    (cl, m), doc = _run("arc", sc, model, sigma, gains={"gamma": 50.0, "gamma1": 5.0}, record=True)
    assert np.isfinite(float(m.max_err))
    hit = False
    for field in ("a", "a2"):
        est = np.stack([np.asarray(a) for a in getattr(cl.ctrl, field)], axis=-1)
        keys = [k for k in doc["bounds"] if (k in ("R", "K_b", "L_a")) == (field == "a2")]
        lo = np.array([doc["bounds"][k][0] for k in keys])
        hi = np.array([doc["bounds"][k][1] for k in keys])
        assert np.all(est >= lo) and np.all(est <= hi)
        hit |= bool(np.any(np.isclose(est, lo, rtol=1e-12, atol=0) | np.isclose(est, hi, rtol=1e-12, atol=0)))
    assert hit  # the test exercises the bounds
