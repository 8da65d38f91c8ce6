"""`params.json` (schema `tsa-params/1`, DESIGN.md section 5), without JAX.

On disk, parameters are split into the baseline `params` and the catalogue
`effects` in their public form; in memory a flat name -> value dict of `Params`
names (see `tsa_jax._effects` for the mapping) is what the simulator takes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ._effects import EFFECTS, effect_to_public, effects_from_public

SCHEMA = "tsa-params/1"
BASELINE = ("R", "L_a", "K_t", "K_b", "J", "b", "r", "k_s", "c_s", "f_c", "c_v", "p0")


class ParamsFileError(ValueError):
    """A params file that does not follow `tsa-params/1`."""


def to_document(
    values: dict[str, float],
    effects: list[str] | tuple[str, ...] = (),
    stderr: dict[str, float | None] | None = None,
    k_tau: dict[str, float] | None = None,
    rig: dict | None = None,
    **extra,
) -> dict:
    """The JSON document for flat internal `values` with `effects` included."""
    doc = {
        "schema": SCHEMA,
        "params": {k: float(values[k]) for k in BASELINE if k in values},
        "stderr": dict(stderr or {}),
        "effects": {e: effect_to_public(e, values) for e in effects},
        "k_tau": dict(k_tau) if k_tau else {"alpha": None, "beta": None, "gamma": None},
        "rig": dict(rig or {}),
    }
    doc.update(extra)
    return doc


def write_params(path, values, effects=(), **kw) -> Path:
    path = Path(path)
    path.write_text(json.dumps(to_document(values, effects, **kw), indent=2) + "\n")
    return path


def read_params(path) -> dict:
    """Read and check a params file; returns the document with `values` (flat
    internal name -> value, baseline and effects) and `effect_names` added.

    Only `params` is required (with `effects` and `rig` optional), so that
    parameters from elsewhere can be replayed.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ParamsFileError(f"{path}: file not found") from None
    except json.JSONDecodeError as e:
        raise ParamsFileError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
    return parse_document(doc, path)


def parse_document(doc, where="params") -> dict:
    if not isinstance(doc, dict) or not isinstance(doc.get("params"), dict):
        raise ParamsFileError(f"{where}: needs a 'params' object")
    if doc.get("schema", SCHEMA) != SCHEMA:
        raise ParamsFileError(f"{where}: schema is {doc['schema']!r}, expected {SCHEMA!r}")
    values = {}
    for k, v in doc["params"].items():
        if k not in BASELINE:
            raise ParamsFileError(f"{where}: unknown parameter {k!r} in 'params' (known: {', '.join(BASELINE)})")
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParamsFileError(f"{where}: parameter {k!r} must be a finite number, got {v!r}")
        values[k] = float(v)
    effects = doc.get("effects") or {}
    if not isinstance(effects, dict):
        raise ParamsFileError(f"{where}: 'effects' must be an object")
    try:
        eff_values = effects_from_public(effects)
    except KeyError as e:
        raise ParamsFileError(f"{where}: {e.args[0]}") from None
    values.update(eff_values)  # asymmetric friction restates f_c as mean(f_up, f_down)
    out = dict(doc)
    out["values"] = values
    out["effect_names"] = [e for e in effects if e in EFFECTS]
    return out
