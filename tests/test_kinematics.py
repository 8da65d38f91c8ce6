"""Kinematics against the seed's closed forms (Jiang 2020, eqs. 1-9)."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import tsa_jax as T


def test_rigid_length_and_contraction_eqs_1_2():
    L, r = 0.5, 8e-4
    theta = np.linspace(0, 300, 7)
    p = np.asarray(T.rigid_length(theta, L, r))
    np.testing.assert_allclose(p**2 + (theta * r) ** 2, L**2, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(T.contraction(theta, L, r)), L - p, rtol=1e-12)
    assert T.contraction(0.0, L, r) == 0.0


def test_transmission_ratio_eq_4_from_helix_geometry():
    """tau = F_z theta r^2 / p: the virtual-work ratio -dp/dtheta of eq. (1)."""
    L, r, theta = 0.5, 8e-4, 120.0
    p = float(T.rigid_length(theta, L, r))
    h = 1e-6
    dp = (float(T.rigid_length(theta + h, L, r)) - float(T.rigid_length(theta - h, L, r))) / (2 * h)
    assert float(T.transmission_ratio(theta, p, r)) == pytest.approx(-dp, rel=1e-8)


def test_plant_reduces_to_rigid_kinematics_when_stiff(rig):
    """With k_s -> infinity the plant's torque/force ratio is eq. (4) and its length eq. (1)."""
    plant = T.TSAPlant(rig)
    params = T.Params.nominal(jnp.float64, k_s=1e9)  # stretch ~ 1e-8 m
    theta = 150.0
    p = plant.equilibrium_length(jnp.float64(theta), 20.0, params)
    assert float(p) == pytest.approx(float(T.rigid_length(theta, 0.5, params.r)), rel=1e-7)
    s = plant.string(theta, 0.0, params.p0 - p, 0.0, params)
    assert float(s.tau_s / s.F_z) == pytest.approx(float(T.transmission_ratio(theta, p, params.r)), rel=1e-7)
    assert float(s.F_z) == pytest.approx(20.0, rel=1e-6)


def test_compliant_length_eq_5_equals_plant_statics(rig):
    """The plant's static length under a pull F equals eq. (5) with the strand
    tension F_i = F l / (n p) at stiffness k."""
    plant = T.TSAPlant(rig)
    params = T.Params.nominal(jnp.float64, k_s=2e4)
    theta, F = 200.0, 30.0
    p = float(plant.equilibrium_length(jnp.float64(theta), F, params))
    l = math.hypot(p, theta * float(params.r))
    F_i = F * l / (2 * p)
    p5 = float(T.compliant_length(theta, 0.5, params.r, F_i, 2e4))
    assert p == pytest.approx(p5, rel=1e-12)


@pytest.mark.parametrize(
    "n,neutral,expected",
    [
        (2, False, 1.0),
        (3, False, 1 / math.sin(math.pi / 3)),
        (6, False, 2.0),
        (2, True, 2.0),
        (3, True, 2.0),
        (6, True, 2.0),
        (8, True, 1 / math.sin(math.pi / 8)),
    ],
)
def test_helix_radius_from_configuration(n, neutral, expected):
    assert T.helix_radius(n, 1.0, neutral) == pytest.approx(expected)


def test_helix_radius_rejects_single_strand():
    with pytest.raises(ValueError, match="at least 2 strands"):
        T.helix_radius(1, 1e-3)


def test_twist_limit_eqs_8_9():
    """At theta_max the helix pitch q = 2 pi p / theta (eq. 9) equals q_min =
    2 n r_s (eq. 8), on the rigid helix of eq. (1)."""
    L0, n, r_s = 0.5, 2, 0.45e-3
    r = T.helix_radius(n, r_s)
    theta_max, p_min = (float(v) for v in T.twist_limit(L0, r, r_s, n))
    assert float(T.rigid_length(theta_max, L0, r)) == pytest.approx(p_min, rel=1e-12)
    assert 2 * math.pi * p_min / theta_max == pytest.approx(2 * n * r_s, rel=1e-12)
    # dimensionally consistent: scaling every length scales p_min, keeps theta_max
    t2, p2 = (float(v) for v in T.twist_limit(2 * L0, 2 * r, 2 * r_s, n))
    assert t2 == pytest.approx(theta_max) and p2 == pytest.approx(2 * p_min)
