"""What the fit's revival of collapsed log parameters costs and what it finds.

    python experiments/revival_cost.py RUN.json --cases 6,11,36 [-o PATH]

`fit` descends again, from its optimum, a log parameter that started under
`COLLAPSED` of its scale and is still there (identification/_fit.py), and
since session 30 the learned correction's refits do too (`_full_refit`). The
blind benchmark's cases `--cases` of RUN.json are regenerated (the same seeds)
and each is diagnosed twice in one process, with the revivals and without
them (COLLAPSED 0 switches both off), the order alternating from case to case so that the machine's
drift falls on both; one diagnosis first, not counted, compiles. Reported per
case: seconds, the final model's c_v against the truth, its effects and
validation loss; in all, the ratio of the seconds. Synthetic rigs
(tsa_jax.synth), not real ones.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).parent))
import blind_benchmark as B  # noqa: E402

import identification._fit as F  # noqa: E402
from identification._diagnose import diagnose_log  # noqa: E402
from tsa_jax.synth import generate  # noqa: E402

ON, OFF = F.COLLAPSED, 0.0


def _one(log, name, collapsed) -> dict:
    F.COLLAPSED = collapsed
    t = time.perf_counter()
    rep = diagnose_log(log, name, progress=False)
    return {
        "s": time.perf_counter() - t,
        "c_v": rep["final"]["params"]["c_v"],
        "effects": rep["final"]["effects"],
        "val_loss": rep["final"]["val_loss"],
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a blind benchmark's JSON")
    p.add_argument("--cases", required=True, help="comma-separated case indices")
    p.add_argument("-o", "--output", type=Path, default=Path("experiments/results/revival_cost.json"))
    args = p.parse_args(argv)
    try:
        idx = [int(s) for s in args.cases.split(",")]
    except ValueError:
        p.error(f"--cases: comma-separated integers, not {args.cases!r}")
    jax.config.update("jax_enable_x64", True)
    shape = argparse.Namespace(per_effect=4, controls=6, hidden=2, duration=60.0)
    old, _, recorded = B._recorded(args.run, shape)
    if any(not 0 <= i < len(recorded) for i in idx):
        p.error(f"--cases: {args.run} has cases 0 to {len(recorded) - 1}")
    rows = []
    for n, i in enumerate(idx):
        case, kind, frac, rng = recorded[i]
        cfg, _ = B.draw_case(kind, rng, frac, old["duration_s"], shape.x_phase)
        log, doc = generate(cfg)
        if not rows:
            diagnose_log(log, "compile.csv", progress=False)
        row = {"case": i, "kind": kind, "c_v_true": doc["params"]["c_v"]}
        for c in (ON, OFF) if n % 2 == 0 else (OFF, ON):
            row["with" if c else "without"] = _one(log, f"{kind}.csv", c)
        F.COLLAPSED = ON
        w, wo = row["with"], row["without"]
        print(
            f"[{n + 1}/{len(idx)}] case {i} {kind}: c_v true {row['c_v_true']:.3g}, with {w['c_v']:.3g} "
            f"({w['s']:.1f} s), without {wo['c_v']:.3g} ({wo['s']:.1f} s); "
            f"same effects {w['effects'] == wo['effects']}",
            flush=True,
        )
        rows.append(row)
    on = sum(r["with"]["s"] for r in rows)
    off = sum(r["without"]["s"] for r in rows)
    summary = {"with_s": on, "without_s": off, "ratio": on / off}
    print(f"in all: {on:.1f} s with the revival, {off:.1f} s without, ratio {on / off:.3f}")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    doc = {"run": str(args.run), "collapsed": ON, "cases": rows, "summary": summary, "note": "synthetic rigs"}
    args.output.write_text(json.dumps(doc, indent=1))
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
