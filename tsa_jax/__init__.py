"""tsa-jax: a differentiable twisted-string-actuator simulator in JAX.

The public API is loaded lazily, so that `tsa_jax.hil` (the NumPy-only runtime
that drives hardware) can be imported without importing JAX.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_API = {
    # parameters and rig
    "Params": "_params",
    "Rig": "_params",
    "RigConfig": "_rigconfig",
    "ParamSpec": "_params",
    "PARAM_SPECS": "_params",
    "SPECS": "_params",
    "BASELINE_NAMES": "_params",
    "EFFECT_PARAM_NAMES": "_params",
    "to_unconstrained": "_params",
    "from_unconstrained": "_params",
    # catalogue
    "EFFECTS": "_effects",
    "EFFECT_NAMES": "_effects",
    "EffectSpec": "_effects",
    "effect_to_public": "_effects",
    "effects_from_public": "_effects",
    # kinematics
    "helix_radius": "_kinematics",
    "rigid_length": "_kinematics",
    "contraction": "_kinematics",
    "transmission_ratio": "_kinematics",
    "compliant_length": "_kinematics",
    "twist_limit": "_kinematics",
    # plant and simulation
    "AbstractPlant": "_plantbase",
    "TSAPlant": "_plant",
    "StringForces": "_plant",
    "hermite_delay": "_plant",
    "Simulation": "_integrate",
    "simulate": "_integrate",
    "simulate_states": "_integrate",
    "advance": "_integrate",
    "simulate_reference": "_reference",
    "sharded_vmap": "_batch",
}

__all__ = sorted(_API)


def __getattr__(name):
    if name in _API:
        value = getattr(importlib.import_module(f"{__name__}.{_API[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
