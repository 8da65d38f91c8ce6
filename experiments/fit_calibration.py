"""Calibration of the fit's standard errors: 20 noise seeds of one synthetic rig.

    python experiments/fit_calibration.py [--seeds 20] [--methods cluster,gn,channels] [-o PATH]

The same rig, excitation and start (30 % off the truth); only the sensor noise
differs between runs. For each parameter: how often the truth lies within +-2
standard errors (target 85-99 %), the mean relative error (bias) and its
standard error across seeds, and the mean relative standard error; for each
of `--methods` of `uncertainty` on the same fits (the first, the fit
command's cluster sandwich, in `parameters`, the others in `by_method`). The
rig is simulated (tsa_jax.synth), not a real one.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import identification as I  # noqa: E402
from tsa_jax import RigConfig  # noqa: E402
from tsa_jax.synth import SynthConfig, generate  # noqa: E402

RIG = RigConfig(spring_k_n_per_m=4000.0, spring_free_x_m=-0.005)
VALUES = {"c_v": 8.0}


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


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--methods", default="cluster", help="uncertainty methods, comma-separated (cluster, gn, channels)")
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "fit_calibration.json")
    args = p.parse_args(argv)
    methods = args.methods.split(",")
    rows = {m: [] for m in methods}
    t0 = time.perf_counter()
    truth = None
    for k in range(args.seeds):
        log, doc = generate(
            SynthConfig(rig=RIG, values=VALUES, duration_s=args.duration, seed=2024, noise_seed=1000 + k)
        )
        truth = doc["truth"]["values"]
        rng = np.random.default_rng(5)
        start = {n: truth[n] * (1 + 0.3 * rng.choice([-1.0, 1.0])) for n in I.BASELINE_FREE}
        res = I.fit_logs([log], start=start, options=I.FitOptions(progress=False))
        for m in methods:
            unc = res.uncertainty if m == "cluster" else I.uncertainty(res, method=m)
            rows[m].append({n: (res.values[n], unc.stderr.get(n)) for n in res.free})
        done = ", ".join(f"{n} {100 * (res.values[n] / truth[n] - 1):+.2f}%" for n in ("R", "K_t", "r", "k_s"))
        print(f"seed {k + 1:2d}/{args.seeds}: loss {res.loss:.3f}, {res.wall_s:5.1f} s; {done}", flush=True)
    by_method = {m: _summary(rows[m], truth, f"method {m}") for m in methods}
    result = {
        "seeds": args.seeds,
        "duration_s": args.duration,
        "rig": RIG.to_dict(),
        "values": VALUES,
        "wall_s": time.perf_counter() - t0,
        "methods": methods,
        "parameters": by_method[methods[0]],
        "by_method": {m: v for m, v in by_method.items() if m != methods[0]},
        "note": "synthetic rig (tsa_jax.synth); same excitation, noise seeds 1000..; start 30 % off",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
