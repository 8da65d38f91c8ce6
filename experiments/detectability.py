"""How visible is each catalogue effect at all? Synthetic logs, no fitting.

    python experiments/detectability.py [--rigs 4] [--sizes 7] [--duration 60] [-o PATH]

For random rigs (experiments/scenarios.py) and sizes spread on a log scale from
a third of the blind benchmark's lower bound to three times its upper one, each
log is predicted over its validation span by the true model twice: with the
effect and with the effect switched off (everything else true). The relative
drop of the validation loss between the two is an upper bound on what naming the
effect could gain: a fitted baseline absorbs part of it (a nonlinear stiffness
all of it on these rigs: a refitted linear k_s leaves a stretch error under the
x encoder's step; the blind benchmark's oracle, over the fitted baseline, is the
achievable figure). Where even this bound stays under the acceptance margin
(1 %), no diagnosis can name the effect from such a log. Reported per effect:
that visibility per size (median and range over rigs) and the smallest size
from which the median clears the margin. Synthetic rigs and sensors (tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import dataclasses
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

from identification import validation_loss  # noqa: E402
from identification._thresholds import ACCEPT_REL  # noqa: E402
from tsa_jax._effects import EFFECT_NAMES  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402


def visibility(effect: str, fraction: float, rng: np.random.Generator, duration: float) -> dict:
    """One rig, one size: the validation loss with the true effect and without it."""
    rig, values = scenarios.random_rig(rng)
    lo, hi = scenarios.SIZES[effect][1:3]
    size = scenarios.log_between(lo / 3, 3 * hi, fraction)
    values.update(scenarios.effect_values(effect, size, values, rng))
    seed = int(rng.integers(1 << 31))
    cfg = dataclasses.replace(scenarios.config(rig, values, seed, duration=duration), noise_seed=seed + 1)
    log, truth = generate(cfg)
    true = truth["truth"]["values"]
    on = validation_loss(log, true, (effect,))["val_loss"]
    off = validation_loss(log, true)["val_loss"]
    return {
        "size": size,
        "gain": 1 - on / off,
        "spring_k": rig.spring_k_n_per_m,
        "load_kg": rig.load_mass_kg,
        "k_s": values["k_s"],
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rigs", type=int, default=4, help="random rigs per size")
    p.add_argument("--sizes", type=int, default=7, help="sizes per effect")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=20261213)
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "detectability.json")
    args = p.parse_args(argv)
    if args.rigs < 1 or args.sizes < 2:
        p.error("need at least 1 rig and 2 sizes")
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    out = {}
    for e in EFFECT_NAMES:
        rows = []
        for k in range(args.sizes):
            f = k / (args.sizes - 1)
            cases = [
                visibility(e, f, np.random.default_rng(rng.integers(1 << 63)), args.duration) for _ in range(args.rigs)
            ]
            g = [c["gain"] for c in cases]
            rows.append({"size": cases[0]["size"], "median_gain": float(np.median(g)), "min_gain": min(g),
                         "max_gain": max(g), "rigs": cases})  # fmt: skip
            print(f"{e:22s} {cases[0]['size']:10.4g} {scenarios.SIZES[e][3]:5s} gain median "
                  f"{100 * np.median(g):7.3f} %  [{100 * min(g):.3f}, {100 * max(g):.3f}]", flush=True)  # fmt: skip
        visible = [r["size"] for r in rows if r["median_gain"] > ACCEPT_REL]
        first = scenarios.smallest_from([r["size"] for r in rows], [r["median_gain"] > ACCEPT_REL for r in rows])
        out[e] = {
            "param": scenarios.SIZES[e][0],
            "unit": scenarios.SIZES[e][3],
            "benchmark_range": list(scenarios.SIZES[e][1:3]),
            "visible_from": first,
            "any_visible": bool(visible),
            "sizes": rows,
        }
    result = {
        "what": "validation-loss drop from switching the true effect on, true model otherwise (no fit)",
        "margin": ACCEPT_REL,
        "rigs_per_size": args.rigs,
        "duration_s": args.duration,
        "seed": args.seed,
        "wall_s": time.perf_counter() - t0,
        "effects": out,
        "note": "synthetic rigs and logs (tsa_jax.synth)",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2, default=float) + "\n")
    print("\nsmallest size from which the median gain clears the margin (an upper bound on")
    print("visibility: a fitted baseline absorbs part of the effect) and the benchmark's range:")
    for e, d in out.items():
        lim = "never" if d["visible_from"] is None else f"{d['visible_from']:.3g} {d['unit']}"
        print(f"  {e:22s} {lim:16s} ({d['benchmark_range'][0]:.3g} to {d['benchmark_range'][1]:.3g})")
    print(f"wrote {args.output} ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
