"""Physical parameters of the TSA rig: names, units, nominal values, bounds.

Everything is in SI units and referred to the motor's output shaft. `Params`
holds the identifiable quantities (baseline and catalogue effects) as array
leaves, so a batch of parameter sets is a `Params` whose leaves have a leading
axis; `Rig` holds what a log's sidecar states (string geometry, load).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array


class ParamSpec(NamedTuple):
    """Metadata of one parameter.

    `transform` names the reparametrisation a fit should use: "log" for strictly
    positive quantities, "linear" for signed or zero-reachable ones (the bounds
    then hold by projection), "logit" for a quantity confined to (lower, upper).
    `scale` is a typical magnitude, used to normalise linear coordinates.
    """

    name: str
    unit: str
    nominal: float
    lower: float
    upper: float
    transform: str
    scale: float
    effect: str | None
    doc: str


_B = None  # baseline marker, for the table's readability
PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("R", "ohm", 9.7, 0.5, 100.0, "log", 9.7, _B, "armature resistance"),
    ParamSpec("L_a", "H", 3e-4, 1e-6, 0.1, "log", 3e-4, _B, "armature inductance"),
    ParamSpec("K_t", "N m/A", 0.1186, 1e-3, 10.0, "log", 0.1186, _B, "torque constant"),
    ParamSpec("K_b", "V s/rad", 0.0611, 1e-3, 10.0, "log", 0.0611, _B, "back-EMF constant"),
    ParamSpec("J", "kg m^2", 3.6e-4, 1e-7, 0.1, "log", 3.6e-4, _B, "shaft inertia"),
    ParamSpec("b", "N m s/rad", 2e-4, 1e-7, 0.1, "log", 2e-4, _B, "shaft viscous friction"),
    ParamSpec("r", "m", 8e-4, 1e-5, 0.01, "log", 8e-4, _B, "helix radius"),
    ParamSpec("k_s", "N/m", 4e4, 100.0, 1e7, "log", 4e4, _B, "axial stiffness per strand"),
    ParamSpec("c_s", "N s/m", 5.0, 1e-3, 1e4, "log", 5.0, _B, "strand internal damping"),
    ParamSpec("f_c", "N", 0.3, 1e-4, 100.0, "log", 0.3, _B, "guide Coulomb friction"),
    ParamSpec("c_v", "N s/m", 1.0, 1e-4, 1e3, "log", 1.0, _B, "guide viscous friction"),
    ParamSpec("p0", "m", 0.49, 1e-3, 10.0, "log", 0.49, _B, "axial length at x = 0"),
    # Catalogue effects (DESIGN.md 3.1): zero is the baseline, exactly.
    ParamSpec(
        "f_asym",
        "N",
        0.0,
        -100.0,
        100.0,
        "linear",
        0.1,
        "asymmetric_friction",
        "half the difference of upward and downward guide friction, (f_up - f_down)/2",
    ),
    ParamSpec("mu_s", "-", 0.0, 0.0, 0.95, "linear", 0.1, "strand_friction", "strand friction coefficient"),
    ParamSpec("tau_c", "N m", 0.0, 0.0, 1.0, "linear", 5e-3, "motor_coulomb", "motor and gearbox Coulomb torque"),
    ParamSpec("u_dz", "V", 0.0, 0.0, 6.0, "linear", 0.5, "deadzone", "H-bridge dead band"),
    ParamSpec("d", "s", 0.0, 0.0, 0.1, "linear", 0.01, "sensor_delay", "delay of the x and f channels"),
    ParamSpec("i_off", "A", 0.0, -1.0, 1.0, "linear", 0.02, "current_offset", "offset of the current channel"),
    ParamSpec(
        "rho",
        "1/rev",
        0.0,
        -0.1,
        0.1,
        "linear",
        0.005,
        "radius_growth",
        "relative helix-radius growth per revolution",
    ),
    ParamSpec("kappa", "1/m", 0.0, 0.0, 1e6, "linear", 2e3, "nonlinear_stiffness", "strand stiffening, 1/delta_h"),
)
SPECS: dict[str, ParamSpec] = {s.name: s for s in PARAM_SPECS}
BASELINE_NAMES: tuple[str, ...] = tuple(s.name for s in PARAM_SPECS if s.effect is None)
EFFECT_PARAM_NAMES: tuple[str, ...] = tuple(s.name for s in PARAM_SPECS if s.effect)


class Params(eqx.Module):
    """Identifiable parameters (SI, output-shaft side). Effect parameters at zero
    give the baseline model of DESIGN.md section 3 exactly."""

    R: Array
    L_a: Array
    K_t: Array
    K_b: Array
    J: Array
    b: Array
    r: Array
    k_s: Array
    c_s: Array
    f_c: Array
    c_v: Array
    p0: Array
    f_asym: Array
    mu_s: Array
    tau_c: Array
    u_dz: Array
    d: Array
    i_off: Array
    rho: Array
    kappa: Array
    # Weights of a plant's `extra` force/torque term (an off-catalogue mechanism
    # or a learned correction); empty when the plant has none.
    extra: Array = eqx.field(default_factory=lambda: jnp.zeros(0))

    @classmethod
    def nominal(cls, dtype=None, **overrides) -> Params:
        """Nominal values of every parameter, with `overrides` by name."""
        unknown = set(overrides) - set(SPECS)
        if unknown:
            raise KeyError(f"unknown parameter(s): {sorted(unknown)}")
        values = {s.name: overrides.get(s.name, s.nominal) for s in PARAM_SPECS}
        return cls(**{k: jnp.asarray(v, dtype=dtype) for k, v in values.items()})

    @classmethod
    def from_dict(cls, values: dict, dtype=None) -> Params:
        """From a flat name -> value mapping; missing names take nominal values."""
        return cls.nominal(dtype=dtype, **{k: float(v) for k, v in values.items()})

    def to_dict(self) -> dict[str, float]:
        """Flat name -> float mapping (unbatched parameters only)."""
        return {s.name: float(getattr(self, s.name)) for s in PARAM_SPECS}

    def replace(self, **values) -> Params:
        """A copy with the named leaves replaced (values cast to the leaf dtype)."""
        if "extra" in values:
            extra = jnp.asarray(values.pop("extra"), jnp.result_type(self.R))
            self = eqx.tree_at(lambda p: p.extra, self, extra)
            if not values:
                return self
        unknown = set(values) - set(SPECS)
        if unknown:
            raise KeyError(f"unknown parameter(s): {sorted(unknown)}")
        names = tuple(values)
        leaves = tuple(jnp.asarray(values[n], dtype=jnp.result_type(getattr(self, n))) for n in names)
        return eqx.tree_at(lambda p: tuple(getattr(p, n) for n in names), self, leaves)

    def astype(self, dtype) -> Params:
        return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), self)


class Rig(eqx.Module):
    """What a log's metadata fixes: strand count `n` [-], unloaded strand length
    `l0` [m], load mass `m` [kg], external spring `k_ext` [N/m] with free position
    `x_ext` [m] (log coordinate), gravity `g` [m/s^2]."""

    n: Array
    l0: Array
    m: Array
    k_ext: Array
    x_ext: Array
    g: Array

    @classmethod
    def make(cls, n=2, l0=0.5, m=0.5, k_ext=0.0, x_ext=0.0, g=9.81, dtype=None) -> Rig:
        return cls(*(jnp.asarray(v, dtype=dtype) for v in (n, l0, m, k_ext, x_ext, g)))

    def astype(self, dtype) -> Rig:
        return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), self)


# --- reparametrisation -----------------------------------------------------------


def to_unconstrained(name: str, value):
    """Map a physical value to the fitting coordinate of its `ParamSpec.transform`."""
    s = SPECS[name]
    if s.transform == "log":
        return jnp.log(value / s.scale)
    if s.transform == "logit":
        z = (value - s.lower) / (s.upper - s.lower)
        return jnp.log(z) - jnp.log1p(-z)
    return value / s.scale


def from_unconstrained(name: str, z):
    """Inverse of `to_unconstrained`: log -> positive, logit -> (lower, upper)."""
    s = SPECS[name]
    if s.transform == "log":
        return s.scale * jnp.exp(z)
    if s.transform == "logit":
        return s.lower + (s.upper - s.lower) / (1.0 + jnp.exp(-z))
    return s.scale * z


def clip_to_bounds(name: str, value):
    s = SPECS[name]
    return jnp.clip(value, s.lower, s.upper)
