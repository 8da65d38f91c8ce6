"""How far the load moves over a log's validation span, against its sensors' noise.

    python experiments/still_load.py [--rigs 30] [--excitations multisine,steps]
        [--duration 60] [-o PATH]

For random rigs of the blind benchmark's kind (experiments/scenarios.py) and
each excitation (the closed-loop twist multisine; open-loop 3 V voltage steps),
the ratio of each channel's standard deviation over the validation span (the
last 30 %) to the noise level the diagnosis estimates from the log
(`LogData.sigma`): where a load channel's is under `STILL_RATIO` the
diagnosis warns that the load hardly moves (identification/_warnings.py). A
perfect model's nrmse on a channel is 1 / ratio. No fitting; synthetic rigs and
sensors (tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from identification._runtime import configure_jax

configure_jax(cache=False)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scenarios  # noqa: E402

from identification._fitlogs import models_for  # noqa: E402
from identification._locate import CHANNELS  # noqa: E402
from identification._thresholds import STILL_RATIO  # noqa: E402
from identification._warnings import STILL_CHANNELS, still_channels  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

SEED = 9100


def ratios(log) -> tuple[dict, list[str]]:
    """Channel -> validation standard deviation over the log's noise estimate,
    and the load channels the diagnosis calls still (`still_channels`)."""
    (data,) = models_for([log], ())[1]
    noise = dict(zip(CHANNELS, data.sigma, strict=True))
    val = {c: getattr(log, c)[int(round(0.7 * len(log))) :] for c in CHANNELS}
    still = sorted(still_channels({c: val[c] for c in STILL_CHANNELS}, noise))
    return {c: float(np.std(val[c]) / noise[c]) for c in CHANNELS}, still


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rigs", type=int, default=30)
    p.add_argument("--excitations", default="multisine,steps")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "still_load.json")
    args = p.parse_args(argv)
    t0, out = time.perf_counter(), {}
    for exc in args.excitations.split(","):
        rows = []
        for s in range(args.rigs):
            rig, values = scenarios.random_rig(np.random.default_rng(SEED + s))
            cfg = scenarios.config(rig, values, seed=SEED + 100 + s, duration=args.duration)
            log, _ = generate(dataclasses.replace(cfg, excitation=exc))
            r, still = ratios(log)
            rows.append({"rig": s, "ratio": r, "still": still})
            print(f"{exc} rig {s}: " + " ".join(f"{c} {v:.3g}" for c, v in r.items()) + f"  still {still}", flush=True)
        out[exc] = {
            "rigs": rows,
            "min_ratio": {c: min(r["ratio"][c] for r in rows) for c in CHANNELS},
            "warned": sum(bool(r["still"]) for r in rows),
        }
        print(f"{exc}: smallest ratios {out[exc]['min_ratio']}, warned on {out[exc]['warned']}/{len(rows)}")
    doc = {
        "excitations": out,
        "still_ratio": STILL_RATIO,
        "duration_s": args.duration,
        "wall_s": time.perf_counter() - t0,
        "note": "synthetic rigs and sensors (tsa_jax.synth); ratio = the validation span's standard deviation "
        "over the log's noise estimate (LogData.sigma)",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
