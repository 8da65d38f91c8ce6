"""The learned correction: its features beyond the training range, and its
description (a ramp is read by its knee)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification._correction import FeatureLibrary, hinge
from tsa_jax._effects import OMEGA_EPS, V_EPS

X = np.linspace(0.002, 0.03, 200)


def _smooth(y, width=7):
    # the correction's Gaussian bumps round a knee off: so does this
    k = np.exp(-0.5 * (np.arange(-3 * width, 3 * width + 1) / width) ** 2)
    pad = np.pad(y, 3 * width, mode="edge")
    return np.convolve(pad, k / k.sum(), mode="valid")


@pytest.mark.parametrize("side", ["above", "below"])
def test_hinge_finds_the_knee_and_slope_of_a_ramp(side):
    knee, slope = 0.011, -180.0
    h = np.maximum(X - knee, 0) if side == "above" else np.maximum(knee - X, 0)
    rng = np.random.default_rng(0)
    profile = _smooth(0.3 + slope * h) + 0.01 * rng.standard_normal(X.size)
    r = hinge(X, profile)
    assert r is not None and r["side"] == side
    assert r["knee"] == pytest.approx(knee, abs=7e-4)
    assert r["slope"] == pytest.approx(slope, rel=0.08)
    assert r["reach"] == pytest.approx(X[-1] - r["knee"] if side == "above" else r["knee"] - X[0])


def test_a_bump_or_a_constant_is_no_ramp():
    bump = 0.8 * np.exp(-0.5 * ((X - 0.015) / 0.002) ** 2)
    assert hinge(X, bump) is None
    assert hinge(X, np.full_like(X, 0.4)) is None
    # a straight line over the whole range (an extra spring) has no knee
    assert hinge(X, 50.0 * X) is None


def test_the_correction_plot_draws_the_ramp_it_was_read_by(tmp_path):
    import matplotlib.image as mpimg

    from identification._plots_diagnose import plot_correction

    profile = _smooth(0.3 - 180.0 * np.maximum(X - 0.011, 0))
    ramp = hinge(X, profile)
    d = {"grid": X, "profile": profile, "variable": "x", "unit": "N", "active_range": [ramp["knee"], X[-1]], **ramp}
    path = plot_correction(tmp_path, {"groups": {"load_static": d}})
    assert path == tmp_path / "correction.png"
    assert mpimg.imread(path).shape[:2] == (int(2.8 * 110), 8 * 110)


def test_forces_continue_linearly_and_friction_by_its_edge_value_beyond_the_outer_centres():
    """Inside [c_0, c_K-1] the static load force interpolates its weights
    linearly between the centres and the friction is the plain sum of Gaussian
    bumps; beyond, the static part goes on along its outer segment and the
    friction part keeps its edge value (NumPy references: np.interp, and the
    bumps' sum)."""
    lib = FeatureLibrary()
    K = lib.n_centres
    rng = np.random.default_rng(3)
    xc, xw = np.linspace(0.004, 0.02, K), 0.016 / (K - 1)
    a, b = rng.normal(size=K), rng.normal(size=K)
    w = np.concatenate([xc, [xw], np.linspace(0.0, 100.0, K), [100.0 / (K - 1)], a, b, np.zeros(2 * K)])
    bumps = lambda x: np.exp(-0.5 * ((x - xc) / xw) ** 2)  # noqa: E731

    def static(x):  # the linear spline through (c_k, a_k), its end segments extended
        if x > xc[-1]:
            return a[-1] + (a[-1] - a[-2]) / xw * (x - xc[-1])
        if x < xc[0]:
            return a[0] + (a[1] - a[0]) / xw * (x - xc[0])
        return float(np.interp(x, xc, a))

    def reference(x, v):
        return static(x) + float(bumps(np.clip(x, xc[0], xc[-1])) @ b) * np.tanh(v / V_EPS)

    def force(x, v):
        f, _ = lib(jnp.float64(50.0), jnp.float64(0.0), jnp.float64(x), jnp.float64(v), jnp.asarray(w))
        return float(f)

    for v in (-0.01, 0.0, 0.02):
        for x in (*np.linspace(0.004, 0.02, 9), 0.0071, 0.0153):
            assert force(x, v) == pytest.approx(reference(x, v), rel=1e-12, abs=1e-12)
        for x in (0.021, 0.03, 0.05, 0.003, 0.0, -0.01):
            assert force(x, v) == pytest.approx(reference(x, v), rel=1e-10, abs=1e-12)
    # a ramp from a knee on a centre is represented exactly, and its slope goes on
    ramp = np.maximum(xc - xc[3], 0.0) * 300.0
    wr = np.concatenate([w[: 2 * K + 2], ramp, np.zeros(3 * K)])
    for x in (0.013, 0.02, 0.03):
        f = lib(jnp.float64(50.0), jnp.float64(0.0), jnp.float64(x), jnp.float64(0.0), jnp.asarray(wr))[0]
        assert float(f) == pytest.approx(300.0 * (x - xc[3]), rel=1e-10)
    # the slope beyond the edge is the outer segment's, as gradients through x say
    g_out = jax.grad(lambda x: lib(50.0, 0.0, x, 0.0, jnp.asarray(w))[0])(0.025)
    assert float(g_out) == pytest.approx((a[-1] - a[-2]) / xw, rel=1e-10)
    # the shaft's friction too: far above the twist range, its edge value
    d = rng.normal(size=K)
    w2 = np.concatenate([w[: 2 * K + 2], np.zeros(3 * K), d])
    tc, tw = np.linspace(0.0, 100.0, K), 100.0 / (K - 1)
    edge = float(np.exp(-0.5 * ((100.0 - tc) / tw) ** 2) @ d) * np.tanh(2.0 / OMEGA_EPS)
    for theta in (100.0, 150.0, 400.0):
        tau = lib(jnp.float64(theta), jnp.float64(2.0), jnp.float64(0.01), jnp.float64(0.0), jnp.asarray(w2))[1]
        assert float(tau) == pytest.approx(edge, rel=1e-12)
