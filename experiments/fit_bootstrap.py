"""A candidate for honest errors of J, r and k_s, measured and not used by the
fit: the sensor bootstrap.

    python experiments/fit_bootstrap.py [--random-rigs 12] [--seed0 8000] [--draws 8] [--x-phase random] [-o PATH]

The Gauss-Newton and sandwich errors describe the curvature of the optimum
the fit ends in. The parametric bootstrap asks what the fit would have
returned from the same motion measured again: each draw takes the fitted
model's window predictions, adds each channel's noise (its fitted level less
the quantisation's share, `sigma^2 - q^2 / 12`), rounds to its quantum on a
grid of a random phase, and refits, either from the fit's optimum under its
final noise levels (`optimum`: one pass, no reweighting) or as the fit
command does (`nominal`: the nominal start and the equation-error one, with
reweighting). A parameter's bootstrap error is the refits' root mean square
about the fitted value, sqrt(mean_b (p_b - p_hat)^2): their spread and mean
shift both.

On effect-free random rigs of the blind benchmark's kind (one fit each, as
`identification fit` runs, the linear encoder's grid drawn per rig by
default): per parameter and refit mode, how often the truth lies within two
errors of the sandwich on Gauss-Newton's curvature and within two bootstrap
errors, and the median ratio of the two errors. The rigs are simulated (tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402
from written import write_json  # noqa: E402

import identification as I  # noqa: E402
from identification._data import LogData  # noqa: E402
from identification._fit import FitOptions, FitResult, fit, simulate_windows  # noqa: E402
from identification._fitlogs import models_for, start_values  # noqa: E402
from identification._tsa import rest_state  # noqa: E402
from tsa_jax.sensors import Channel  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

MIN_DRAWS = 4  # fewer refits than this say nothing about a spread


@dataclasses.dataclass
class Bootstrap:
    """`stderr`: per fitted parameter (and `p0`), the refits' root mean square
    about the fitted value; `shift`: their mean less it; `values` (B, P) the
    refits, in the order of `names`; `failed`: draws whose refit did not end
    finite (left out)."""

    names: tuple[str, ...]
    fitted: dict[str, float]
    values: np.ndarray
    stderr: dict[str, float]
    shift: dict[str, float]
    draws: int
    failed: int
    seed: int
    wall_s: float


def predicted_series(result: FitResult, datas: list[LogData], spans=None) -> list[np.ndarray]:
    """Each log's outputs (N, C) as the fitted windows predict them (with their
    state corrections); samples no window covers keep the data."""
    out = np.asarray(simulate_windows(result.problem, *result.solution)[0])
    series = [np.array(d.y, float) for d in datas]
    win = result.windows
    for w in range(win.count):
        k, s = int(win.log[w]), int(win.start[w])
        end = len(datas[k]) if spans is None else spans[k][1]
        n = min(win.length, end - s)
        series[k][s : s + n] = out[w, :n]
    return series


def remeasure(series: np.ndarray, data: LogData, rng: np.random.Generator) -> np.ndarray:
    """`series` (N, C) measured again: per channel Gaussian noise of the fitted
    level less the quantisation's share, then its quantum on a grid of a phase
    drawn uniform in [-1/2, 1/2)."""
    out = np.empty_like(series)
    for c in range(series.shape[1]):
        q, sigma = float(data.quanta[c]), float(data.sigma[c])
        noise = math.sqrt(max(sigma**2 - q**2 / 12.0, 0.0))
        phase = float(rng.uniform(-0.5, 0.5)) if q > 0 else 0.0
        out[:, c] = Channel(quantum=q, noise_std=noise, phase=phase).measure(series[:, c], rng)
    return out


def sensor_bootstrap(
    result: FitResult,
    models: list,
    datas: list[LogData],
    options: FitOptions,
    draws: int = 20,
    seed: int = 0,
    spans=None,
    start: dict | None = None,
) -> Bootstrap:
    """Refit `draws` re-measurements of the fitted predictions (see the module).

    `models`, `datas`: the fit's, one per log; `options` the fit's. Each refit
    descends from the fit's optimum (its window corrections from zero) in one
    pass under the fit's final noise levels; with `start` (values), from there
    as the fit does instead (both starts, reweighted)."""
    if draws < MIN_DRAWS:
        raise ValueError(f"a bootstrap needs at least {MIN_DRAWS} draws (got {draws})")
    t0 = time.perf_counter()
    datas = [dataclasses.replace(d, sigma=np.asarray(s, float)) for d, s in zip(datas, result.sigma, strict=True)]
    series = predicted_series(result, datas, spans)
    names = tuple(result.free) + ("p0",)
    fitted = {n: float(result.values[n]) for n in names}
    refit_options = dataclasses.replace(
        options, reweight=False, equation_error_start=False, every_start=False, progress=False
    )
    z0 = result.solution[0]
    nu0 = jnp.zeros_like(result.solution[1])
    rng = np.random.default_rng(seed)
    rows, failed = [], 0
    for _ in range(draws):
        ds, ms = [], []
        for m, d, s in zip(models, datas, series, strict=True):
            y = remeasure(s, d, rng)
            d_b = dataclasses.replace(d, y=y)
            rest, _ = rest_state(y[:, 0], y[:, 2], y[:, 3], d.dt)
            ds.append(d_b)
            ms.append(dataclasses.replace(m, rest=jnp.asarray(rest, m.rest.dtype)))
        if start is None:
            res = fit(ms, ds, result.free, result.values, refit_options, spans, y0=(z0, nu0))
        else:
            res = fit(ms, ds, result.free, start, dataclasses.replace(options, progress=False), spans)
        row = [float(res.values[n]) for n in names]
        if all(math.isfinite(v) for v in row) and math.isfinite(res.loss):
            rows.append(row)
        else:
            failed += 1
    values = np.array(rows, float).reshape(-1, len(names))
    if len(values) < MIN_DRAWS:
        raise FloatingPointError(f"only {len(values)} of {draws} bootstrap refits ended finite")
    hat = np.array([fitted[n] for n in names])
    rms = np.sqrt(np.mean((values - hat) ** 2, axis=0))
    shift = np.mean(values, axis=0) - hat
    return Bootstrap(
        names=names,
        fitted=fitted,
        values=values,
        stderr=dict(zip(names, map(float, rms), strict=True)),
        shift=dict(zip(names, map(float, shift), strict=True)),
        draws=draws,
        failed=failed,
        seed=seed,
        wall_s=time.perf_counter() - t0,
    )


SHOWN = ("J", "r", "k_s")


def _rig(seed: int, args, modes) -> dict:
    log, doc = generate(scenarios.effect_free(seed, args.duration, scenarios.x_phase(args.x_phase, seed)))
    truth = doc["truth"]["values"]
    options = I.FitOptions(substeps=args.substeps, progress=False, every_start=True)
    # against the sandwich on Gauss-Newton's curvature, as measured (session 33,
    # before the fit command took the exact Hessian's: fit_calibration.py)
    res = I.fit_logs([log], options=options, stderr_method="cluster")
    models, datas = models_for([log], res.effects)
    row = {"seed": seed, "fit_s": res.wall_s, "params": {}}
    names = [n for n in res.free if n in truth]
    for n in names:
        row["params"][n] = {"truth": truth[n], "fit": res.values[n], "se": res.uncertainty.stderr.get(n)}
    for mode in modes:
        start = start_values([log]) if mode == "nominal" else None
        bs = sensor_bootstrap(res, models, datas, options, args.draws, seed, start=start)
        row[f"{mode}_s"] = bs.wall_s
        row[f"{mode}_failed"] = bs.failed
        for n in names:
            row["params"][n][mode] = {"stderr": bs.stderr[n], "shift": bs.shift[n]}
    return row


def _coverage(rows, modes) -> dict:
    out = {}
    for n in rows[0]["params"]:
        ps = [r["params"][n] for r in rows if n in r["params"]]
        err = np.array([p["fit"] - p["truth"] for p in ps])
        se = np.array([p["se"] if p["se"] else np.nan for p in ps])
        entry = {"rigs": len(ps), "within_2se": int(np.sum(np.abs(err) <= 2 * se))}
        for m in modes:
            bse = np.array([p[m]["stderr"] for p in ps])
            entry[m] = {
                "within_2se": int(np.sum(np.abs(err) <= 2 * bse)),
                "median_ratio_to_sandwich": float(np.nanmedian(bse / se)),
                "median_abs_z": float(np.median(np.abs(err / bse))),
            }
        entry["median_abs_z"] = float(np.nanmedian(np.abs(err / se)))
        out[n] = entry
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--random-rigs", type=int, default=12)
    p.add_argument("--seed0", type=int, default=8000)
    p.add_argument("--draws", type=int, default=8, help=f"bootstrap draws per rig and mode (at least {MIN_DRAWS})")
    p.add_argument("--modes", default="optimum,nominal", help="refit modes, comma-separated (optimum, nominal)")
    p.add_argument("--duration", type=float, default=60.0)
    scenarios.add_substeps_option(p)
    p.add_argument("--x-phase", default="random", type=scenarios.x_phase_option, help="as fit_calibration.py's")
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "fit_bootstrap.json")
    args = p.parse_args(argv)
    modes = tuple(args.modes.split(","))
    if args.random_rigs < 2 or args.draws < MIN_DRAWS or not set(modes) <= {"optimum", "nominal"}:
        p.error(f"--random-rigs at least 2, --draws at least {MIN_DRAWS}, --modes of optimum, nominal")
    t0, rows = time.perf_counter(), []
    for k in range(args.random_rigs):
        row = _rig(args.seed0 + k, args, modes)
        rows.append(row)
        z = "; ".join(
            f"{m}: "
            + " ".join(
                f"{n} {(q['fit'] - q['truth']) / q[m]['stderr']:+.1f}" for n, q in row["params"].items() if n in SHOWN
            )
            for m in modes
        )
        sand = " ".join(f"{n} {(q['fit'] - q['truth']) / q['se']:+.1f}" for n, q in row["params"].items() if n in SHOWN)
        print(f"rig {k + 1:2d}/{args.random_rigs} (seed {row['seed']}): z sandwich {sand}; {z}", flush=True)
    table = _coverage(rows, modes)
    print(f"\n{'param':6s} {'sandwich':>9s} " + " ".join(f"{m + ' (x se)':>18s}" for m in modes))
    for n, e in table.items():
        cells = " ".join(
            f"{e[m]['within_2se']:>3d}/{e['rigs']} ({e[m]['median_ratio_to_sandwich']:5.2f})    " for m in modes
        )
        print(f"{n:6s} {e['within_2se']:>4d}/{e['rigs']:<4d} {cells}")
    result = {
        "random_rigs": args.random_rigs,
        "seeds": [args.seed0, args.seed0 + args.random_rigs - 1],
        "draws": args.draws,
        "modes": list(modes),
        "x_phase": args.x_phase,
        "substeps": args.substeps,
        "duration_s": args.duration,
        "wall_s": time.perf_counter() - t0,
        "coverage": table,
        "rigs": rows,
        "note": "effect-free synthetic rigs (tsa_jax.synth, experiments/scenarios.py); coverage: the truth within "
        "two errors (the cluster sandwich on Gauss-Newton's curvature, and each mode's bootstrap root mean square)",
    }
    write_json(args.output, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
