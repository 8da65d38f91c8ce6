"""The fit's two starts weighed against each other (`identification._optima`).

    python experiments/fit_rival.py [--random-rigs 24] [--seed0 8000] [-o PATH]
    python experiments/fit_rival.py --rig-seed 8004 --seeds 6 [-o PATH]

Each log is fitted as `identification fit` fits it (nominal start, both starts,
20 substeps, the encoder grid drawn), effect-free random rigs of the blind
benchmark's kind (experiments/scenarios.py), one log each, or sensor draws
(noise and grid) of one of them. Per log: Vuong's z of the other start's
optimum against the kept one, its likelihood gap per scored sample, and for
J, r, k_s (and K_t, b) the kept and the other optimum's relative errors against
the truth, the error before and after `_optima.widen`, and whether it was
widened. Synthetic rigs (tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402
from written import write_json  # noqa: E402

import identification as I  # noqa: E402
import identification._fitlogs as FL  # noqa: E402
from identification._optima import RIVAL_Z  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

NAMES = ("J", "r", "k_s", "K_t", "b")


def one(cfg) -> dict:
    log, doc = generate(cfg)
    truth = doc["truth"]["values"]
    before = {}
    widen = FL.widen

    def spy(unc, *a, **k):  # the errors as the curvature gives them, then widened
        before.update({n: unc.stderr.get(n) for n in NAMES})
        return widen(unc, *a, **k)

    FL.widen = spy
    try:
        res = I.fit_logs([log], options=I.FitOptions(substeps=20, progress=False, every_start=True))
    finally:
        FL.widen = widen
    rival, unc = res.rival, res.uncertainty
    rel = lambda v, n: float(v / truth[n] - 1)  # noqa: E731
    return {
        "z": rival["z"],
        "nll_per_sample": rival["nll_per_sample"],
        "kept_start": res.start["chosen"],
        "params": {
            n: {
                "kept_rel_error": rel(res.values[n], n),
                "other_rel_error": rel(rival["values"][n], n),
                "stderr_rel_before": before[n] / truth[n] if before[n] else None,
                "stderr_rel": unc.stderr[n] / truth[n] if unc.stderr.get(n) else None,
                "widened": n in unc.widened,
            }
            for n in NAMES
        },
        "wall_s": res.wall_s,
    }


def _line(label, row) -> str:
    p = row["params"]
    parts = []
    for n in ("J", "r", "k_s"):
        e, se = p[n]["kept_rel_error"], p[n]["stderr_rel"]
        star = "*" if p[n]["widened"] else ""
        parts.append(f"{n} {100 * e:+.2f}% (se {100 * se:.2f}%{star}, other {100 * p[n]['other_rel_error']:+.2f}%)")
    return f"{label}: z {row['z']:+.2f}, gap {row['nll_per_sample']:.1e}/sample; " + "; ".join(parts)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--random-rigs", type=int, default=24)
    p.add_argument("--seed0", type=int, default=8000)
    p.add_argument("--rig-seed", type=int, help="instead: sensor draws of this random rig")
    p.add_argument("--seeds", type=int, default=6, help="with --rig-seed: how many draws (noise seeds 1000..)")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "fit_rival.json")
    args = p.parse_args(argv)
    if args.random_rigs < 1 or args.seeds < 1 or not args.duration > 0:
        p.error("--random-rigs and --seeds must be positive, --duration above 0")
    t0, rows = time.perf_counter(), []
    if args.rig_seed is None:
        for seed in range(args.seed0, args.seed0 + args.random_rigs):
            rows.append(
                {"rig_seed": seed, **one(scenarios.effect_free(seed, args.duration, scenarios.x_phase("random", seed)))}
            )
            print(_line(f"rig {seed}", rows[-1]), flush=True)
    else:
        base = scenarios.effect_free(args.rig_seed, args.duration)
        for k in range(args.seeds):
            ns = 1000 + k
            cfg = dataclasses.replace(base, noise_seed=ns, x_phase=scenarios.x_phase("random", ns))
            rows.append({"noise_seed": ns, **one(cfg)})
            print(_line(f"draw {k + 1}", rows[-1]), flush=True)
    told = [r for r in rows if abs(r["z"]) < RIVAL_Z]
    widened = [r for r in rows if any(v["widened"] for v in r["params"].values())]
    covered = {
        n: {
            "before": sum(
                abs(r["params"][n]["kept_rel_error"]) <= 2 * (r["params"][n]["stderr_rel_before"] or 0) for r in rows
            ),
            "after": sum(
                abs(r["params"][n]["kept_rel_error"]) <= 2 * (r["params"][n]["stderr_rel"] or 0) for r in rows
            ),
        }
        for n in NAMES
    }
    print(
        f"{len(rows)} logs: {len(told)} with |z| < {RIVAL_Z}, {len(widened)} widened; within two errors "
        + ", ".join(f"{n} {c['before']} -> {c['after']}" for n, c in covered.items())
    )
    write_json(
        args.output,
        {
            "logs": rows,
            "rival_z": RIVAL_Z,
            "not_told_apart": len(told),
            "widened": len(widened),
            "within_2se": covered,
            "duration_s": args.duration,
            "wall_s": time.perf_counter() - t0,
            "note": "effect-free synthetic rigs (tsa_jax.synth), fitted as the fit command fits; encoder grid drawn",
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
