"""Random synthetic rigs and effect sizes, shared by the threshold calibration and
the blind benchmark (each draws with its own seeds)."""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from tsa_jax import RigConfig
from tsa_jax._effects import effects_from_public
from tsa_jax.synth import SynthConfig
from tsa_jax.synth._hidden import CableDrag, StickySpot

# Effect sizes from barely detectable to large (log-uniform between the bounds),
# in the public parametrisation; "moderate" is the upper two thirds (log scale).
SIZES = {
    "asymmetric_friction": ("f_asym", 0.02, 0.25, "N"),
    "strand_friction": ("mu_s", 0.02, 0.4, ""),
    "motor_coulomb": ("tau_c", 5e-4, 0.015, "N m"),
    "deadzone": ("u_dz", 0.05, 1.2, "V"),
    "sensor_delay": ("d", 2e-3, 0.04, "s"),
    "current_offset": ("i_off", 2e-3, 0.06, "A"),
    "radius_growth": ("rho", 5e-4, 0.008, "/rev"),
    "nonlinear_stiffness": ("kappa", 200.0, 6000.0, "1/m"),
}


def random_rig(rng: np.random.Generator) -> tuple[RigConfig, dict]:
    """A plausible rig: load, spring, string and motor scattered around the seed's."""
    rig = RigConfig(
        load_mass_kg=float(rng.uniform(0.3, 1.5)),
        spring_k_n_per_m=float(math.exp(rng.uniform(math.log(200), math.log(3000)))),
        spring_free_x_m=-float(rng.uniform(0.002, 0.02)),
    )
    s = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    values = {
        "R": 9.7 * s(0.85, 1.15), "K_t": 0.1186 * s(0.85, 1.15), "K_b": 0.0611 * s(0.85, 1.15),
        "J": 3.6e-4 * s(0.8, 1.2), "b": 2e-4 * s(0.7, 1.3), "r": 8e-4 * s(0.85, 1.15),
        "k_s": 4e4 * s(0.6, 1.6), "c_s": s(2.0, 10.0), "f_c": s(0.15, 0.45),
        "c_v": float(math.exp(rng.uniform(math.log(0.5), math.log(8.0)))),
    }  # fmt: skip
    return rig, values


def effect_free(seed: int, duration: float = 60.0, x_phase: float = 0.0) -> SynthConfig:
    """The effect-free log of random rig `seed` (rig, values and excitation
    all from that one seed), as the calibrations draw them; `x_phase` as
    `SynthConfig`'s (the linear encoder's grid against the rest, in quanta)."""
    rig, values = random_rig(np.random.default_rng(seed))
    return dataclasses.replace(config(rig, values, seed, duration), x_phase=x_phase)


def add_substeps_option(p: argparse.ArgumentParser) -> None:
    """`--substeps`, the fit's integration substeps per sample, by default the fit
    command's (`FIT_SUBSTEPS`), for the scripts that fit as it does."""
    from identification._fitlogs import FIT_SUBSTEPS

    p.add_argument(
        "--substeps",
        type=int,
        default=FIT_SUBSTEPS,
        help=f"the fit's integration substeps (the fit command's {FIT_SUBSTEPS})",
    )


def x_phase_option(arg: str) -> str:
    """The `type` of an `--x-phase` option: `random`, or a number of quanta in
    [-0.5, 0.5] (the linear encoder's grid against the rest; the synthetic
    rig's default, 0, puts a grid point on it), kept as given."""
    if arg != "random":
        try:
            ok = -0.5 <= float(arg) <= 0.5
        except ValueError:
            ok = False
        if not ok:
            raise argparse.ArgumentTypeError(f"a number in [-0.5, 0.5] or 'random', got {arg!r}")
    return arg


def x_phase(arg: str, rng: np.random.Generator | int) -> float:
    """An `--x-phase` option's value (`x_phase_option`) for one log: the number
    given, or with `random` a draw uniform in [-0.5, 0.5) from `rng` (a log's
    seed: from its own generator, default_rng([seed, 7])), as a real rig's
    linear encoder lies anywhere against the rest."""
    if arg != "random":
        return float(arg)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng([rng, 7])
    return float(rng.uniform(-0.5, 0.5))


def log_between(lo: float, hi: float, fraction: float) -> float:
    """The size `fraction` of the way from `lo` to `hi` on a log scale."""
    return float(math.exp(math.log(lo) + fraction * (math.log(hi) - math.log(lo))))


def effect_size(rng: np.random.Generator, effect: str, fraction: float | None = None) -> float:
    name, lo, hi, _ = SIZES[effect]
    return log_between(lo, hi, rng.uniform() if fraction is None else fraction)


def smallest_from(sizes, ok):
    """The smallest of the ascending `sizes` from which every `ok` holds (None if
    the largest fails): a detection limit."""
    return next((s for k, s in enumerate(sizes) if all(ok[k:])), None)


def effect_values(effect: str, size: float, values: dict, rng: np.random.Generator) -> dict:
    """Internal parameter values of `effect` at `size` (its public size parameter)."""
    if effect == "asymmetric_friction":
        f_c = values["f_c"]
        size = min(size, 0.9 * f_c)
        return effects_from_public({effect: {"f_up": f_c + size, "f_down": f_c - size}})
    if effect == "current_offset":
        size = size * (1 if rng.uniform() < 0.5 else -1)
    name = SIZES[effect][0]
    return {name: size}


def hidden_mechanism(kind: str, rng: np.random.Generator):
    """An off-catalogue mechanism placed inside the stroke the excitation visits."""
    if kind == "sticky":
        lo = float(rng.uniform(0.004, 0.012))
        f = float(rng.uniform(0.3, 0.8))
        hi = lo + float(rng.uniform(0.004, 0.008))
        return StickySpot(lo=lo, hi=hi), (f,), {"kind": "sticky", "f": f, "lo": lo, "hi": hi}
    x_h = float(rng.uniform(0.006, 0.014))
    k = float(rng.uniform(100.0, 400.0))
    return CableDrag(x_h=x_h), (k,), {"kind": "cable", "x_h": x_h, "k": k}


def config(rig, values, seed, duration=60.0, hidden=None) -> SynthConfig:
    kw = {}
    if hidden is not None:
        kw = {"hidden": hidden[0], "hidden_weights": hidden[1], "hidden_info": hidden[2]}
    return SynthConfig(rig=rig, values=values, duration_s=duration, seed=seed, **kw)
