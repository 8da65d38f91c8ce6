"""The vector field and its catalogue effects: nesting and the sign and place of
each effect, as the equations of DESIGN.md section 3.1 say."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import THETA0, rest_state

import tsa_jax as T

DT = 0.01
ALL = frozenset(T.EFFECT_NAMES)


@eqx.filter_jit
def _sim(plant, params, u, y0):
    return T.simulate(plant, params, u, y0, DT, 10).outputs


@pytest.fixture(scope="module")
def base(plant):
    return rest_state(plant, T.Params.nominal(jnp.float64))


_NESTING_SCRIPT = """
import json, sys
sys.path.insert(0, {tests!r})
import conftest, jax.numpy as jnp, numpy as np, equinox as eqx, tsa_jax as T
rig = T.Rig.make(n=2, l0=0.5, m=0.5, k_ext=300.0, x_ext=-0.03, dtype=jnp.float64)
plant = T.TSAPlant(rig)
params, y0 = conftest.rest_state(plant, T.Params.nominal(jnp.float64))
u = np.asarray({u!r})
sim = eqx.filter_jit(lambda pl, p: T.simulate(pl, p, u, y0, 0.01, 10).outputs)
full = np.asarray(sim(plant, params))
same = lambda terms: bool(np.array_equal(full, np.asarray(sim(T.TSAPlant(rig, terms=terms), params))))
out = {{e: same(frozenset(T.EFFECT_NAMES) - {{e}}) for e in T.EFFECT_NAMES}}
out["all"] = same(frozenset())
print(json.dumps(out))
"""


def test_effects_at_zero_are_the_baseline_bit_for_bit(excitation):
    """With its parameter at zero, each compiled term changes nothing: the outputs
    equal those of the plant compiled without that term, bit for bit.

    XLA contracts a*b + c into fused multiply-adds where the expression shape
    allows, and removing a term changes the shape, hence the last bit of a sum
    elsewhere; that is the compiler's rounding, not the term's. So this runs in a
    process whose XLA may not use FMA instructions (`--xla_cpu_max_isa=SSE4_2`);
    the in-process test below bounds the difference with FMA.
    """
    import json
    import os
    import pathlib
    import subprocess
    import sys

    tests = str(pathlib.Path(__file__).parent)
    code = _NESTING_SCRIPT.format(tests=tests, u=excitation[:400].tolist())
    env = dict(os.environ, XLA_FLAGS="--xla_cpu_max_isa=SSE4_2", JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    equal = json.loads(res.stdout.strip().splitlines()[-1])
    assert equal == {e: True for e in (*T.EFFECT_NAMES, "all")}


@pytest.mark.parametrize("effect", T.EFFECT_NAMES)
def test_effect_at_zero_matches_baseline_to_rounding(plant, base, excitation, effect):
    params, y0 = base
    without = T.TSAPlant(plant.rig, terms=ALL - {effect})
    a = np.asarray(_sim(plant, params, excitation, y0))
    b = np.asarray(_sim(without, params, excitation, y0))
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)


def _step_response(plant, params, y0, volts, n=50):
    """Twist after n samples of a constant voltage added to the holding voltage."""
    u_hold = float(params.R * y0[2])
    out = _sim(plant, params, jnp.full((n,), u_hold + volts), y0)
    return np.asarray(out)


def test_asymmetric_friction_adds_downward_force_only_in_motion(plant, base, excitation):
    """f_up max(tanh, 0) + f_down min(tanh, 0) = f_c tanh + f_asym |tanh|: rising
    or falling, the string pulls f_asym |tanh(v / v_eps)| more; at rest, nothing."""
    params, y0 = base
    f_asym = 0.2
    a = T.simulate(plant, params, excitation, y0, DT, 10)
    b = T.simulate(plant, params.replace(f_asym=f_asym), excitation, y0, DT, 10)
    v = np.asarray(a.states[:, 4])
    t_v = np.tanh(v / 1e-3)
    df = np.asarray(b.outputs[:, 3] - a.outputs[:, 3])
    moving = np.abs(t_v) > 0.6
    up, down = moving & (v > 0), moving & (v < 0)
    assert up.sum() > 50 and down.sum() > 50
    for where in (up, down):
        ratio = df[where] / np.abs(t_v[where])
        assert np.median(ratio) == pytest.approx(f_asym, rel=0.03)
    assert df[0] == 0.0  # at rest


@pytest.mark.parametrize("effect,value", [("strand_friction", {"mu_s": 0.3}), ("motor_coulomb", {"tau_c": 0.004})])
def test_shaft_friction_slows_twisting_and_untwisting(plant, base, effect, value):
    """Strand friction, tau_s (1 + mu_s tanh(omega/omega_eps)), and motor Coulomb
    friction, tau_c tanh(omega/omega_eps), oppose the shaft's motion."""
    params, y0 = base
    fric = params.replace(**value)
    for volts, sign in ((+2.0, +1), (-2.0, -1)):
        th_b = _step_response(plant, params, y0, volts)[-1, 0] - THETA0
        th_f = _step_response(plant, fric, y0, volts)[-1, 0] - THETA0
        assert sign * th_b > 1.0  # it moved
        assert sign * th_f < sign * th_b  # and friction made it move less


def test_strand_friction_scales_with_string_torque(plant, base):
    """The extra torque is mu_s tanh(omega/omega_eps) tau_s: check it in the vector field."""
    params, y0 = base
    y = y0.at[1].set(3.0)
    mu = 0.2
    a = plant.vector_field(y, 1.0, params)
    b = plant.vector_field(y, 1.0, params.replace(mu_s=mu))
    tau_s = plant.string(y[0], y[1], y[3], y[4], params).tau_s
    expected = -mu * math.tanh(3.0 / 0.5) * tau_s / params.J
    assert float(b[1] - a[1]) == pytest.approx(float(expected), rel=1e-9)


@pytest.mark.parametrize("volts", [3.0, -3.0])
def test_deadzone_removes_u_dz_from_the_armature_voltage(plant, base, volts):
    """sign(u) max(|u| - u_dz, 0): the first-sample current drops by u_dz / R in
    the direction of u (the shaft has not moved yet)."""
    params, y0 = base
    u_dz = 0.8
    a = _step_response(plant, params, y0, volts, n=3)
    b = _step_response(plant, params.replace(u_dz=u_dz), y0, volts, n=3)
    u = float(params.R * y0[2]) + volts
    di = b[1, 1] - a[1, 1]
    assert np.sign(di) == -np.sign(u)
    assert abs(di) == pytest.approx(u_dz / float(params.R), rel=0.05)


def test_deadzone_blocks_small_voltages(plant, base):
    params, y0 = base
    u = jnp.full((30,), 0.5)
    out = np.asarray(_sim(plant, params.replace(u_dz=0.6), u, y0))
    # motor sees 0 V: no current is driven beyond the back-EMF loop
    assert np.all(np.abs(out[1:, 1]) < 0.02)


def test_sensor_delay_shifts_x_and_f_only(plant, base, excitation):
    params, y0 = base
    a = np.asarray(_sim(plant, params, excitation, y0))
    b = np.asarray(_sim(plant, params.replace(d=2 * DT), excitation, y0))  # two samples
    np.testing.assert_array_equal(a[:, :2], b[:, :2])  # theta and i untouched
    np.testing.assert_allclose(b[2:, 2:], a[:-2, 2:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b[:2, 2:], a[[0, 0], 2:], rtol=0, atol=1e-12)  # at rest before t0
    # a fractional delay lies between its neighbours (monotone stretches of x)
    c = np.asarray(_sim(plant, params.replace(d=1.5 * DT), excitation, y0))
    lo, hi = np.minimum(a[:-2, 2], a[1:-1, 2]), np.maximum(a[:-2, 2], a[1:-1, 2])
    inside = (c[2:, 2] >= lo - 1e-7) & (c[2:, 2] <= hi + 1e-7)
    assert inside.mean() > 0.97


def test_current_offset_adds_to_the_current_channel_only(plant, base, excitation):
    params, y0 = base
    a = np.asarray(_sim(plant, params, excitation, y0))
    b = np.asarray(_sim(plant, params.replace(i_off=0.05), excitation, y0))
    np.testing.assert_allclose(b[:, 1] - a[:, 1], 0.05, rtol=1e-12)
    np.testing.assert_array_equal(b[:, [0, 2, 3]], a[:, [0, 2, 3]])


def test_radius_growth_raises_tension_more_at_high_twist(plant, base):
    """r(theta) = r (1 + rho theta / 2 pi): at a fixed state the helix is longer,
    so the tension rises, and the relative growth rho theta / 2 pi grows with twist."""
    params, _ = base
    rho = 0.003
    dF = []
    for theta in (40.0, 120.0):
        p_eq = plant.equilibrium_length(jnp.float64(theta), 10.0, params)
        x = params.p0 - p_eq
        f0 = plant.string(theta, 0.0, x, 0.0, params).F_z
        f1 = plant.string(theta, 0.0, x, 0.0, params.replace(rho=rho)).F_z
        assert float(f0) == pytest.approx(10.0, rel=1e-9)
        dF.append(float(f1 - f0))
    assert 0 < dF[0] < dF[1]


def test_nonlinear_stiffness_multiplies_the_spring_force(plant, base):
    """k_s delta becomes k_s delta (1 + kappa delta); at rest T scales by 1 + kappa delta."""
    params, y0 = base
    s0 = plant.string(y0[0], 0.0, 0.0, 0.0, params)
    s1 = plant.string(y0[0], 0.0, 0.0, 0.0, params.replace(kappa=2000.0))
    assert float(s1.T / s0.T) == pytest.approx(1.0 + 2000.0 * float(s0.delta), rel=1e-12)
    assert float(s0.delta) > 0


def test_slack_string_carries_nothing(plant, base):
    params, _ = base
    s = plant.string(0.0, 0.0, params.p0 - 0.4, 0.0, params)  # shorter than l0
    assert float(s.T) == 0.0 and float(s.F_z) == 0.0 and float(s.tau_s) == 0.0


def test_vmap_over_parameter_sets_matches_loop(plant, base, excitation):
    params, y0 = base
    k_s = jnp.array([3e4, 4e4, 6e4])
    batch = jax.vmap(lambda k: T.simulate(plant, params.replace(k_s=k), excitation[:200], y0, DT, 10).outputs)(k_s)
    for j, k in enumerate(k_s):
        single = _sim(plant, params.replace(k_s=k), excitation[:200], y0)
        np.testing.assert_allclose(np.asarray(batch[j]), np.asarray(single), rtol=1e-12, atol=1e-12)


def test_float32_is_the_default_and_stays_close(rig, base, excitation):
    params64, y0 = base
    with jax.enable_x64(False):
        rig32 = rig.astype(jnp.float32)
        p32 = params64.astype(jnp.float32)
        out32 = T.simulate(T.TSAPlant(rig32), p32, excitation, y0.astype(jnp.float32), DT, 10).outputs
        assert out32.dtype == jnp.float32
        assert T.Params.nominal().R.dtype == jnp.float32
    out64 = _sim(T.TSAPlant(rig), params64, excitation, y0)
    err = np.abs(np.asarray(out32, float) - np.asarray(out64))
    assert err[:, 2].max() < 5e-6  # x [m]
    assert err[:, 3].max() < 0.05  # f [N]
