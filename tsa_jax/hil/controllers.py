"""Controllers of `controller.json` (schema `tsa-controller/1`) as NumPy-side
step functions (no JAX).

    from tsa_jax.hil.controllers import load_controller
    ctrl = load_controller("controller.json")   # or an already parsed dict
    ctrl.reset(meas)                            # first measurement, rig at rest
    u = ctrl.step(meas, ref)                    # volts, clipped to +-supply_v

`meas` maps `t` [s], `theta` [rad], `i` [A], `x` [m, log coordinate, positive
up], `f` [N]; `ref` maps `x` [m], `dx` [m/s], `ddx` [m/s^2]. The equations are
those of `tsa_jax.control` (one implementation, `_law_*.py`, evaluated here on
floats and there in JAX); velocities are estimated inside the controller.

Document keys (SI units): `schema`, `kind` ("arc" | "arc_seed" | "lqr"),
`rate_hz`, `gains` (name -> value), `bounds` (parameter -> [lo, hi]), `initial`
(parameter -> starting estimate), `adapt_scale` (parameter -> the factor of its
adaptation gain: gain_k = gamma * adapt_scale_k), `model` (`params`, `effects`,
`rig`: the identified model the design used), `limits` (`supply_v`,
`theta_min_rad`, `theta_max_rad`, `f_max_N`, `i_max_A`), `design` (how it was
made: free-form, not read here).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path

from .._rigconfig import RigConfig
from . import _arc_fast, _law_arc, _law_arc_seed, _law_lqr
from ._law_ops import FLOAT_OPS

SCHEMA = "tsa-controller/1"
LAWS = {"arc": _law_arc, "arc_seed": _law_arc_seed, "lqr": _law_lqr}
KINDS = tuple(LAWS)
LIMIT_KEYS = ("supply_v", "theta_min_rad", "theta_max_rad", "f_max_N", "i_max_A")
MODEL_KEYS = ("R", "L_a", "K_t", "K_b", "J", "b", "r", "k_s")
GCAP_FRACTION = 0.9  # e2 gain cap at 90 % of the sampled current loop's stability bound
THETA_FLOOR = 1.0  # rad: the transmission model is evaluated at twist >= 1 rad


class ControllerFileError(ValueError):
    """A controller document that does not follow `tsa-controller/1`."""


def _number(v, where):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ControllerFileError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def check_document(doc, where="controller") -> dict:
    """Validate the keys a controller needs; returns the document."""
    if not isinstance(doc, dict):
        raise ControllerFileError(f"{where}: not a JSON object")
    if doc.get("schema") != SCHEMA:
        raise ControllerFileError(f"{where}: schema is {doc.get('schema')!r}, expected {SCHEMA!r}")
    kind = doc.get("kind")
    if kind not in LAWS:
        raise ControllerFileError(f"{where}: kind is {kind!r}, expected one of {', '.join(KINDS)}")
    _number(doc.get("rate_hz"), f"{where}: rate_hz")
    if doc["rate_hz"] <= 0:
        raise ControllerFileError(f"{where}: rate_hz must be positive")
    for block in ("gains", "limits", "model"):
        if not isinstance(doc.get(block), dict):
            raise ControllerFileError(f"{where}: needs a {block!r} object")
    law = LAWS[kind]
    for g in law.GAINS:
        _number(doc["gains"].get(g), f"{where}: gains.{g}")
    for k in LIMIT_KEYS:
        _number(doc["limits"].get(k), f"{where}: limits.{k}")
    params = doc["model"].get("params")
    if not isinstance(params, dict):
        raise ControllerFileError(f"{where}: needs model.params")
    for k in MODEL_KEYS:
        _number(params.get(k), f"{where}: model.params.{k}")
    if not isinstance(doc["model"].get("rig"), dict):
        raise ControllerFileError(f"{where}: needs model.rig")
    for name in getattr(law, "PARAMS", ()) + getattr(law, "PARAMS2", ()):
        b = doc.get("bounds", {}).get(name)
        if not (isinstance(b, list) and len(b) == 2):
            raise ControllerFileError(f"{where}: bounds.{name} must be [lower, upper]")
        lo, hi = (_number(v, f"{where}: bounds.{name}") for v in b)
        if lo > hi:
            raise ControllerFileError(f"{where}: bounds.{name} has lower > upper")
        x0 = _number(doc.get("initial", {}).get(name), f"{where}: initial.{name}")
        if not lo <= x0 <= hi:
            raise ControllerFileError(f"{where}: initial.{name} = {x0} lies outside its bounds")
        _number(doc.get("adapt_scale", {}).get(name), f"{where}: adapt_scale.{name}")
    return doc


def base_config(doc) -> dict:
    """The gain-independent constants of the law (floats and tuples of floats)."""
    doc = check_document(doc)
    law = LAWS[doc["kind"]]
    p, lim = doc["model"]["params"], doc["limits"]
    rig = RigConfig.from_dict(doc["model"]["rig"])
    c = {
        "dt": 1.0 / float(doc["rate_hz"]),
        "supply_v": float(lim["supply_v"]),
        "theta_min": float(lim["theta_min_rad"]),
        "theta_max": float(lim["theta_max_rad"]),
        "i_max": float(lim["i_max_A"]),
        "n": float(rig.n_strands),
        "l0": rig.string_length_m,
        "m": rig.load_mass_kg,
        "g": rig.g_m_per_s2,
        "k_ext": rig.spring_k_n_per_m,
        "x_ext": rig.spring_free_x_m,
        "theta_floor": THETA_FLOOR,
        "w_eps": 0.5,
        "c_k": float(doc["model"].get("c_k", 1.0)),
        **{k: float(p[k]) for k in MODEL_KEYS},
    }
    c["r2"] = c["r"] * c["r"]
    c["p_floor"] = 0.05 * c["l0"]  # the axial length is never taken below 5 % of the string
    if doc["kind"] == "arc_seed":
        c["gamma_tau"] = _number(doc.get("design", {}).get("k_tau", {}).get("gamma"), "design.k_tau.gamma")
    for prefix, names in (("a", getattr(law, "PARAMS", ())), ("a2", getattr(law, "PARAMS2", ()))):
        if names:
            c[f"{prefix}_lo"] = tuple(float(doc["bounds"][k][0]) for k in names)
            c[f"{prefix}_hi"] = tuple(float(doc["bounds"][k][1]) for k in names)
            c[f"{prefix}_range"] = tuple(b - a for a, b in zip(c[f"{prefix}_lo"], c[f"{prefix}_hi"], strict=True))
            key0 = "a0" if prefix == "a" else "a2_0"
            c[key0] = tuple(float(doc["initial"][k]) for k in names)
            c[f"{prefix}_scale"] = tuple(float(doc["adapt_scale"][k]) for k in names)
    return c


def with_gains(o, kind: str, base: dict, gains: Mapping) -> dict:
    """The law's full configuration: `base` plus the gains and what derives
    from them (filter coefficients, adaptation gains, the e2 gain cap), with
    the operations of `o` so that JAX can trace it (gains batched or
    differentiated)."""
    c = dict(base)
    c.update({k: gains[k] for k in LAWS[kind].GAINS})
    dt = c["dt"]
    for ch in ("x", "theta"):
        s = o.exp(-gains[f"w_{ch}"] * dt)
        c[f"ab_{ch}_a"] = 1.0 - s * s
        c[f"ab_{ch}_b"] = (1.0 - s) * (1.0 - s)
    if kind in ("arc", "arc_seed"):
        c["a_gamma"] = tuple(gains["gamma"] * s for s in base["a_scale"])
        c["a2_gamma"] = tuple(gains["gamma1"] * s for s in base["a2_scale"])
        # stability of the sampled current loop: K1 + g < R for the corrected law
        # (e2 <- -(K1 + g) e2 / R), K1 + g < R_hat + R for the seed's (whose
        # voltage uses the measured current: i <- ((R_hat - K1 - g) i + ...) / R)
        bound = base["a2_lo"][0] * (2.0 if kind == "arc_seed" else 1.0)
        c["gcap"] = o.maximum(GCAP_FRACTION * bound - gains["K1"], 0.0)
    return c


def config(doc) -> dict:
    """Full float configuration of a document (for `Controller`)."""
    base = base_config(doc)
    gains = {k: float(doc["gains"][k]) for k in LAWS[doc["kind"]].GAINS}
    return with_gains(FLOAT_OPS, doc["kind"], base, gains)


class Controller:
    """A controller of `controller.json`, stepped on floats.

    `kind`, `rate_hz` and `limits` (SI, the keys of `LIMIT_KEYS`) come from
    the document; `state` is the law's state (estimates, filters), `None`
    until `reset`. The corrected ARC steps through its written-out float
    version (`_arc_fast`) unless `fast=False` (the shared law on floats).
    """

    def __init__(self, doc: dict, fast: bool = True):
        self.doc = check_document(doc)
        self.kind: str = doc["kind"]
        self.rate_hz: float = float(doc["rate_hz"])
        self.limits: dict = {k: float(doc["limits"][k]) for k in LIMIT_KEYS}
        self._law = LAWS[self.kind]
        self._cfg = config(doc)
        self._fast = _arc_fast.pack(self._cfg) if (fast and self.kind == "arc") else None
        self.state = None

    def reset(self, meas: Mapping) -> None:
        """Initialise the controller's state from the first measurement (the rig
        at rest: the ARC and LQR derive the string's length p0 from it)."""
        self.state = self._law.init(FLOAT_OPS, self._cfg, _meas(meas))

    def step(self, meas: Mapping, ref: Mapping) -> float:
        """Voltage [V] for measurement `meas` and reference `ref` (see module doc).
        A non-finite result (a NaN reading reached the law) is returned as 0 V;
        the state is then NaN too, and stays so until `reset`."""
        m = {
            "theta": float(meas["theta"]),
            "i": float(meas["i"]),
            "x": float(meas["x"]),
            "f": float(meas["f"]),
        }
        if self.state is None:
            self.state = self._law.init(FLOAT_OPS, self._cfg, m)
        r = {"x": float(ref["x"]), "dx": float(ref["dx"]), "ddx": float(ref["ddx"])}
        if self._fast is not None:
            self.state, u = _arc_fast.step(self._fast, self.state, m, r)
        else:
            self.state, u = self._law.step(FLOAT_OPS, self._cfg, self.state, m, r)
        return u if u == u else 0.0  # u != u: NaN


def _meas(meas: Mapping) -> dict:
    return {
        "theta": float(meas["theta"]),
        "i": float(meas["i"]),
        "x": float(meas["x"]),
        "f": float(meas["f"]),
    }


def load_controller(source) -> Controller:
    """A `Controller` from a path to `controller.json` or a parsed document.
    Raises `ControllerFileError` (a ValueError) with a one-line reason."""
    if isinstance(source, Mapping):
        return Controller(dict(source))
    path = Path(source)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ControllerFileError(f"{path}: file not found") from None
    except json.JSONDecodeError as e:
        raise ControllerFileError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
    try:
        return Controller(doc)
    except ControllerFileError as e:
        raise ControllerFileError(f"{path}: {e}") from None
