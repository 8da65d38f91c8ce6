"""Calibrate the diagnosis' acceptance thresholds on effect-free synthetic logs.

    python experiments/calibrate_diagnose.py [--logs 12] [--seed0 5000] [--catalogue-only] [--x-phase random] [-o PATH]

Random rigs (experiments/scenarios.py) with nothing missing from the baseline;
for each: the best candidate's validation-loss improvement, the strongest
residual pattern left after the catalogue stage, and the improvement of the
learned correction (forced to run). Noise alone produced these; the thresholds
in identification/_thresholds.py sit above them (printed as suggestions). Seeds
5000.. are used here only; the blind benchmark draws its own at run time.
`--catalogue-only` skips the forced correction (about a tenth of the time per
log), for many logs' worth of the candidates' spurious gains. `--x-phase`:
the linear encoder's grid against the rest, in quanta, or `random` per log
(`scenarios.x_phase`; default 0, a grid point on it, as the blind benchmark).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from identification._runtime import configure_jax

# as the CLI runs (-O1, float64); no persistent cache, so that each run's
# timings include compiling
configure_jax(cache=False)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402

from identification._diagnose import diagnose_log  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--logs", type=int, default=12)
    p.add_argument("--seed0", type=int, default=5000, help="first log's seed (log k: seed0 + k)")
    p.add_argument("--catalogue-only", action="store_true", help="do not force the learned correction")
    p.add_argument(
        "--x-phase",
        default="0",
        type=scenarios.x_phase_option,
        help="the x encoder's grid against the rest, in quanta, or 'random'",
    )
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "calibrate_diagnose.json")
    args = p.parse_args(argv)
    rows = []
    t0 = time.perf_counter()
    for k in range(args.logs):
        seed = args.seed0 + k
        phase = scenarios.x_phase(args.x_phase, seed)
        log, _ = generate(scenarios.effect_free(seed, x_phase=phase))
        rep = diagnose_log(log, f"control-{k}", progress=False, force_correction=not args.catalogue_only)
        st = rep["statistics"]
        rows.append(
            {
                "seed": seed,
                "x_phase": phase,
                "best_gain": st["best_gain"],
                "best": max(rep["findings"], key=lambda f: f["improvement"])["effect"],
                "structure_z_baseline": st["structure_z_baseline"],
                "structure_z_final": st["structure_z_final"],
                "pattern": st["strongest_final_pattern"],
                "correction_gain": st["correction_gain"],
                # mismatches the report lists (|z| > REPORT_Z): on these logs, false ones
                "mismatches": len(rep["mismatch"]),
                "accepted": rep["final"]["effects"],
                # present where a pair was fitted: forward selection, or the two leaders together
                "pair_stage_s": rep["timing_s"].get("second_effect_s"),
                # what the baseline's check did (None: its training span predicted within HIDDEN_NRMSE)
                "baseline_second_path": rep["statistics"]["baseline_second_path"],
                "wall_s": rep["timing_s"]["total_s"],
            }
        )
        r = rows[-1]
        print(
            f"control {k + 1}/{args.logs}: best {r['best']} {100 * r['best_gain']:+.2f} %, structure z "
            f"{r['structure_z_final']:.1f} ({r['pattern']}), correction {100 * (r['correction_gain'] or 0):+.2f} %, "
            f"accepted {', '.join(r['accepted']) or 'none'}, {r['wall_s']:.0f} s",
            flush=True,
        )
    g = np.array([r["best_gain"] for r in rows])
    z = np.array([r["structure_z_final"] for r in rows])
    c = np.array([r["correction_gain"] for r in rows if r["correction_gain"] is not None])
    suggest = {
        # five times the largest gain noise gave (identification/_thresholds.py)
        "accept": float(5 * g.max()),
        "structure_z": float(1.25 * z.max()),
        "correction": float(max(1.5 * c.max(), 0.05)) if c.size else None,
    }
    out = {
        "logs": rows,
        "max_best_gain": float(g.max()),
        "max_structure_z": float(z.max()),
        "max_correction_gain": float(c.max()) if c.size else None,
        "logs_with_mismatch_reported": sum(r["mismatches"] > 0 for r in rows),
        "suggested_thresholds": suggest,
        "wall_s": time.perf_counter() - t0,
        "best_gain_quantiles": {q: float(np.quantile(g, float(q))) for q in ("0.5", "0.9")},
        "catalogue_only": args.catalogue_only,
        "x_phase": args.x_phase,
        "seeds": [args.seed0, args.seed0 + args.logs - 1],
        "note": "effect-free synthetic logs (tsa_jax.synth), random rigs",
    }
    print(json.dumps({k: v for k, v in out.items() if k != "logs"}, indent=2))
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
