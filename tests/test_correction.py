"""The learned correction: its features beyond the training range, its
description (a ramp is read by its knee) and the Levenberg-Marquardt steps
that fit it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification._correction import GROUPS, FeatureLibrary, hinge, levenberg_marquardt, recentred
from identification._correction_stage import refit_starts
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


def test_the_correction_plot_draws_the_ramp_it_was_read_by(tmp_path, monkeypatch):
    import matplotlib.image as mpimg

    import identification._plots_diagnose as P

    figs = []
    monkeypatch.setattr(P.plt, "close", figs.append)
    profile = _smooth(0.3 - 180.0 * np.maximum(X - 0.011, 0))
    ramp = hinge(X, profile)
    d = {"grid": X, "profile": profile, "variable": "x", "unit": "N", "active_range": [ramp["knee"], X[-1]], **ramp}
    path = P.plot_correction(tmp_path, {"groups": {"load_static": d}})
    assert path == tmp_path / "correction.png"
    assert mpimg.imread(path).shape[:2] == (int(2.8 * 110), 8 * 110)
    ((ax,),) = [f.axes for f in figs]
    # the dashed ramp: the hinge's own curve, with its knee (mm) in the legend
    (dashed,) = [line for line in ax.lines if line.get_linestyle() == "--"]
    np.testing.assert_allclose(dashed.get_xdata(), 1e3 * X)
    np.testing.assert_allclose(dashed.get_ydata(), P.ramp_curve(X, ramp))
    assert f"ramp, knee {1e3 * ramp['knee']:.1f} mm" in [t.get_text() for t in ax.get_legend().get_texts()]
    assert ramp["knee"] == pytest.approx(0.011, abs=7e-4)


def test_the_correction_plot_draws_friction_as_the_friction_it_adds(tmp_path, monkeypatch):
    """A friction profile enters the balance as +b tanh(speed / eps), so a
    sticky stretch's is negative; drawn, it is the friction added, positive
    (0.7 N on the load, 2 mN m in the drive). A static force is drawn as it
    acts, up."""
    import identification._plots_diagnose as P

    figs = []
    monkeypatch.setattr(P.plt, "close", figs.append)
    inside = (X > 0.01) & (X < 0.016)
    theta = np.linspace(0.0, 200.0, 200)
    groups = {
        "load_friction": {"grid": X, "profile": -0.7 * inside, "variable": "x", "unit": "N"},
        "shaft_friction": {"grid": theta, "profile": -2e-3 * (theta > 100), "variable": "theta", "unit": "N m"},
        "load_static": {"grid": X, "profile": 0.3 * inside, "variable": "x", "unit": "N"},
    }
    for d in groups.values():
        d["active_range"] = None
    P.plot_correction(tmp_path, {"groups": groups})
    (fig,) = figs
    ax_f, ax_t, ax_s = fig.axes
    np.testing.assert_allclose(ax_f.lines[0].get_ydata(), 0.7 * inside)
    np.testing.assert_allclose(ax_t.lines[0].get_ydata(), 2.0 * (theta > 100))
    np.testing.assert_allclose(ax_s.lines[0].get_ydata(), 0.3 * inside)
    assert ax_f.get_ylabel() == "extra friction on the load [N]"
    assert ax_t.get_ylabel() == "extra friction in the drive [mN m]"
    assert ax_s.get_ylabel() == "force on the load, up [N]"


def _weights(lib, values):
    """`w` in the library's order from named values (weights not named: 0)."""
    return jnp.asarray([values.get(name, 0.0) for name in lib.names()])


def _grids(lib, xc, tc):
    """Named centres and widths: the static hats and the friction bumps at
    their counts over [xc] (m) and [tc] (rad)."""
    out = {}
    for prefix, K in (("", lib.n_static), ("f", lib.n_friction)):
        for var, (lo, hi) in (("x", xc), ("t", tc)):
            out |= {f"{prefix}c{var}{k}": c for k, c in enumerate(np.linspace(lo, hi, K))}
            out[f"{prefix}w{var}"] = (hi - lo) / (K - 1)
    return out


def test_forces_continue_linearly_and_friction_by_its_edge_value_beyond_the_outer_centres():
    """Inside [c_0, c_K-1] the static load force interpolates its weights
    linearly between the centres and the friction is the plain sum of Gaussian
    bumps; beyond, the static part goes on along its outer segment and the
    friction part keeps its edge value (NumPy references: np.interp, and the
    bumps' sum). The two bases have their own centres."""
    lib = FeatureLibrary()
    Ks, Kf = lib.n_static, lib.n_friction
    assert Ks != Kf  # so that a layout mixing them up would fail here
    rng = np.random.default_rng(3)
    grids = _grids(lib, (0.004, 0.02), (0.0, 100.0))
    xc, xw = np.linspace(0.004, 0.02, Ks), 0.016 / (Ks - 1)
    fc, fw = np.linspace(0.004, 0.02, Kf), 0.016 / (Kf - 1)
    a, b = rng.normal(size=Ks), rng.normal(size=Kf)
    named = {**grids, **{f"load_static{k}": a[k] for k in range(Ks)}, **{f"load_friction{k}": b[k] for k in range(Kf)}}
    w = _weights(lib, named)
    bumps = lambda x: np.exp(-0.5 * ((x - fc) / fw) ** 2)  # noqa: E731

    def static(x):  # the linear spline through (c_k, a_k), its end segments extended
        if x > xc[-1]:
            return a[-1] + (a[-1] - a[-2]) / xw * (x - xc[-1])
        if x < xc[0]:
            return a[0] + (a[1] - a[0]) / xw * (x - xc[0])
        return float(np.interp(x, xc, a))

    def reference(x, v):
        return static(x) + float(bumps(np.clip(x, fc[0], fc[-1])) @ b) * np.tanh(v / V_EPS)

    def force(x, v, w=w):
        f, _ = lib(jnp.float64(50.0), jnp.float64(0.0), jnp.float64(x), jnp.float64(v), w)
        return float(f)

    for v in (-0.01, 0.0, 0.02):
        for x in (*np.linspace(0.004, 0.02, 9), 0.0071, 0.0153):
            assert force(x, v) == pytest.approx(reference(x, v), rel=1e-12, abs=1e-12)
        for x in (0.021, 0.03, 0.05, 0.003, 0.0, -0.01):
            assert force(x, v) == pytest.approx(reference(x, v), rel=1e-10, abs=1e-12)
    # a ramp from a knee on a centre is represented exactly, and its slope goes on
    ramp = np.maximum(xc - xc[3], 0.0) * 300.0
    wr = _weights(lib, {**grids, **{f"load_static{k}": ramp[k] for k in range(Ks)}})
    for x in (0.013, 0.02, 0.03):
        assert force(x, 0.0, wr) == pytest.approx(300.0 * (x - xc[3]), rel=1e-10)
    # the slope beyond the edge is the outer segment's, as gradients through x say
    g_out = jax.grad(lambda x: lib(50.0, 0.0, x, 0.0, w)[0])(0.025)
    assert float(g_out) == pytest.approx((a[-1] - a[-2]) / xw, rel=1e-10)
    # the shaft's friction too: far above the twist range, its edge value
    d = rng.normal(size=Kf)
    w2 = _weights(lib, {**grids, **{f"shaft_friction{k}": d[k] for k in range(Kf)}})
    tc, tw = np.linspace(0.0, 100.0, Kf), 100.0 / (Kf - 1)
    edge = float(np.exp(-0.5 * ((100.0 - tc) / tw) ** 2) @ d) * np.tanh(2.0 / OMEGA_EPS)
    for theta in (100.0, 150.0, 400.0):
        tau = lib(jnp.float64(theta), jnp.float64(2.0), jnp.float64(0.01), jnp.float64(0.0), w2)[1]
        assert float(tau) == pytest.approx(edge, rel=1e-12)


def _stretch_values(lib, f_c, level, lo, hi, xc=(0.004, 0.02)):
    """Named values whose load friction profile is `level` (N, the profile's
    sign: negative is extra friction) over [lo, hi] and 0 elsewhere, fitted by
    least squares to that step on the bumps' range, beside guide friction f_c."""
    grids = _grids(lib, xc, (0.0, 100.0))
    Kf = lib.n_friction
    fc, fw = np.linspace(*xc, Kf), (xc[1] - xc[0]) / (Kf - 1)
    x = np.linspace(*xc, 400)
    B = np.exp(-0.5 * ((x[:, None] - fc) / fw) ** 2)
    b = np.linalg.lstsq(B, np.where((x > lo) & (x < hi), level, 0.0), rcond=None)[0]
    return {**grids, "f_c": f_c, **{f"load_friction{k}": b[k] for k in range(Kf)}}


def _load_friction(lib, values, x, v):
    """The load's friction as the plant sees it: f_c tanh(v/v_eps) less the
    correction's force (NumPy, from the bumps' sum)."""
    w = _weights(lib, values)
    corr = np.array([float(lib(50.0, 0.0, jnp.float64(xx), jnp.float64(v), w)[0]) for xx in x])
    return values["f_c"] * np.tanh(v / V_EPS) - corr


@pytest.mark.parametrize("shift", [-0.25, 0.2])
def test_recentring_moves_the_profiles_constant_into_guide_friction_and_keeps_the_force(shift):
    """A 0.7 N sticky stretch over a third of the stroke beside 0.3 N of guide
    friction, fitted with a constant split off into the profile (either way):
    recentred, f_c is the guide's friction outside the stretch again, the
    profile's median is zero, and the friction the load meets is unchanged to
    the bumps' ripple (1 % of the constant moved; 4 % at the range's ends)."""
    lib = FeatureLibrary()
    xr = (0.004, 0.02)
    truth = _stretch_values(lib, 0.3, -0.7, 0.009, 0.014)
    split = _stretch_values(lib, 0.3 + shift, 0.0, 0.0, 0.0)
    ones = _stretch_values(lib, 0.0, 1.0, 0.0, 1.0)  # the constant 1 on the bumps' range
    for k in range(lib.n_friction):
        split[f"load_friction{k}"] = truth[f"load_friction{k}"] + shift * ones[f"load_friction{k}"]
    got = recentred(lib, split, "load_friction", xr, (0.0, 100.0))
    # the least-squares step rings outside the stretch: its own median is off zero
    own = -_load_friction(lib, {**truth, "f_c": 0.0}, np.linspace(*xr, 200), 1.0) / np.tanh(1.0 / V_EPS)
    assert got["f_c"] == pytest.approx(0.3 - np.median(own), abs=0.01 * abs(shift))
    assert got["f_c"] == pytest.approx(0.3, abs=0.02)
    x = np.linspace(*xr, 61)
    for v in (-0.02, 0.01):
        before, after = _load_friction(lib, split, x, v), _load_friction(lib, got, x, v)
        np.testing.assert_allclose(after, before, atol=0.04 * abs(shift) * abs(np.tanh(v / V_EPS)) + 1e-12)
    profile = -_load_friction(lib, {**got, "f_c": 0.0}, np.linspace(*xr, 200), 1.0) / np.tanh(1.0 / V_EPS)
    assert abs(np.median(profile)) < 0.01 * abs(shift)  # to the ripple
    assert profile.min() == pytest.approx(-0.7, abs=0.08)  # the stretch is still there
    # the other groups are not touched, nor the centres
    assert {k: v for k, v in got.items() if not k.startswith(("load_friction", "f_c"))} == {
        k: v for k, v in split.items() if not k.startswith(("load_friction", "f_c"))
    }


def test_recentring_keeps_guide_friction_inside_its_bound_and_leaves_groups_without_a_constant():
    """A profile that lowers the friction over most of the stroke by more than
    f_c cannot have all of that moved: f_c stops at its bound. Static groups
    have no constant friction beside them, and shaft friction's is motor
    Coulomb friction, so without tau_c in the values nothing is moved."""
    lib = FeatureLibrary()
    xr = (0.004, 0.02)
    values = _stretch_values(lib, 0.1, 0.4, 0.0, 1.0)  # +0.4 N everywhere: 0.4 N less friction
    got = recentred(lib, values, "load_friction", xr, (0.0, 100.0), lower=1e-4)
    assert got["f_c"] == pytest.approx(1e-4)
    assert got["load_friction0"] != values["load_friction0"]
    for group in ("load_static", "shaft_friction"):
        assert recentred(lib, values, group, xr, (0.0, 100.0)) == values


@pytest.mark.parametrize("x_range", [(0.004, 0.02), (0.01, 0.0103)])
def test_the_held_centres_are_spaced_by_the_width_so_the_force_interpolates_its_weights(x_range):
    """Over a stroke the centres span the range the log visits; over one
    shorter than (K - 1) times the width's floor (0.1 mm) they spread about its
    middle at the floor, so the static force still passes through its weights."""
    from identification._correction import library_specs

    lib = FeatureLibrary()
    K = lib.n_static
    specs, held = library_specs(lib, x_range, (0.0, 100.0))
    assert tuple(s.name for s in specs) == lib.names()
    xc = np.array([held[f"cx{k}"] for k in range(K)])
    xw = held["wx"]
    if x_range[1] - x_range[0] >= 1e-4 * (K - 1):
        np.testing.assert_array_equal(xc, np.linspace(*x_range, K))
    else:
        assert xw == 1e-4
        assert xc.mean() == pytest.approx(np.mean(x_range), abs=1e-15)
    np.testing.assert_allclose(np.diff(xc), xw, rtol=1e-9)
    a = np.random.default_rng(5).normal(size=K)
    w = _weights(lib, {**held, **{f"load_static{k}": a[k] for k in range(K)}})
    f = [float(lib(50.0, 0.0, jnp.float64(c), 0.0, w)[0]) for c in xc]
    np.testing.assert_allclose(f, a, rtol=1e-9, atol=1e-12)


def _plain(lib, theta, omega, x, v, w):
    """The library's force and torque as its docstring writes them, built from
    the K hats and bumps and differentiated by JAX's own rules."""
    from identification._correction import _bumps, _hats

    n = {name: k for k, name in enumerate(lib.names())}
    take = lambda prefix, K: w[n[f"{prefix}0"] : n[f"{prefix}0"] + K]  # noqa: E731
    Ks, Kf = lib.n_static, lib.n_friction
    h_x = _hats(x, take("cx", Ks), w[n["wx"]]) @ take("load_static", Ks)
    g_x = _bumps(x, take("fcx", Kf), w[n["fwx"]]) @ take("load_friction", Kf)
    h_t = _hats(theta, take("ct", Ks), w[n["wt"]]) @ take("shaft_static", Ks)
    g_t = _bumps(theta, take("fct", Kf), w[n["fwt"]]) @ take("shaft_friction", Kf)
    return h_x + g_x * jnp.tanh(v / V_EPS), h_t + g_t * jnp.tanh(omega / OMEGA_EPS)


def test_the_weight_vector_splits_into_the_parts_its_names_give():
    """`FeatureLibrary.split` against the names: each part holds the weights
    named for it, in order, and the parts cover the vector once."""
    lib = FeatureLibrary()
    parts = lib.split(np.array(lib.names(), dtype=object))
    want = ["cx", "wx", "ct", "wt", "fcx", "fwx", "fct", "fwt", *GROUPS]
    assert [len(p) for p in parts] == [
        *(n for K in (lib.n_static, lib.n_friction) for n in (K, 1, K, 1)),
        *(lib.size(g) for g in GROUPS),
    ]
    for prefix, part in zip(want, parts, strict=True):
        named = [prefix] if prefix in ("wx", "wt", "fwx", "fwt") else [f"{prefix}{k}" for k in range(len(part))]
        assert list(part) == named
    assert sum(len(p) for p in parts) == len(lib.names())


@pytest.mark.parametrize("x", [0.0031, 0.0093, 0.0177, 0.026])
def test_the_library_derivatives_match_the_plain_sums_and_central_differences(x):
    """The force and torque (interpolated hats, bumps with a hand-written
    derivative) and their derivatives in the state and in all four groups'
    weights, forward and reverse, against the hats and bumps summed and
    differentiated by JAX, and the state derivatives against central
    differences, in float64; below, inside and above the centres."""
    lib = FeatureLibrary()
    rng = np.random.default_rng(11)
    grids = _grids(lib, (0.004, 0.02), (10.0, 100.0))
    weights = {name: rng.normal() for name in lib.names() if name not in grids}
    w = _weights(lib, {**grids, **weights})
    state = jnp.array([37.3, 0.8, x, -0.004])  # theta, omega, x, v: every tanh off its flat ends

    def both(q, w):
        return jnp.stack(lib(*q, w))

    def plain(q, w):
        return jnp.stack(_plain(lib, *q, w))

    np.testing.assert_allclose(both(state, w), plain(state, w), rtol=1e-12, atol=1e-14)
    wanted = np.array([name in weights for name in lib.names()])
    for jac in (jax.jacfwd, jax.jacrev):
        dq, dw = jac(both, argnums=(0, 1))(state, w)
        rq, rw = jac(plain, argnums=(0, 1))(state, w)
        np.testing.assert_allclose(dq, rq, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(dw[:, wanted], rw[:, wanted], rtol=1e-10, atol=1e-12)
    h = np.array([1e-4, 1e-4, 1e-7, 1e-7])
    fd = np.stack(
        [(both(state + h[k] * np.eye(4)[k], w) - both(state - h[k] * np.eye(4)[k], w)) / (2 * h[k]) for k in range(4)],
        axis=1,
    )
    np.testing.assert_allclose(jax.jacfwd(both)(state, w), fd, rtol=1e-6, atol=1e-9)


def test_the_bump_sum_with_moving_centres_takes_the_full_derivative():
    """`_bump_sum`'s own rule is for held centres; where their tangents are not
    zero it falls back to JAX's, and agrees with the plain sum in every argument."""
    from identification._correction import _bump_sum, _bumps

    c = jnp.linspace(0.0, 1.0, 6)
    coef = jnp.asarray(np.random.default_rng(2).normal(size=6))
    args = (jnp.float64(0.37), c, jnp.float64(0.2), coef)
    plain = lambda s, c, wd, a: jnp.sum(_bumps(s, c, wd) * a)  # noqa: E731
    for got, want in zip(
        jax.jacfwd(_bump_sum, argnums=(0, 1, 2, 3))(*args),
        jax.jacfwd(plain, argnums=(0, 1, 2, 3))(*args),
        strict=True,
    ):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def _lm(f, z0, **kw):
    """`levenberg_marquardt` on `f` from `z0`, the Jacobian by central
    differences; returns the point, its sum of squares and the steps' sums."""

    def jac(z, h=1e-7):
        return np.stack([(f(z + h * e) - f(z - h * e)) / (2 * h) for e in np.eye(z.size)], axis=1)

    steps = []
    z, ssq = levenberg_marquardt(
        lambda z: (f(z), jac(z)),
        lambda z: float(f(z) @ f(z)),
        np.array(z0, float),
        np.arange(len(z0)),
        (f(np.asarray(z0, float)), jac(np.asarray(z0, float))),
        report=lambda it, q: steps.append(q),
        **kw,
    )
    return z, ssq, steps


def test_a_step_the_damping_shortened_does_not_end_the_fit():
    # From deep in the exponential's flat tail the Gauss-Newton step is some
    # e^10 / 2 long: the first step that lowers the sum of squares is taken at
    # lam = 1e4 (the eighth try) and gains 0.07 %, under rtol. Counting that as
    # settled (cable 1 of blind run 13) left the fit at its start.
    f = lambda z: np.array([z[0] - 1.0, 3.0 * (np.exp(2.0 * z[1]) - 1.0)])  # noqa: E731
    with np.errstate(over="ignore"):  # the undamped trial steps overflow the exponential
        z, ssq, steps = _lm(f, [0.0, -5.0], max_iter=6, rtol=1e-3)
    start = float(f(np.array([0.0, -5.0])) @ f(np.array([0.0, -5.0])))
    assert 1.0 - steps[0] / start < 1e-3
    assert len(steps) == 6
    assert ssq < 1e-3 * start
    assert z[0] == pytest.approx(1.0, abs=0.05) and abs(z[1]) < 0.01


def test_an_undamped_step_that_gains_under_rtol_ends_the_fit():
    # linear: the first step is the minimum, the second gains nothing
    A = np.array([[1.0, 2.0], [0.5, -1.0], [3.0, 0.2]])
    b = np.array([1.0, 2.0, -1.0])
    f = lambda z: A @ z - b  # noqa: E731
    z, ssq, steps = _lm(f, [4.0, -3.0], max_iter=6, rtol=1e-3)
    best = np.linalg.lstsq(A, b, rcond=None)[0]
    assert len(steps) == 2
    np.testing.assert_allclose(z, best, atol=1e-5)
    assert ssq == pytest.approx(float(np.sum((A @ best - b) ** 2)), rel=1e-8)


@pytest.mark.parametrize(
    "ssqs, gains, want",
    [
        # the right group second on training and first on validation (blind run 9)
        ([12341, 13000, 12196, 12500], [0.014, -0.1, -0.2, -0.3], [2, 2, 0]),
        # the right group best on training, worst on validation (the test cable, float32)
        ([4462, 5962, 5800, 5683], [-0.99, -0.24, -0.17, -0.16], [0, 0, 3]),
        # second on training, worst on validation: only the second best fit finds it
        ([4462, 5962, 4000, 5683], [-0.99, -0.24, -0.09, -0.16], [2, 2, 0]),
        # a third group best on validation is refitted as well
        ([4462, 5962, 4000, 5683], [-0.99, -0.24, -0.09, 0.02], [2, 2, 0, 3]),
    ],
)
def test_the_best_two_held_fits_and_the_best_prediction_are_refitted(ssqs, gains, want):
    starts = refit_starts(np.array(ssqs), gains)
    assert [k for k, _ in starts] == want
    assert [tag for _, tag in starts] == ["", " from zero"] + [""] * (len(want) - 2)
