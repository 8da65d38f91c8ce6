"""How wide the fit's optimum is along k_s, beyond its curvature: a candidate
for honest errors of the string's stiffness, and of J and r along with it
(not used by the fit).

    python experiments/fit_basin.py [--random-rigs 24] [--seed0 8000] [--offsets=-8,-4,-2,2,4,8]
        [--x-phase random] [-o PATH]
    python experiments/fit_basin.py --rig-seed 8004 --seeds 6 [--x-phase random] [-o PATH]

Effect-free random rigs of the blind benchmark's kind (as `fit_calibration.py
--random-rigs`), one log each, or sensor draws (noise, and with `--x-phase
random` the encoder grid) of one of them. Each log is fitted as the fit
command fits it but without reweighting (so that every sum of squares below
is over the same weights), then again with k_s held at the optimum moved by
each offset, in units of its pooled Gauss-Newton error se_z (`method="gn"`,
z = log k_s), the rest descending from the free optimum, its window
corrections included (before session 38 the held fits restarted them from
zero, which alone raised the sum by up to 30). A bowl through the optimum,
delta = a c^2, is fitted to the increases delta of the sum of squares at
offsets c (those above zero; one below is a better optimum nearby, counted).
The curvature's own bowl is s^2 tau c^2, so the basin's error is se_basin =
k_s se_z sqrt(s^2 tau / a); J's and r's are their slopes along the held fits
(least squares through the optimum, d log J / d log k_s) times it. Reported:
how often the truth lies within 2 of the fit command's errors (the sandwich
on the exact Hessian), and within 2 of max(those, basin). Synthetic rigs
(tsa_jax.synth), not real ones.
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
from fit_profile import pooled_error, sum_of_squares  # noqa: E402
from written import write_json  # noqa: E402

import identification as I  # noqa: E402
from identification._fit import fit  # noqa: E402
from identification._fitlogs import models_for  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

ALONG = ("J", "r")  # moved along the held fits with k_s


def held(models, datas, free, param: str, value: float, options):
    """The fit of the log of `models`, `datas` (`models_for`'s) with `param`
    held at `value`, the rest descending from the free fit `free`'s optimum
    with its window corrections (`y0`), the same weights (no reweighting)."""
    start = {**{n: v for n, v in free.values.items() if n != "p0"}, param: value}
    mask = np.array([0.0 if n == param else 1.0 for n in free.free])
    one = dataclasses.replace(options, every_start=False)
    res = fit(models, datas, free.free, start, one, mask=mask, y0=free.solution, label="held")
    if not np.allclose(np.asarray(res.problem.weight), np.asarray(free.problem.weight)):
        raise RuntimeError("a held fit's weights differ from the free fit's: sums not comparable")
    return res


def basin(log, offsets, substeps) -> dict:
    """The fit of `log`, its errors (the command's, gn's, the basin's) and the profile points."""
    opts = I.FitOptions(substeps=substeps, progress=False, every_start=True, reweight=False)
    free = I.fit_logs([log], options=opts)
    base = sum_of_squares(free)
    se_z, s2tau = pooled_error(I.uncertainty(free, method="gn"), "k_s")
    k = free.values["k_s"]
    points, slopes = [], {n: [] for n in ALONG}
    models, datas = models_for([log], free.effects)
    for c in offsets:
        res = held(models, datas, free, "k_s", k * math.exp(c * se_z), opts)
        points.append((c, sum_of_squares(res) - base))
        for n in ALONG:  # d log n per d log k_s, at this offset
            slopes[n].append((c * se_z, math.log(res.values[n] / free.values[n])))
    c, d = (np.array(v) for v in zip(*points, strict=True))
    up = d > 0
    a = float(np.sum(d[up] * c[up] ** 2) / np.sum(c[up] ** 4)) if up.any() else math.nan
    se_basin_z = se_z * math.sqrt(s2tau / a) if a > 0 else None
    out = {
        "k_s": k,
        "s2tau": s2tau,
        "points": points,
        "better_nearby": int(np.sum(~up)),
        "params": {},
    }
    for n in ("k_s", *ALONG):
        if n == "k_s":
            slope = 1.0
        else:
            x, y = (np.array(v) for v in zip(*slopes[n], strict=True))
            slope = float(np.sum(x * y) / np.sum(x * x))
        v = free.values[n]
        out["params"][n] = {
            "value": v,
            "se": free.uncertainty.stderr.get(n),
            "slope": slope,
            "se_basin": abs(slope) * v * se_basin_z if se_basin_z is not None else None,
        }
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--random-rigs", type=int, default=24)
    p.add_argument("--seed0", type=int, default=8000)
    p.add_argument("--rig-seed", type=int, help="instead: sensor draws of this random rig")
    p.add_argument("--seeds", type=int, default=6, help="with --rig-seed: how many draws (noise seeds 1000..)")
    p.add_argument(
        "--offsets",
        default="-8,-4,-2,2,4,8",
        help="k_s offsets in its gn errors, comma-separated (--offsets=-8,8 when the first is negative)",
    )
    p.add_argument(
        "--x-phase",
        default="0",
        type=scenarios.x_phase_option,
        help="the linear encoder's grid against the true rest, in quanta, or 'random' (per log)",
    )
    scenarios.add_substeps_option(p)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "fit_basin.json")
    args = p.parse_args(argv)
    offsets = [float(s) for s in args.offsets.split(",")]
    if args.random_rigs < 1 or args.seeds < 1 or 0.0 in offsets:
        p.error("--random-rigs and --seeds must be positive and --offsets nonzero")
    if args.rig_seed is None:
        cases = [
            (f"rig {s}", scenarios.effect_free(s, args.duration, scenarios.x_phase(args.x_phase, s)))
            for s in range(args.seed0, args.seed0 + args.random_rigs)
        ]
    else:
        base = scenarios.effect_free(args.rig_seed, args.duration)
        cases = [
            (
                f"draw {k + 1}",
                dataclasses.replace(base, noise_seed=1000 + k, x_phase=scenarios.x_phase(args.x_phase, 1000 + k)),
            )
            for k in range(args.seeds)
        ]
    rows, t0 = [], time.perf_counter()
    for label, cfg in cases:
        log, doc = generate(cfg)
        truth = doc["truth"]["values"]
        row = {"case": label, **basin(log, offsets, args.substeps)}
        for n, q in row["params"].items():
            err = q["value"] - truth[n]
            q.update(truth=truth[n], z=err / q["se"] if q["se"] else None)
            q["z_basin"] = err / max(q["se"] or 0.0, q["se_basin"] or 0.0) if (q["se"] or q["se_basin"]) else None
        rows.append(row)
        ks = row["params"]["k_s"]
        print(
            f"{label}: k_s {100 * (ks['value'] / ks['truth'] - 1):+.2f} %, z {ks['z']:+.1f} (command), "
            f"{ks['z_basin']:+.1f} (basin); basin / command {(ks['se_basin'] or math.nan) / ks['se']:.2f}; "
            f"J z {row['params']['J']['z']:+.1f} -> {row['params']['J']['z_basin']:+.1f}, "
            f"r z {row['params']['r']['z']:+.1f} -> {row['params']['r']['z_basin']:+.1f}; "
            f"better optima nearby {row['better_nearby']}",
            flush=True,
        )
    within = {
        n: {
            "command": int(sum(abs(r["params"][n]["z"]) <= 2 for r in rows if r["params"][n]["z"] is not None)),
            "basin": int(
                sum(abs(r["params"][n]["z_basin"]) <= 2 for r in rows if r["params"][n]["z_basin"] is not None)
            ),
        }
        for n in ("k_s", *ALONG)
    }
    ratio = [(r["params"]["k_s"]["se_basin"] or math.nan) / r["params"]["k_s"]["se"] for r in rows]
    result = {
        "cases": len(rows),
        "rig_seed": args.rig_seed,
        "seeds": [args.seed0, args.seed0 + args.random_rigs - 1] if args.rig_seed is None else None,
        "x_phase": args.x_phase,
        "offsets": offsets,
        "substeps": args.substeps,
        "within_2se": within,
        "median_basin_over_command": float(np.nanmedian(ratio)),
        "cases_with_better_optima_nearby": int(sum(r["better_nearby"] > 0 for r in rows)),
        "wall_s": time.perf_counter() - t0,
        "rows": rows,
        "note": "effect-free synthetic rigs (tsa_jax.synth); one fit each, no reweighting; held fits warm "
        "from the free optimum with its window corrections",
    }
    print(
        "within 2 standard errors, command -> max(command, basin): "
        + ", ".join(f"{n} {w['command']} -> {w['basin']}/{len(rows)}" for n, w in within.items())
        + f"; basin / command median {result['median_basin_over_command']:.2f}; a better optimum among the held "
        f"fits on {result['cases_with_better_optima_nearby']}"
    )
    write_json(args.output, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
