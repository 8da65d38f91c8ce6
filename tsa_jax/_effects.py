"""The missing-physics catalogue (DESIGN.md section 3.1).

Each effect owns parameters of `Params` that are zero in the baseline; the plant
is written so that the effect's term vanishes exactly (bit for bit) at zero. The
public parametrisation (what `params.json` and the CLI speak) can differ from the
internal one: `asymmetric_friction` is stated as `f_up, f_down` but stored as
`f_asym = (f_up - f_down)/2` beside `f_c = (f_up + f_down)/2`, so that zero means
"symmetric" and the model stays nested.
"""

from __future__ import annotations

from typing import NamedTuple

V_EPS = 1e-3  # m/s, guide-friction smoothing (DESIGN.md section 3)
OMEGA_EPS = 0.5  # rad/s, strand- and motor-friction smoothing (section 3.1)


class EffectSpec(NamedTuple):
    name: str
    internal: tuple[str, ...]  # names in `Params`
    public: tuple[str, ...]  # names in params.json / report.json
    description: str


EFFECTS: dict[str, EffectSpec] = {
    e.name: e
    for e in (
        EffectSpec(
            "asymmetric_friction",
            ("f_asym",),
            ("f_up", "f_down"),
            "guide friction differs by direction of motion",
        ),
        EffectSpec(
            "strand_friction",
            ("mu_s",),
            ("mu_s",),
            "friction among the strands, proportional to the load they carry",
        ),
        EffectSpec("motor_coulomb", ("tau_c",), ("tau_c",), "Coulomb friction in motor and gearbox"),
        EffectSpec("deadzone", ("u_dz",), ("u_dz",), "H-bridge dead band"),
        EffectSpec("sensor_delay", ("d",), ("d",), "load channels x and f recorded late relative to theta and i"),
        EffectSpec("current_offset", ("i_off",), ("i_off",), "offset of the current channel"),
        EffectSpec("radius_growth", ("rho",), ("rho",), "helix radius grows with twist"),
        EffectSpec("nonlinear_stiffness", ("kappa",), ("kappa",), "strands stiffen with stretch"),
    )
}
EFFECT_NAMES: tuple[str, ...] = tuple(EFFECTS)

# Moderate sizes, used where a command line names an effect without values
# (`python -m tsa_jax.synth --effect NAME`, `python -m hil.emulator --effect NAME`).
DEFAULT_EFFECTS: dict[str, dict[str, float]] = {
    "asymmetric_friction": {"f_up": 0.52, "f_down": 0.14},
    "strand_friction": {"mu_s": 0.15},
    "motor_coulomb": {"tau_c": 0.01},
    "deadzone": {"u_dz": 0.6},
    "sensor_delay": {"d": 0.02},
    "current_offset": {"i_off": 0.05},
    "radius_growth": {"rho": 0.004},
    "nonlinear_stiffness": {"kappa": 3000.0},
}


def effect_to_public(name: str, values: dict[str, float]) -> dict[str, float]:
    """Internal values (a flat dict of `Params` names, `f_c` included) -> the
    effect's public parameters."""
    if name == "asymmetric_friction":
        return {"f_up": values["f_c"] + values["f_asym"], "f_down": values["f_c"] - values["f_asym"]}
    return {k: values[k] for k in EFFECTS[name].internal}


def effects_from_public(effects: dict[str, dict[str, float]]) -> dict[str, float]:
    """The `effects` block of params.json -> internal `Params` values.

    `asymmetric_friction` sets `f_c` as well (the mean of `f_up` and `f_down`).
    """
    out: dict[str, float] = {}
    for name, values in effects.items():
        if name not in EFFECTS:
            raise KeyError(f"unknown effect {name!r}; known: {', '.join(EFFECT_NAMES)}")
        spec = EFFECTS[name]
        missing = set(spec.public) - set(values)
        extra = set(values) - set(spec.public)
        if missing or extra:
            raise KeyError(f"effect {name!r} takes parameters {spec.public}, got {sorted(values)}")
        if name == "asymmetric_friction":
            f_up, f_down = float(values["f_up"]), float(values["f_down"])
            out["f_c"] = 0.5 * (f_up + f_down)
            out["f_asym"] = 0.5 * (f_up - f_down)
        else:
            out.update({k: float(values[k]) for k in spec.internal})
    return out
