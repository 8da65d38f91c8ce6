"""Fit benchmark: a 60 s, 100 Hz log, the baseline from 30 % off, against scipy.

    python experiments/bench_fit.py [--quick] [-o PATH]

`fit_wall_s` is the wall time of `identification.fit_logs` in a fresh process
with the persistent compilation cache off, compilation included. The same
problem (the same windows, initial-state estimates, nuisances, weights and
start) is then solved by `scipy.optimize.least_squares` (trust-region
reflective, 2-point finite-difference Jacobian) on the NumPy twin of the
simulator (`tsa_jax.numpy_plant`); `speedup` is the ratio of wall times and both
final losses are the mean squared normalised residual. Synthetic rig, not a real
one.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ["TSA_JAX_CACHE"] = "off"
p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("--quick", action="store_true", help="20 s log and a capped scipy run (< 3 min), same keys")
p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "bench_fit.json")
args = p.parse_args()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

import identification as I  # noqa: E402
from identification._fit import _to_coord, _to_value, residuals  # noqa: E402
from identification._idim import _p_static  # noqa: E402
from tsa_jax import RigConfig  # noqa: E402
from tsa_jax.numpy_plant import NumpyTSA  # noqa: E402
from tsa_jax.synth import SynthConfig, generate  # noqa: E402

RIG = RigConfig(spring_k_n_per_m=4000.0, spring_free_x_m=-0.005)


def numpy_residuals(problem, rig_cfg):
    """The engine's residual function, in NumPy (baseline physics)."""
    free, coords = problem.free, problem.coords
    fixed = {k: float(v) for k, v in problem.fixed.items()}
    U, Y, Wt = (np.asarray(a) for a in (problem.u, problem.y, problem.weight))
    feats = {k: np.asarray(v) for k, v in problem.features.items()}
    rest = np.asarray(problem.models.rest)[0]
    nuis_idx, nuis_scale = problem.nuis_idx, np.asarray(problem.nuis_scale)
    dt, sub = float(problem.dt), problem.substeps
    n, l0 = float(rig_cfg.n_strands), rig_cfg.string_length_m
    n_win = U.shape[0]

    def fn(zfull):
        z, nu = zfull[: len(free)], zfull[len(free) :].reshape(n_win, len(nuis_idx))
        vals = dict(fixed)
        vals.update({name: float(_to_value(z[k], c)) for k, (name, c) in enumerate(zip(free, coords, strict=True))})
        vals["p0"] = rest[2] + float(
            _p_static(np.array([rest[0]]), np.array([rest[1]]), vals["r"], vals["k_s"], n, l0)[0]
        )
        plant = NumpyTSA.from_rig({k: v for k, v in vals.items() if k in NumpyTSA({}).p}, rig_cfg)
        x0 = vals["p0"] - _p_static(feats["theta"], feats["f"], vals["r"], vals["k_s"], n, l0)
        y0 = np.stack([feats["theta"], feats["omega"], feats["i"] - vals["i_off"], x0, feats["v"]], axis=1)
        y0[:, list(nuis_idx)] += nu * nuis_scale
        out = plant.simulate(U, tuple(y0.T), dt, sub)
        r = (out - Y) * Wt
        return np.where(np.isfinite(r), r, 1e3 * (Wt > 0)).ravel()

    return fn


def main():
    duration = 20.0 if args.quick else 60.0
    log, doc = generate(SynthConfig(rig=RIG, values={"c_v": 8.0}, duration_s=duration, seed=77))
    truth = doc["truth"]["values"]
    rng = np.random.default_rng(3)
    start = {n: truth[n] * (1 + 0.3 * rng.choice([-1.0, 1.0])) for n in I.BASELINE_FREE}

    t0 = time.perf_counter()
    res = I.fit_logs([log], start=start, options=I.FitOptions(progress=True))
    fit_wall = time.perf_counter() - t0
    print(f"tsa-jax fit: {fit_wall:.1f} s (compile included), loss {res.loss:.4f}, {res.steps} LM steps")

    # scipy on the same problem from the same start (after the same equation-error
    # choice of starting point) and the same final weights
    problem = res.problem
    chosen = res.start["chosen"]
    z0 = np.array(
        [
            _to_coord(float(v), c)
            for v, c in zip([_start_value(res, n, start) for n in problem.free], problem.coords, strict=True)
        ]
    )
    y0 = np.concatenate([z0, np.zeros(problem.u.shape[0] * len(problem.nuis_idx))])
    fn = numpy_residuals(problem, log.meta.rig)
    n = res.windows.scored
    jax_check = (
        float(
            np.sum(
                np.asarray(
                    residuals(
                        (
                            jax.numpy.asarray(y0[: len(z0)]),
                            jax.numpy.zeros((problem.u.shape[0], len(problem.nuis_idx))),
                        ),
                        problem,
                    )
                )
                ** 2
            )
        )
        / n
    )
    np_check = float(np.sum(fn(y0) ** 2)) / n
    print(f"same problem: loss at the start, JAX {jax_check:.6g} vs NumPy {np_check:.6g}")
    t0 = time.perf_counter()
    ls = least_squares(
        fn, y0, method="trf", jac="2-point", max_nfev=None if not args.quick else 40, x_scale=1.0, verbose=1
    )
    scipy_wall = time.perf_counter() - t0
    scipy_loss = float(np.sum(ls.fun**2)) / n
    print(f"scipy least_squares: {scipy_wall:.1f} s, loss {scipy_loss:.4f}, {ls.nfev} evaluations ({ls.status})")
    results = {
        "fit_wall_s": fit_wall,
        "scipy_wall_s": scipy_wall,
        "speedup": scipy_wall / fit_wall,
        "final_loss": res.loss,
        "scipy_final_loss": scipy_loss,
        "scipy_nfev": int(ls.nfev),
        "scipy_status": int(ls.status),
        "lm_steps": res.steps,
        "start_chosen": chosen,
        "fitted": list(res.free),
        "duration_s": duration,
        "quick": args.quick,
        "start_loss_jax": jax_check,
        "start_loss_numpy": np_check,
        # the rest offset is not in the truth: with the grid on the rest (x_phase 0) it is 0
        "rel_errors": {k: res.values[k] / truth[k] - 1 for k in res.free if k in truth},
        "x_zero_m": res.values.get("x_zero"),
        "note": "synthetic rig; weights of the final tsa-jax fit used for both; JAX float64",
    }
    print(f"speedup {results['speedup']:.1f}x (target >= 10), tsa-jax wall {fit_wall:.1f} s (target <= 30)")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.output}")
    return 0


def _start_value(res, name, start):
    """The starting value the engine used (given start or equation-error estimate)."""
    if res.start["chosen"] == "given":
        return start[name]
    return res.start["values"][name]


if __name__ == "__main__":
    sys.exit(main())
