"""Twisted-string geometry: the seed's closed forms (Jiang 2020, eqs. 1-9).

`theta` [rad] is the twist at the output shaft, `r` [m] the helix radius, `L`
[m] the (strand) length, `p` [m] the axial length of the string.
"""

from __future__ import annotations

import math

import jax.numpy as jnp


def helix_radius(n_strands: int, strand_radius: float, neutral_strand: bool = False) -> float:
    """Helix radius [m] of a string of `n_strands` strands of radius `strand_radius`.

    Without a neutral strand the strand centres sit on a circle of radius
    `r_c / sin(pi / n)` for n >= 3 and `r_c` for n = 2; a neutral (core) strand of
    the same radius pushes them out to `r_s + r_c` (seed, section 3), or further
    when more strands than fit around the core (n > 6) keep touching each other.
    """
    if n_strands < 2:
        raise ValueError(f"a twisted string needs at least 2 strands, got {n_strands}")
    touching = strand_radius if n_strands == 2 else strand_radius / math.sin(math.pi / n_strands)
    if not neutral_strand:
        return touching
    return max(2.0 * strand_radius, touching)


def rigid_length(theta, L, r):
    """Axial length of an inextensible string, eq. (1): p = sqrt(L^2 - theta^2 r^2)."""
    return jnp.sqrt(L**2 - (theta * r) ** 2)


def contraction(theta, L, r):
    """Contraction from the untwisted state, eq. (2): dp = L - sqrt(L^2 - theta^2 r^2)."""
    return L - rigid_length(theta, L, r)


def transmission_ratio(theta, p, r):
    """Torque over axial force [m], eq. (4): h = tau / F_z = theta r^2 / p."""
    return theta * r**2 / p


def compliant_length(theta, L0, r, F_i, k):
    """Axial length with strands stretched by tension `F_i` [N] at stiffness `k`
    [N/m] (eq. 5): p = sqrt(L0^2 (1 + F_i / (L0 k))^2 - theta^2 r^2)."""
    return jnp.sqrt((L0 * (1.0 + F_i / (L0 * k))) ** 2 - (theta * r) ** 2)


def twist_limit(L0, r, strand_radius, n_strands):
    """Maximum twist [rad] and minimum axial length [m] of an unloaded string.

    The helix pitch `q` is at least `q_min = 2 n r_s` (eq. 8, strands packed tight)
    and `2 pi p = q theta` (eq. 9). With `p = sqrt(L0^2 - theta^2 r^2)` (eq. 1):

        theta_max = L0 / sqrt(r^2 + (n r_s / pi)^2)
        p_min     = q_min theta_max / (2 pi) = L0 / sqrt(1 + (pi r / (n r_s))^2)

    The seed's eq. (10) prints `r_s n^2` where `(n r_s)^2` is meant; as printed it
    is dimensionally inconsistent.
    """
    a = n_strands * strand_radius / math.pi
    theta_max = L0 / jnp.sqrt(r**2 + a**2)
    p_min = L0 / jnp.sqrt(1.0 + (r / a) ** 2)
    return theta_max, p_min
