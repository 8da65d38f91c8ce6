"""Building blocks of the control laws, against closed forms and independent
references: Yao's projection, the ARC robust term's two conditions, the
alpha-beta filter, the string's static length, the discrete LQR, the K_tau fit,
and controller documents."""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tsa_jax as T
from tsa_jax.control import design as D
from tsa_jax.control import lqr, references
from tsa_jax.control._ops import JAX_OPS
from tsa_jax.control.scenario import example_rig
from tsa_jax.hil import _law_arc
from tsa_jax.hil._law_common import (
    alpha_beta,
    alpha_beta_gains,
    project,
    robust_bound,
    robust_term,
    static_length,
)
from tsa_jax.hil._law_ops import FLOAT_OPS
from tsa_jax.hil.controllers import ControllerFileError, load_controller

# XLA flushes subnormals to zero; the laws never see them
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, allow_subnormal=False)
real = lambda a, b: st.floats(a, b, allow_subnormal=False)  # noqa: E731


@st.composite
def boxes(draw, n):
    lo = [draw(real(-1e3, 1e3)) for _ in range(n)]
    width = [draw(real(0.0, 1e3)) for _ in range(n)]
    hi = [a + w for a, w in zip(lo, width, strict=True)]
    frac = [draw(real(0.0, 1.0)) for _ in range(n)]
    est = [a + f * w for a, f, w in zip(lo, frac, width, strict=True)]
    return tuple(lo), tuple(hi), tuple(est)


@settings(max_examples=300, deadline=None)
@given(box=boxes(7), rate=st.lists(finite, min_size=7, max_size=7), dt=real(1e-4, 0.1))
def test_projection_keeps_estimates_in_bounds(box, rate, dt):
    """Whatever the adaptation rate, every estimate stays in [lo, hi]; an
    interior step that does not reach a bound is the plain Euler step; at a
    bound, an outward rate leaves the estimate where it is."""
    lo, hi, est = box
    for o in (FLOAT_OPS, JAX_OPS):
        new = [float(v) for v in project(o, est, tuple(rate), lo, hi, dt)]
        for e, r, a, b, n in zip(est, rate, lo, hi, new, strict=True):
            assert a <= n <= b
            if a < e + dt * r < b and a < e < b:
                assert n == pytest.approx(e + dt * r, rel=1e-12, abs=1e-9)
            if (e >= b and r > 0) or (e <= a and r < 0):
                assert n == pytest.approx(e, rel=1e-12, abs=1e-12)


@settings(max_examples=500, deadline=None)
@given(
    box=boxes(7),
    truth=st.lists(real(0.0, 1.0), min_size=7, max_size=7),
    W=st.lists(real(-1e3, 1e3), min_size=7, max_size=7),
    z=real(-10.0, 10.0),
    eps=real(1e-4, 10.0),
    delta=real(0.0, 5.0),
    dfrac=real(-1.0, 1.0),
)
def test_robust_term_satisfies_both_arc_conditions(box, truth, W, z, eps, delta, dfrac):
    """I_s2 = h^2 Z/(4 eps), h = sum |W_k| (hi_k - lo_k) + delta: for every true
    parameter and estimate in the box and every |Delta| <= delta,
    (1) Z (W theta_tilde + Delta - I_s2) <= eps and (2) Z I_s2 >= 0."""
    lo, hi, est = box
    theta = [a + t * (b - a) for a, b, t in zip(lo, hi, truth, strict=True)]
    tilde = sum(w * (t - e) for w, t, e in zip(W, theta, est, strict=True))
    h = robust_bound(FLOAT_OPS, W, [b - a for a, b in zip(lo, hi, strict=True)], delta)
    I_s2 = robust_term(h, z, eps)
    assert z * (tilde + dfrac * delta - I_s2) <= eps * (1 + 1e-9) + 1e-12
    assert z * I_s2 >= 0.0


def test_seed_robust_term_fails_condition_1_where_the_corrected_one_holds():
    """The printed robust term (W theta_m)^2 Z / eps (seed eq. 41) vanishes when
    the regressor's entries cancel against the ranges, so condition (1) fails
    for a large enough Z (the review's point 5); the corrected term holds."""
    W, lo, hi = (1.0, -1.0), (0.0, 0.0), (1.0, 1.0)
    est, theta, z, eps = (0.0, 1.0), (1.0, 0.0), 1.0, 0.01
    tilde = sum(w * (t - e) for w, t, e in zip(W, theta, est, strict=True))  # = 2
    w_theta_m = sum(w * (b - a) for w, a, b in zip(W, lo, hi, strict=True))  # = 0
    seed_term = z * w_theta_m**2 / eps
    assert z * (tilde - seed_term) > eps
    corrected = robust_term(robust_bound(FLOAT_OPS, W, (1.0, 1.0), 0.0), z, eps)
    assert z * (tilde - corrected) <= eps


def test_alpha_beta_tracks_a_ramp_without_velocity_error():
    """A critically damped alpha-beta filter is type 2: on a ramp its velocity
    converges to the slope and its position to the ramp."""
    dt, v = 0.01, 0.37
    a, b = alpha_beta_gains(30.0, dt)
    s = math.exp(-30.0 * dt)
    assert (a, b) == pytest.approx((1 - s * s, (1 - s) ** 2))
    pos, vel = 0.0, 0.0
    for k in range(1, 400):
        pos, vel = alpha_beta(pos, vel, v * k * dt, a, b, dt)
    assert vel == pytest.approx(v, rel=1e-9)
    assert pos == pytest.approx(v * 399 * dt, rel=1e-9)


def test_static_length_matches_the_plant_equilibrium(rig):
    plant = T.TSAPlant(rig)
    params = T.Params.nominal(jnp.float64)
    for theta, F in ((31.4, 14.0), (150.0, 40.0), (220.0, 5.0)):
        ref = float(plant.equilibrium_length(jnp.float64(theta), F, params))
        got = static_length(FLOAT_OPS, theta, F, float(params.r), float(params.k_s), 2.0, 0.5)
        assert got == pytest.approx(ref, rel=1e-12)


def test_dare_matches_scipy_and_stabilises():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    A, B = lqr.discrete_model(np.float64(0.01), 0.01)
    Q, R = np.diag([1e6, 1e6, 1e4]), np.array([[1.0]])
    P = lqr.dare(A, B, Q, R)
    ref = scipy_linalg.solve_discrete_are(A, B, Q, R)
    np.testing.assert_allclose(P, ref, rtol=1e-8)
    K, _ = lqr.gains(A, B, Q, R)
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1.0
    k_i, k_p, k_d = lqr.design(3e-4, 0.1186, 3.6e-4, 9.7, 0.01)
    assert min(k_i, k_p, k_d) > 0


def test_discrete_model_is_the_exact_zero_order_hold():
    """Against the matrix exponential of the augmented system (scipy)."""
    scipy_linalg = pytest.importorskip("scipy.linalg")
    b0, dt = 0.02, 0.01
    Ac = np.array([[0, 1, 0], [0, 0, 1], [0, 0, 0]], float)
    Bc = np.array([[0], [0], [b0]])
    M = scipy_linalg.expm(np.block([[Ac, Bc], [np.zeros((1, 4))]]) * dt)
    A, B = lqr.discrete_model(np.float64(b0), dt)
    np.testing.assert_allclose(A, M[:3, :3], atol=1e-14)
    np.testing.assert_allclose(B, M[:3, 3:], atol=1e-14)


def test_k_tau_fit_recovers_an_exponential():
    x = np.linspace(0.0, 0.06, 200)
    h = 5e-4 - 4e-4 * np.exp(-40.0 * x)
    fit = D.fit_k_tau(x, h)
    assert fit["rms_error_m"] < 1e-3 * fit["rms_h_m"]
    assert (fit["alpha"], fit["beta"], fit["gamma"]) == pytest.approx((5e-4, -4e-4, 40.0), rel=0.02)


@pytest.fixture(scope="module")
def example_doc():
    values = json.load(open("examples/truth/example.truth.json"))["truth"]["values"]
    ref = references.sine(np.arange(1200) * 0.01, 0.009, 12.0)
    return {k: D.design(k, values, example_rig(), ref, 100.0) for k in ("arc", "arc_seed", "lqr")}


def test_design_documents_are_valid(example_doc):
    for kind, doc in example_doc.items():
        ctrl = load_controller(doc)
        assert ctrl.kind == kind and ctrl.rate_hz == 100.0
        assert set(ctrl.limits) == {"supply_v", "theta_min_rad", "theta_max_rad", "f_max_N", "i_max_A"}
        for name, (lo, hi) in doc["bounds"].items():
            assert lo <= doc["initial"][name] <= hi
    arc = example_doc["arc"]
    # the true inverse transmission scale 1/K_t and J/K_t lie inside their bounds
    assert arc["bounds"]["c_tau/K_t"][0] < 1 / 0.1186 < arc["bounds"]["c_tau/K_t"][1]
    assert arc["bounds"]["J/K_t"][0] < 3.6e-4 / 0.1186 < arc["bounds"]["J/K_t"][1]
    assert set(arc["bounds"]) == set(_law_arc.PARAMS + _law_arc.PARAMS2)


def test_controller_file_errors(example_doc, tmp_path):
    with pytest.raises(ControllerFileError, match="file not found"):
        load_controller(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ControllerFileError, match="not valid JSON"):
        load_controller(bad)
    doc = json.loads(json.dumps(example_doc["arc"]))
    for mutate, message in (
        (lambda d: d.update(schema="x"), "schema"),
        (lambda d: d.update(kind="pid"), "kind"),
        (lambda d: d["gains"].pop("K"), "gains.K"),
        (lambda d: d["limits"].pop("supply_v"), "limits.supply_v"),
        (lambda d: d["initial"].update({"R": 1e3}), "outside its bounds"),
        (lambda d: d["bounds"].update({"R": [2.0, 1.0]}), "lower > upper"),
    ):
        d = json.loads(json.dumps(doc))
        mutate(d)
        with pytest.raises(ControllerFileError, match=message):
            load_controller(d)
