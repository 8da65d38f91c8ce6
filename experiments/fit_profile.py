"""The fit's sum of squares along one parameter, against the quadratic its
standard error implies.

    python experiments/fit_profile.py [--rig-seed 8001] [--param k_s] [--offsets=-10,-5,0,5] [--substeps 20] [-o PATH]

One effect-free random rig of the blind benchmark's kind (experiments/scenarios.py,
as `fit_calibration.py --random-rigs` draws them). The log is fitted with every
parameter free, then again with `--param` held at the truth times (1 + offset %)
and the rest free, from the free optimum. The fits keep the start's noise
weights (no reweighting, so every sum of squares is over the same weights) and
run to tight tolerances. Beside each profile point, the increase a quadratic
bowl would give, from the Gauss-Newton curvature at the free optimum:
delta = s^2 tau (dz / se_z)^2 (the bowl of (A^T A)), with se_z the pooled error (`method="gn"`,
s^2 tau (A^T A)^-1) of the fitted coordinate z (log p) and s, tau its noise
scale and autocorrelation time. Where the measured increase falls far short
of that bowl, the standard error describes only the well the fit sits in;
where a held fit ends far above it close to the optimum (its window states
started afresh), or below the free fit, the sum of squares has other optima
nearby, and which one a fit ends in moves the parameter by more than its error.
The rig is simulated (tsa_jax.synth), not a real one.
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

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402
from written import write_json  # noqa: E402

import identification as I  # noqa: E402
from identification._fit import residuals  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402


def sum_of_squares(res) -> float:
    """Sum of the squared normalised data residuals (no ridge or barrier rows)."""
    n = int(np.prod(res.problem.weight.shape))
    r = np.asarray(residuals(res.solution, res.problem))[:n]
    return float(r @ r)


def pooled_error(gn, param: str) -> tuple[float, float]:
    """(se_z, s^2 tau) from a fit's pooled Gauss-Newton uncertainty `gn`
    (`method="gn"`): `param`'s error in its fitted coordinate z = log p, and
    the scale of the curvature's bowl, whose rise at dz is s^2 tau (dz / se_z)^2."""
    j = gn.names.index(param)
    return math.sqrt(gn.cov_z[j, j]), gn.noise_scale**2 * gn.autocorrelation_time


def held_rise(log, free, base: float, param: str, value: float, options):
    """The fit of `log` with `param` held at `value` and the rest refitted from
    the free fit `free`'s optimum (one start, `options` otherwise; they must keep
    the weights, no reweighting), and the rise of its sum of squares over
    `free`'s, `base`."""
    start = {n: v for n, v in free.values.items() if n != "p0"}
    start[param] = value
    one = dataclasses.replace(options, every_start=False, equation_error_start=False)
    res = I.fit_logs([log], free=tuple(n for n in I.BASELINE_FREE if n != param), start=start, options=one)
    if not np.allclose(np.asarray(res.problem.weight), np.asarray(free.problem.weight)):
        raise RuntimeError("a held fit's weights differ from the free fit's: sums not comparable")
    return res, sum_of_squares(res) - base


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rig-seed", type=int, default=8001)
    p.add_argument("--noise-seed", type=int, default=1000)
    p.add_argument("--param", default="k_s")
    p.add_argument(
        "--offsets",
        default="-10,-7.5,-5,-2.5,0,2.5,5",
        help="percent of the truth, comma-separated (--offsets=-10,0 when the first is negative)",
    )
    p.add_argument("--duration", type=float, default=60.0)
    scenarios.add_substeps_option(p)
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "fit_profile.json")
    args = p.parse_args(argv)
    if args.param not in I.BASELINE_FREE:
        p.error(f"--param: one of {', '.join(I.BASELINE_FREE)}")
    offsets = [float(s) / 100 for s in args.offsets.split(",")]
    log, doc = generate(
        dataclasses.replace(scenarios.effect_free(args.rig_seed, args.duration), noise_seed=args.noise_seed)
    )
    truth = doc["truth"]["values"]
    opts = I.FitOptions(
        substeps=args.substeps, progress=False, every_start=True, reweight=False, rtol=1e-10, atol=1e-10, max_steps=200
    )
    t0 = time.perf_counter()
    free = I.fit_logs([log], options=opts, stderr_method="cluster")  # its "cluster" column: Gauss-Newton's bread
    base = sum_of_squares(free)
    gn = I.uncertainty(free, method="gn")
    se_z, s2tau = pooled_error(gn, args.param)
    z_hat = math.log(free.values[args.param])
    print(
        f"free fit: {args.param} {100 * (free.values[args.param] / truth[args.param] - 1):+.3f} % of the truth, "
        f"gn se {100 * se_z:.3f} %, cluster se "
        f"{100 * free.uncertainty.stderr[args.param] / free.values[args.param]:.3f} %; sum of squares {base:.2f}",
        flush=True,
    )
    points = []
    for d in offsets:
        res, rise = held_rise(log, free, base, args.param, truth[args.param] * (1 + d), opts)
        dz = math.log(truth[args.param] * (1 + d)) - z_hat
        point = {
            "offset": d,
            "delta_sum_of_squares": rise,
            "quadratic_delta": s2tau * (dz / se_z) ** 2,
            "z_from_optimum": dz / se_z,
            "others_rel": {n: res.values[n] / truth[n] - 1 for n in ("J", "r", "K_t")},
        }
        points.append(point)
        print(
            f"{args.param} at {100 * d:+5.1f} % of the truth ({point['z_from_optimum']:+6.1f} gn se from the "
            f"optimum): sum of squares +{point['delta_sum_of_squares']:8.2f}, a quadratic bowl +"
            f"{point['quadratic_delta']:8.2f}",
            flush=True,
        )
    result = {
        "rig_seed": args.rig_seed,
        "noise_seed": args.noise_seed,
        "substeps": args.substeps,
        "param": args.param,
        "truth": truth[args.param],
        "free_estimate": free.values[args.param],
        "gn_rel_stderr": se_z,
        "cluster_stderr": free.uncertainty.stderr[args.param],
        "noise_scale": gn.noise_scale,
        "autocorrelation_time": gn.autocorrelation_time,
        "sum_of_squares": base,
        "points": points,
        "wall_s": time.perf_counter() - t0,
        "note": "effect-free synthetic rig (tsa_jax.synth); start weights kept, tolerances 1e-10",
    }
    write_json(args.output, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
