"""How wide the fit's optimum is along k_s, beyond its curvature: a candidate
for honest errors of the string's stiffness (not used by the fit).

    python experiments/fit_basin.py [--random-rigs 24] [--seed0 8000] [--offsets=-8,-4,-2,2,4,8] [-o PATH]

Effect-free random rigs of the blind benchmark's kind (as `fit_calibration.py
--random-rigs`). Each log is fitted (the fit command's substeps and starts, no
reweighting, so that every sum of squares below is over the same weights), then
again with k_s held at the optimum moved by each offset, in units of its pooled
Gauss-Newton error se_z (`method="gn"`, z = log k_s), the rest refitted from
the optimum. A bowl through the optimum, delta = a c^2, is fitted to the
increases delta of the sum of squares at offsets c (those above zero; one below
is a better optimum nearby, counted). The curvature's own bowl is s^2 tau c^2,
so the basin's error is se_basin = k_s se_z sqrt(s^2 tau / a). Reported: how
often the truth lies within 2 cluster standard errors (the fit command's), and
within 2 of max(cluster, basin). Synthetic rigs (tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402
from fit_profile import held_rise, pooled_error, sum_of_squares  # noqa: E402
from written import write_json  # noqa: E402

import identification as I  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402


def basin(log, offsets, substeps) -> dict:
    """The fit of `log`, its k_s errors (cluster, gn, basin) and the profile points."""
    opts = I.FitOptions(substeps=substeps, progress=False, every_start=True, reweight=False)
    free = I.fit_logs([log], options=opts, stderr_method="cluster")  # its "cluster" column: Gauss-Newton's bread
    base = sum_of_squares(free)
    se_z, s2tau = pooled_error(I.uncertainty(free, method="gn"), "k_s")
    points = [(c, held_rise(log, free, base, "k_s", free.values["k_s"] * math.exp(c * se_z), opts)[1]) for c in offsets]
    c, d = (np.array(v) for v in zip(*points, strict=True))
    up = d > 0
    a = float(np.sum(d[up] * c[up] ** 2) / np.sum(c[up] ** 4)) if up.any() else math.nan
    k = free.values["k_s"]
    return {
        "k_s": k,
        "se_cluster": free.uncertainty.stderr["k_s"],
        "se_gn": k * se_z,
        "se_basin": k * se_z * math.sqrt(s2tau / a) if a > 0 else None,
        "s2tau": s2tau,
        "points": points,
        "better_nearby": int(np.sum(~up)),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--random-rigs", type=int, default=24)
    p.add_argument("--seed0", type=int, default=8000)
    p.add_argument(
        "--offsets",
        default="-8,-4,-2,2,4,8",
        help="k_s offsets in its gn errors, comma-separated (--offsets=-8,8 when the first is negative)",
    )
    scenarios.add_substeps_option(p)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "fit_basin.json")
    args = p.parse_args(argv)
    offsets = [float(s) for s in args.offsets.split(",")]
    if args.random_rigs < 1 or 0.0 in offsets:
        p.error("--random-rigs must be positive and --offsets nonzero")
    rows, t0 = [], time.perf_counter()
    for k in range(args.random_rigs):
        seed = args.seed0 + k
        log, doc = generate(scenarios.effect_free(seed, args.duration))
        row = {"seed": seed, "truth": doc["truth"]["values"]["k_s"], **basin(log, offsets, args.substeps)}
        err = row["k_s"] - row["truth"]
        row["z_cluster"] = err / row["se_cluster"]
        row["z_basin"] = err / max(row["se_cluster"], row["se_basin"] or 0.0)
        rows.append(row)
        print(
            f"rig {k + 1:2d}/{args.random_rigs} (seed {seed}): k_s {100 * err / row['truth']:+.2f} %, z "
            f"{row['z_cluster']:+.1f} (cluster), {row['z_basin']:+.1f} (basin); basin / cluster "
            f"{(row['se_basin'] or math.nan) / row['se_cluster']:.2f}; better optima nearby {row['better_nearby']}",
            flush=True,
        )
    result = {
        "random_rigs": args.random_rigs,
        "seeds": [args.seed0, args.seed0 + args.random_rigs - 1],
        "offsets": offsets,
        "substeps": args.substeps,
        "within_2se_cluster": int(sum(abs(r["z_cluster"]) <= 2 for r in rows)),
        "within_2se_basin": int(sum(abs(r["z_basin"]) <= 2 for r in rows)),
        "median_basin_over_cluster": float(np.median([(r["se_basin"] or math.nan) / r["se_cluster"] for r in rows])),
        "rigs_with_better_optima_nearby": int(sum(r["better_nearby"] > 0 for r in rows)),
        "wall_s": time.perf_counter() - t0,
        "rows": rows,
        "note": "effect-free synthetic rigs (tsa_jax.synth); one fit each, no reweighting",
    }
    print(
        f"k_s within 2 standard errors: cluster {result['within_2se_cluster']}/{len(rows)}, max(cluster, basin) "
        f"{result['within_2se_basin']}/{len(rows)}; basin / cluster median {result['median_basin_over_cluster']:.2f}; "
        f"a better optimum among the held fits on {result['rigs_with_better_optima_nearby']}"
    )
    write_json(args.output, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
