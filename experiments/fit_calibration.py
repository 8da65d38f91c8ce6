"""Calibration of the fit's standard errors: 20 noise seeds of one synthetic rig,
or single fits of many random rigs.

    python experiments/fit_calibration.py [--seeds 20] [--rig-seed S | --example] [--x-phase random]
        [--methods cluster,gn,channels] [-o PATH]
    python experiments/fit_calibration.py --random-rigs 24 [--seed0 8000] [--substeps 20] [--x-phase random]
        [--methods hessian,cluster] [--max-steps 40] [--tol 1e-4] [-o PATH]

Noise seeds: the same rig, excitation and start (30 % off the truth); only the
sensor noise differs between runs (with `--x-phase random`, the linear
encoder's grid too, drawn per noise seed: every sensor error the rig's motion
leaves free). The rig is a fixed one, or with
`--rig-seed` a random rig of the blind benchmark's kind (experiments/scenarios.py),
or with `--example` the bundled example's (`examples/truth/example.truth.json`,
its asymmetric friction included), fitted as the README fits it: that effect
added, from the nominal start, both starts (`identification fit --effects`).
For each parameter: how often the truth lies within +-2 standard errors
(target 85-99 %), the mean relative error (bias) and its standard error
across seeds, the spread, and the mean relative standard error; for each of
`--methods` of `uncertainty` on the same fits (the first in `parameters`,
the others in `by_method`; the fit command's is `hessian`, the cluster
sandwich on the exact Hessian, and `cluster` the same on Gauss-Newton's).

Random rigs (`--random-rigs`): effect-free rigs of the blind benchmark's kind
(seeds seed0..), each log fitted once as `identification fit` does (nominal
start, both starts), its errors by each of `--methods` (the first in
`coverage`, the others in `coverage_by_method`); per parameter the coverage, the
median and largest |error| / standard error, and the median relative error.
`--x-phase`: the linear encoder's grid against the true rest position, in
quanta (`SynthConfig.x_phase`): 0, the synthetic rig's default, puts a grid
point on it; `random` draws it per rig, uniform in [-0.5, 0.5), as a real
rig's encoder lies. (The rest offset `x_zero` the fit adds is not scored.)

The rigs are simulated (tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402
from written import write_json  # noqa: E402

import identification as I  # noqa: E402
from tsa_jax import RigConfig  # noqa: E402
from tsa_jax.synth import SynthConfig, generate  # noqa: E402

RIG = RigConfig(spring_k_n_per_m=4000.0, spring_free_x_m=-0.005)
VALUES = {"c_v": 8.0}
EXAMPLE_TRUTH = Path(__file__).parents[1] / "examples" / "truth" / "example.truth.json"


def example_config(duration: float) -> tuple[SynthConfig, tuple[str, ...]]:
    """The bundled example log's synthetic rig (its truth file) and its effects."""
    doc = json.loads(EXAMPLE_TRUTH.read_text())
    values = {k: v for k, v in doc["truth"]["values"].items() if k != "p0"}
    cfg = SynthConfig(
        rig=RigConfig.from_dict(doc["rig"]), values=values, duration_s=duration, seed=doc["truth"]["seed"]
    )
    return cfg, tuple(doc["effects"])


def _summary(rows, truth, label):
    summary = {}
    for n in rows[0]:
        vals = np.array([r[n][0] for r in rows])
        ses = [r[n][1] for r in rows]
        rel = vals / truth[n] - 1
        entry = {
            "truth": truth[n],
            "bias_rel": float(rel.mean()),
            "bias_rel_se": float(rel.std(ddof=1) / np.sqrt(len(rel))),
            "spread_rel": float(rel.std(ddof=1)),
        }
        if all(s is not None for s in ses):
            ses = np.array(ses)
            entry["coverage_2se"] = float(np.mean(np.abs(vals - truth[n]) <= 2 * ses))
            entry["mean_rel_stderr"] = float(np.mean(ses / np.abs(truth[n])))
            entry["spread_over_stderr"] = float(rel.std(ddof=1) / np.mean(ses / np.abs(truth[n])))
        else:
            entry["coverage_2se"] = None
            entry["not_identifiable_runs"] = int(sum(s is None for s in ses))
        summary[n] = entry
    print(f"\n{label}\n{'param':6s} {'cover 2SE':>9s} {'bias %':>8s} {'+-':>6s} {'spread %':>9s} {'mean SE %':>9s}")
    for n, e in summary.items():
        cov = "-" if e["coverage_2se"] is None else f"{100 * e['coverage_2se']:.0f} %"
        se = e.get("mean_rel_stderr")
        print(
            f"{n:6s} {cov:>9s} {100 * e['bias_rel']:8.3f} {100 * e['bias_rel_se']:6.3f} "
            f"{100 * e['spread_rel']:9.3f} {('%.3f' % (100 * se)) if se else 'n/a':>9s}"
        )
    return summary


def coverage(fits) -> dict:
    """Per parameter over `fits` ({name: (estimate, truth, se or None)}, one per
    rig): {"rigs", "not_identifiable", "within_2se", "median_abs_z", "max_abs_z",
    "median_rel_error"}; z = (estimate - truth) / se where a se is given."""
    out = {}
    for n in fits[0]:
        est, true, se = (np.array([f[n][k] if f[n][k] is not None else np.nan for f in fits]) for k in range(3))
        z = np.abs(est - true)[np.isfinite(se)] / se[np.isfinite(se)]
        out[n] = {
            "rigs": len(fits),
            "not_identifiable": int(np.sum(~np.isfinite(se))),
            "within_2se": int(np.sum(z <= 2)),
            "median_abs_z": float(np.median(z)) if z.size else None,
            "max_abs_z": float(np.max(z)) if z.size else None,
            "median_rel_error": float(np.median(np.abs(est / true - 1))),
        }
    return out


def _errors(res, method: str):
    """`res`'s `Uncertainty` by `method` (the fit's own where it took that one)."""
    return res.uncertainty if method == res.stderr_method else I.uncertainty(res, method=method)


def random_rigs(args) -> dict:
    methods = args.methods.split(",")
    fits, phases, t0 = {m: [] for m in methods}, [], time.perf_counter()
    options = I.FitOptions(
        substeps=args.substeps,
        progress=False,
        every_start=True,
        max_steps=args.max_steps,
        rtol=args.tol,
        atol=args.tol,
    )
    for k in range(args.random_rigs):
        seed = args.seed0 + k
        phases.append(scenarios.x_phase(args.x_phase, seed))
        log, doc = generate(scenarios.effect_free(seed, args.duration, phases[-1]))
        truth = doc["truth"]["values"]
        res = I.fit_logs([log], options=options)
        line = []
        for m in methods:
            se = _errors(res, m).stderr
            fits[m].append({n: (res.values[n], truth[n], se.get(n)) for n in res.free if n in truth})
            z = " ".join(
                f"{n} {(v - t) / s:+.1f}" if s else f"{n} -"
                for n, (v, t, s) in fits[m][-1].items()
                if n in ("J", "r", "k_s")
            )
            line.append(f"{m} {z}" if len(methods) > 1 else z)
        print(f"rig {k + 1:2d}/{args.random_rigs} (seed {seed}): {res.wall_s:5.1f} s; z {'; '.join(line)}", flush=True)
    tables = {m: coverage(fits[m]) for m in methods}
    for m, table in tables.items():
        print(f"\nmethod {m}")
        print(f"{'param':6s} {'within 2SE':>10s} {'n/i':>4s} {'median |z|':>10s} {'max |z|':>8s} {'median err %':>12s}")
        for n, e in table.items():
            med, mx = e["median_abs_z"], e["max_abs_z"]
            print(
                f"{n:6s} {e['within_2se']:>4d}/{e['rigs'] - e['not_identifiable']:<5d} {e['not_identifiable']:>4d} "
                f"{med if med is None else round(med, 2)!s:>10s} {mx if mx is None else round(mx, 1)!s:>8s} "
                f"{100 * e['median_rel_error']:12.3f}"
            )
    table = tables[methods[0]]
    return {
        "random_rigs": args.random_rigs,
        "seeds": [args.seed0, args.seed0 + args.random_rigs - 1],
        "duration_s": args.duration,
        "substeps": args.substeps,
        "x_phase": args.x_phase,
        "x_phases": phases,
        "max_steps": args.max_steps,
        "tol": args.tol,
        "wall_s": time.perf_counter() - t0,
        "methods": methods,
        "coverage": table,
        "coverage_by_method": {m: t for m, t in tables.items() if m != methods[0]},
        "fits": [{n: list(v) for n, v in f.items()} for f in fits[methods[0]]],
        "note": "effect-free synthetic rigs (tsa_jax.synth, experiments/scenarios.py), one fit each from the "
        "fit command's defaults; (estimate, truth, se) per parameter in fits",
    }


def noise_seeds(args) -> dict:
    methods = args.methods.split(",")
    rows = {m: [] for m in methods}
    t0 = time.perf_counter()
    truth = None
    effects = ()
    if args.example:
        base, effects = example_config(args.duration)
    elif args.rig_seed is None:
        base = SynthConfig(rig=RIG, values=VALUES, duration_s=args.duration, seed=2024)
    else:
        base = scenarios.effect_free(args.rig_seed, args.duration)
    phases = []
    for k in range(args.seeds):
        phases.append(scenarios.x_phase(args.x_phase, 1000 + k))
        log, doc = generate(dataclasses.replace(base, noise_seed=1000 + k, x_phase=phases[-1]))
        truth = doc["truth"]["values"]
        rng = np.random.default_rng(5)
        start = None if args.example else {n: truth[n] * (1 + 0.3 * rng.choice([-1.0, 1.0])) for n in I.BASELINE_FREE}
        options = I.FitOptions(substeps=args.substeps, progress=False, every_start=args.example)
        res = I.fit_logs([log], start=start, effects=effects, options=options)
        for m in methods:
            unc = _errors(res, m)
            rows[m].append({n: (res.values[n], unc.stderr.get(n)) for n in res.free if n in truth})
        done = ", ".join(f"{n} {100 * (res.values[n] / truth[n] - 1):+.2f}%" for n in ("R", "K_t", "r", "k_s"))
        print(f"seed {k + 1:2d}/{args.seeds}: loss {res.loss:.3f}, {res.wall_s:5.1f} s; {done}", flush=True)
    by_method = {m: _summary(rows[m], truth, f"method {m}") for m in methods}
    return {
        "seeds": args.seeds,
        "duration_s": args.duration,
        "substeps": args.substeps,
        "rig": base.rig.to_dict(),
        "rig_seed": args.rig_seed,
        "example": args.example,
        "effects": list(effects),
        "x_phase": args.x_phase,
        "x_phases": phases,
        "values": dict(base.values),
        "wall_s": time.perf_counter() - t0,
        "methods": methods,
        "parameters": by_method[methods[0]],
        "by_method": {m: v for m, v in by_method.items() if m != methods[0]},
        "fits": [{n: list(v) for n, v in r.items()} for r in rows[methods[0]]],
        "note": "synthetic rig (tsa_jax.synth); same excitation, noise seeds 1000..; (estimate, se) per "
        "parameter and seed in fits; "
        + ("the nominal start, both starts, as the fit command" if args.example else "start 30 % off"),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--rig-seed", type=int, help="noise seeds of this random rig (scenarios.random_rig) instead")
    p.add_argument("--example", action="store_true", help="noise seeds of the bundled example's rig instead")
    p.add_argument("--random-rigs", type=int, help="instead: this many random effect-free rigs, one fit each")
    p.add_argument("--seed0", type=int, default=8000, help="with --random-rigs: the first rig's seed")
    p.add_argument("--duration", type=float, default=60.0)
    scenarios.add_substeps_option(p)
    defaults = I.FitOptions()
    p.add_argument(
        "--max-steps",
        type=int,
        default=defaults.max_steps,
        help=f"with --random-rigs: optimiser steps per pass (the fit command's {defaults.max_steps})",
    )
    p.add_argument(
        "--tol",
        type=float,
        default=defaults.rtol,
        help=f"with --random-rigs: the optimiser's rtol and atol (the fit command's {defaults.rtol:g})",
    )
    p.add_argument(
        "--x-phase",
        default="0",
        type=scenarios.x_phase_option,
        help="the linear encoder's grid against the true rest, in quanta, or 'random' (per rig, or per noise seed)",
    )
    p.add_argument(
        "--methods", default="hessian", help="uncertainty methods, comma-separated (hessian, cluster, gn, channels)"
    )
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "fit_calibration.json")
    args = p.parse_args(argv)
    if args.random_rigs is not None and args.random_rigs < 2:
        p.error("--random-rigs: at least 2")
    if args.example and (args.rig_seed is not None or args.random_rigs):
        p.error("--example is a rig of its own: not with --rig-seed or --random-rigs")
    if args.seeds < 2 or args.substeps < 1 or args.max_steps < 1 or not args.tol > 0:
        p.error("--seeds must be at least 2, --substeps and --max-steps positive, --tol above 0")
    result = random_rigs(args) if args.random_rigs else noise_seeds(args)
    write_json(args.output, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
