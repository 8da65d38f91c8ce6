"""Fitting `tsa-log/1` logs of the TSA rig: the pieces put together, and the
`tsa-params/1` document that comes out."""

from __future__ import annotations

import dataclasses
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np

import tsa_jax as T
from tsa_jax._effects import EFFECTS
from tsa_jax.logs import Log
from tsa_jax.paramsfile import to_document

from ._fit import DEFAULT_OPTIONS, FitOptions, FitResult, fit, values_of
from ._ktau import fit_k_tau
from ._optima import rival_optimum, widen
from ._tsa import TSAFitModel, rest_offset_names
from ._uncertainty import STDERR_METHODS, uncertainty
from ._unhidden import unhidden

BASELINE_FREE = ("R", "L_a", "K_t", "K_b", "J", "b", "r", "k_s", "c_s", "f_c", "c_v")
# The fit command's integration substeps per sample (0.5 ms at 100 Hz), and
# `replay`'s; the library's `FitOptions` and the diagnosis keep 5. The string's
# axial mode lies at 34-99 Hz on the benchmark's rigs, and on 24 random rigs
# (encoder grid drawn) J, r and k_s lay within 2 standard errors of the truth on
# 19, 19, 19 at 20 against 14, 12, 14 at 10; on four logs of rig 8001 k_s moved
# 0.25-1.05 points from 10 to 40 and at most 0.26 from 20 to 40
# (fit_calibration.py --random-rigs, fit_substeps.py; BLIND_RUNS.md, session 34).
FIT_SUBSTEPS = 20


def start_values(logs: list[Log], start: dict | None = None) -> dict[str, float]:
    """Nominal values, then the first log's datasheet `nominal` block, then `start`."""
    values = {s.name: s.nominal for s in T.PARAM_SPECS}
    for k, v in (logs[0].meta.nominal or {}).items():
        if k in values and isinstance(v, (int, float)) and v > 0:
            values[k] = float(v)
    values.update(start or {})
    return values


def models_for(logs: list[Log], effects=()) -> tuple[list[TSAFitModel], list]:
    """One model per log. Only the named effects' terms are compiled in (a smaller
    graph compiles faster); with them at zero the model is the baseline exactly."""
    built = [TSAFitModel.from_log(log) for log in logs]
    quanta = tuple(q for m, _ in built for q in m.x_quanta)  # every log's, in each model
    models = [
        dataclasses.replace(
            m, plant=T.TSAPlant(m.plant.rig, terms=frozenset(effects)), slot=jnp.asarray(k), x_quanta=quanta
        )
        for k, (m, _) in enumerate(built)
    ]
    return models, [d for _, d in built]


def fit_logs(
    logs: list[Log],
    free: tuple[str, ...] = BASELINE_FREE,
    start: dict | None = None,
    effects: tuple[str, ...] = (),
    options: FitOptions = DEFAULT_OPTIONS,
    spans=None,
    label: str = "fit",
    with_uncertainty: bool = True,
    stderr_method: str = STDERR_METHODS[0],
) -> FitResult:
    """Fit `free` (plus the internal parameters of `effects`) to one or more logs,
    shared across logs; `p0` is derived per log, with its rest offset
    (`x_zero`, `x_zero_k`: always fitted, reported in `per_log`). The fit is checked against
    an optimum the windows' state corrections hide (`unhidden`; what was done
    in `.second_path`). Adds `.uncertainty` (`stderr_method` as `uncertainty`'s
    `method`: by default the cluster sandwich on the exact Hessian, as the
    Gauss-Newton curvature overstates what the logs say of J, r and k_s) and
    `.k_tau` (from the first log) to the result. `options` defaults to
    `DEFAULT_OPTIONS`, which integrates in 5 substeps per sample and descends
    from the better scored start only; the fit command passes
    `substeps=FIT_SUBSTEPS` (20) and `every_start=True`, and on rig 8001 its
    k_s moved 2.5-3.4 points from these substeps' (`fit_substeps.py`), about
    an error."""
    models, datas = models_for(logs, effects)
    values = start_values(logs, start)
    free = tuple(free) + tuple(n for e in effects for n in EFFECTS[e].internal if n not in free)
    free += tuple(n for n in rest_offset_names(len(logs)) if n not in free)
    held = {k: v for k, v in models[0].unresolved(values, min(d.dt for d in datas)).items() if k in free}
    free = tuple(n for n in free if n not in held)
    result = fit(models, datas, free, values, options, spans, label)
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if options.progress else (lambda m: None)
    result, second_path = unhidden(result, models, datas, free, values, options, spans, say, label)
    result.effects, result.logs, result.second_path = tuple(effects), logs, second_path
    if with_uncertainty:
        result.uncertainty = uncertainty(result, method=stderr_method)
        result.stderr_method = stderr_method
        result.p0_stderr = _p0_stderr(result)
        for name, reason in held.items():
            result.uncertainty.mark_unresolved(name, reason)
        # after the held ones, which no optimum moves
        result.rival = rival_optimum(result, np.stack([d.quanta for d in datas]))
        relative = {n for n, c in zip(result.problem.free, result.problem.coords, strict=True) if c[0] == "log"}
        widen(result.uncertainty, result.values, result.rival, relative)
    for pl, name in zip(result.per_log, rest_offset_names(len(logs)), strict=False):
        pl["x_zero"] = result.values[name]
        pl["x_zero_stderr"] = result.uncertainty.stderr.get(name) if with_uncertainty else None
    data0 = datas[0] if spans is None else datas[0].span(*spans[0])
    try:
        result.k_tau = fit_k_tau(data0, result.values, result.values["p0"])
    except (ValueError, np.linalg.LinAlgError, FloatingPointError):
        result.k_tau = None
    return result


def _p0_stderr(result: FitResult) -> float | None:
    """Delta method: p0 (first log) is a function of the fitted coordinates."""
    problem, unc = result.problem, result.uncertainty
    model0 = jax.tree_util.tree_map(lambda a: a[0], problem.models)
    g = np.asarray(jax.grad(lambda z: model0.params(values_of(problem, z)).p0)(result.solution[0]))
    idx = [problem.free.index(n) for n in unc.names]
    if any(abs(g[k]) > 0 for k, n in enumerate(problem.free) if n not in unc.names):
        return None  # depends on a parameter the data say nothing about
    gz = g[idx]
    return float(math.sqrt(max(gz @ unc.cov_z @ gz, 0.0)))


def _rival_json(rival: dict | None) -> dict | None:
    """`rival_optimum`'s record as JSON has it (a z that is not finite: null)."""
    if rival is None:
        return None
    return {**rival, "z": rival["z"] if math.isfinite(rival["z"]) else None}


def params_document(result: FitResult) -> dict:
    """The `tsa-params/1` document of a fit (extra keys: fit diagnostics)."""
    logs = result.logs
    unc = result.uncertainty
    stderr = {}
    for n in (*T.BASELINE_NAMES,):
        if n == "p0":
            stderr[n] = getattr(result, "p0_stderr", None)
        elif unc is not None and n in unc.stderr:
            stderr[n] = unc.stderr[n]
        else:
            stderr[n] = None  # not fitted
    effect_stderr = {}
    for e in result.effects:
        for n in EFFECTS[e].internal:
            effect_stderr[n] = unc.stderr.get(n) if unc else None
    k_tau = result.k_tau or {}
    doc = to_document(
        result.values,
        result.effects,
        stderr=stderr,
        k_tau={k: k_tau.get(k) for k in ("alpha", "beta", "gamma")} if k_tau else None,
        rig=logs[0].meta.rig.to_dict(),
    )
    doc["effects_stderr"] = effect_stderr
    doc["k_tau_quality"] = k_tau.get("quality")
    doc["fitted"] = list(result.free)
    doc["identifiability"] = unc.to_json() if unc else None
    doc["fit"] = {
        "logs": [str(getattr(l, "path", "")) for l in logs],
        "loss": result.loss,
        "steps": result.steps,
        "converged": result.converged,
        "wall_s": result.wall_s,
        "windows": int(result.windows.count),
        "substeps": int(result.problem.substeps),
        "window_samples": int(result.windows.length),
        # `fingerprint`: how `simulate` knows the log again, wherever it has moved
        "per_log": [
            {"log": str(getattr(l, "path", "")), "fingerprint": l.fingerprint(), **pl}
            for l, pl in zip(logs, result.per_log, strict=False)
        ],
        "noise_std": [dict(zip(("theta_rad", "i_A", "x_m", "f_N"), map(float, s), strict=True)) for s in result.sigma],
        "start": result.start.get("chosen"),
        # each start's likelihood per sample, noise levels profiled out (null: one start descended)
        "start_nll": result.start.get("nll"),
        # log parameters the start and the optimum had near zero, descended again from their scale (null: none)
        "revived": result.start.get("revived"),
        "second_path": result.second_path,
        # the other start's optimum, nearest in likelihood, and Vuong's z of it
        # against this one over the windows (null: one start descended)
        "rival_optimum": _rival_json(getattr(result, "rival", None)),
        # how `stderr` was taken (`identification.uncertainty`'s method)
        "stderr_method": result.stderr_method,
    }
    return doc
