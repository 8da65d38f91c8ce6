"""Compile-time benchmark: XLA's CPU fusion emitters on (XLA's default) and off
(the CLI's setting, `identification/_runtime.py`), both at LLVM -O1.

    python experiments/bench_compile.py [--log CSV] [--repeats N] [-o PATH]

Each measurement is a fresh interpreter (XLA reads its flags once per process),
the two settings alternating, `--repeats` of each. In one it compiles, on the
diagnosis's baseline problem of `--log` (the first 70 %, 2 s windows, the
catalogue held by the mask) and on the learned correction's problem, the
Levenberg-Marquardt chunk (`lm_steps`, CHUNK steps) and the window simulation
(`simulate_windows`), then times a chunk (best of three after a first call) and
keeps its sum of squares. The figures are compile and run time per setting
(median over the repeats) and their ratios; the sums of squares of the two
settings are compared too. Synthetic rig, not a real one.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

root = Path(__file__).resolve().parent.parent
OFF = "--xla_cpu_use_fusion_emitters=false"
ON = "--xla_cpu_use_fusion_emitters=true"


def measure(log: str, problem: str) -> dict:
    """One process's figures (run with the flags already in XLA_FLAGS)."""
    from identification._runtime import configure_jax

    configure_jax(cache=False)
    import jax
    import numpy as np

    from identification._correction_stage import correction_problems
    from identification._fit import CHUNK, DEFAULT_OPTIONS, initial_point, lm_init, lm_steps, simulate_windows
    from identification._stage import _mask, _most_active, _problems, catalogue_models
    from tsa_jax.logs import read_log

    o = DEFAULT_OPTIONS
    data = read_log(log)
    models, datas, values, free = catalogue_models(data)
    n, n_train = len(data), int(round(0.7 * len(data)))
    sigma = np.stack([d.sigma for d in datas])
    train, _, _, _ = _problems(models, datas, free, values, o, n_train, n, _mask(free), sigma, _most_active(free))
    y = initial_point(train, values)
    if problem == "correction":
        cp = correction_problems(data, free, values, (), o, n_train, n, sigma)
        train, y = cp.train, (cp.z0, y[1])
    state = lm_init(train, y, o.rtol, o.atol)
    t = time.perf_counter()
    lm_steps.lower(train, y, state, o.rtol, o.atol, CHUNK).compile()
    compile_lm = time.perf_counter() - t
    t = time.perf_counter()
    simulate_windows.lower(train, y[0], y[1]).compile()
    compile_sim = time.perf_counter() - t
    jax.block_until_ready(lm_steps(train, y, state, o.rtol, o.atol, CHUNK))
    runs = []
    for _ in range(3):
        t = time.perf_counter()
        out = jax.block_until_ready(lm_steps(train, y, state, o.rtol, o.atol, CHUNK))
        runs.append(time.perf_counter() - t)
    return {
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "compile_lm_steps_s": compile_lm,
        "compile_simulate_windows_s": compile_sim,
        "run_chunk_s": min(runs),
        "ssq": float(out[2]),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--log", type=Path, default=root / "examples" / "example.csv")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "bench_compile.json")
    p.add_argument("--one", nargs=2, metavar=("LOG", "PROBLEM"), help=argparse.SUPPRESS)  # a child process
    args = p.parse_args()
    if args.one:
        print(json.dumps(measure(*args.one)))
        return
    runs = {}
    for problem in ("baseline", "correction"):
        for k in range(2 * args.repeats):
            tag, flag = ("off", OFF) if k % 2 else ("on", ON)
            env = dict(os.environ, XLA_FLAGS=flag, PYTHONPATH=str(root))
            cmd = [sys.executable, __file__, "--one", str(args.log), problem]
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            got = json.loads(out.stdout.strip().splitlines()[-1])
            runs.setdefault(problem, {}).setdefault(tag, []).append(got)
            print(
                f"{problem} fusion emitters {tag}: "
                + ", ".join(f"{k} {v:.4g}" for k, v in got.items() if k != "xla_flags")
            )
    result = {"log": str(args.log), "repeats": args.repeats, "machine": platform.processor() or platform.machine()}
    result["cpu_count"] = os.cpu_count()
    for problem, by in runs.items():
        med = {
            tag: {k: statistics.median(r[k] for r in rs) for k in rs[0] if k != "xla_flags"} for tag, rs in by.items()
        }
        on, off = med["on"], med["off"]
        result[problem] = {
            "median": med,
            "compile_lm_steps_ratio_on_off": on["compile_lm_steps_s"] / off["compile_lm_steps_s"],
            "compile_simulate_windows_ratio_on_off": on["compile_simulate_windows_s"]
            / off["compile_simulate_windows_s"],
            "run_chunk_ratio_on_off": on["run_chunk_s"] / off["run_chunk_s"],
            "ssq_rel_diff": abs(on["ssq"] - off["ssq"]) / abs(on["ssq"]),
            "runs": by,
        }
        r = result[problem]
        print(
            f"{problem}: lm_steps compiles {r['compile_lm_steps_ratio_on_off']:.2f}x faster with the emitters off, "
            f"simulate_windows {r['compile_simulate_windows_ratio_on_off']:.2f}x; a chunk takes "
            f"{r['run_chunk_ratio_on_off']:.2f}x as long with them on; "
            f"sums of squares differ by {r['ssq_rel_diff']:.1e} relative"
        )
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
