"""Tuning benchmark: batched closed loops and the NumPy controller's step time.

    python experiments/bench_tune.py [--quick] [--devices N] [-o PATH]

1. 1e4 gain sets of the corrected ARC x 12 s closed loop at 1 kHz (control and
   plant at 1 ms: 12 000 steps each), example rig, quantised and noisy sensors,
   float32, vmapped and sharded over the CPU devices: wall time after
   compilation (target <= 30 s on 2 cores) and trajectory-steps per second.
   The same batch at 100 Hz control (10 plant substeps), and, to say what bounds
   the time, the seed-faithful ARC, the LQR and the plant alone (open loop,
   constant voltage) on a smaller batch.
2. The NumPy runtime (`tsa_jax.hil.controllers`): time of `ctrl.step` over a
   recorded 12 s closed loop at 1 kHz, per kind (target <= 20 us median).
Writes experiments/results/bench_tune.json. Everything runs in simulation.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("--quick", action="store_true", help="2 000 gain sets instead of 10 000 (same keys)")
p.add_argument("--devices", type=int, default=os.cpu_count(), help="CPU devices to shard the batch over")
p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "bench_tune.json")
args = p.parse_args()
if args.devices > 1 and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}"
    )

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import tsa_jax as T  # noqa: E402
from tsa_jax.control import from_document, simulate  # noqa: E402
from tsa_jax.control.scenario import example_rig  # noqa: E402
from tsa_jax.hil.controllers import load_controller  # noqa: E402
from tsa_jax.paramsfile import read_params  # noqa: E402
from tsa_jax.tune import build, candidates, evaluate_gain_sets  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DURATION = 12.0


def problem(kind, rate, dtype=jnp.float32):
    values = read_params(ROOT / "examples/truth/example.truth.json")["values"]
    return build(
        kind,
        values,
        example_rig(),
        rate_hz=rate,
        n_plants=1,
        seed=0,
        dtype=dtype,
        reference={"period_s": DURATION, "duration_s": DURATION},
    )


def batch_run(kind, rate, n, chunk):
    """Compile, then time `n` gain sets x 12 s (one chunk compiled, reused)."""
    pr = problem(kind, rate)
    gains = candidates(pr, n, seed=1)
    warm = {k: v[:chunk] for k, v in gains.items()}
    t0 = time.perf_counter()
    evaluate_gain_sets(pr, warm, chunk=chunk, progress=False)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    J, m = evaluate_gain_sets(pr, gains, chunk=chunk, progress=not args.quick)
    wall = time.perf_counter() - t0
    steps = n * pr.ref.shape[0] * pr.substeps
    return {
        "kind": kind,
        "rate_hz": rate,
        "gain_sets": n,
        "chunk": chunk,
        "plant_substeps": pr.substeps,
        "wall_s": wall,
        "first_chunk_s_incl_compile": first,
        "trajectory_steps_per_s": steps / wall,
        "control_steps_per_s": n * pr.ref.shape[0] / wall,
        "finite_fraction": float(np.isfinite(J).mean()),
        "median_max_err_mm": float(np.nanmedian(m["max_err"]) * 1e3),
    }


def plant_alone(n, rate):
    pr = problem("lqr", rate)
    steps = pr.ref.shape[0]
    u = jnp.full((steps,), 1.0, jnp.float32)
    params = jax.tree_util.tree_map(lambda a: a[0], pr.params)
    y0 = jnp.stack([c[0] for c in pr.y0])
    sim = jax.jit(
        T.sharded_vmap(
            lambda k: T.simulate_states(pr.plant, params, u * k, y0, pr.dt, pr.substeps, checkpoint=False)[-1]
        )
    )
    k = jnp.linspace(0.9, 1.1, n, dtype=jnp.float32)
    jax.block_until_ready(sim(k))
    t0 = time.perf_counter()
    jax.block_until_ready(sim(k))
    wall = time.perf_counter() - t0
    return {"gain_sets": n, "wall_s": wall, "trajectory_steps_per_s": n * steps * pr.substeps / wall}


def numpy_step_times(kind, rate=1000.0):
    """Median, p99 and mean of `ctrl.step` [us] over a recorded closed loop."""
    with jax.enable_x64(True):
        pr = problem(kind, rate, jnp.float64)
        doc = pr.doc
        params = jax.tree_util.tree_map(lambda a: a[0], pr.params)
        y0 = tuple(c[0] for c in pr.y0)
        cl, _ = simulate(
            from_document(doc, jnp.float64),
            pr.plant,
            params,
            y0,
            pr.ref,
            pr.dt,
            pr.substeps,
            pr.quanta,
            pr.noise,
        )
        meas, ref = np.asarray(cl.meas), np.asarray(pr.ref)
    ctrl = load_controller(json.loads(json.dumps(doc)))
    rows = [
        (
            {"t": k / rate, "theta": float(m[0]), "i": float(m[1]), "x": float(m[2]), "f": float(m[3])},
            {"x": float(r[0]), "dx": float(r[1]), "ddx": float(r[2])},
        )
        for k, (m, r) in enumerate(zip(meas, ref, strict=True))
    ]
    ctrl.reset(rows[0][0])
    times = np.empty(len(rows))
    clock = time.perf_counter_ns
    for k, (m, r) in enumerate(rows):
        t0 = clock()
        ctrl.step(m, r)
        times[k] = clock() - t0
    us = times / 1e3
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "mean_us": float(us.mean()),
        "steps": len(rows),
    }


def main():
    n = 2000 if args.quick else 10_000
    ndev = len(jax.devices())
    chunk = int(math.ceil(min(n, 2500) / ndev) * ndev)
    res = {
        "devices": ndev,
        "platform": jax.devices()[0].platform,
        "cpu_count": os.cpu_count(),
        "quick": args.quick,
        "duration_s": DURATION,
        "dtype": "float32",
        "simulated": "closed loops of the simulator (tsa_jax), no rig",
        "load_average_at_start": os.getloadavg(),
    }
    print(f"devices: {ndev} x {res['platform']}; {n} gain sets x {DURATION:g} s")
    main_run = batch_run("arc", 1000.0, n, chunk)
    res["arc_1khz"] = main_run
    print(
        f"ARC 1 kHz:   {main_run['wall_s']:.1f} s for {n} x 12 000 steps -> "
        f"{main_run['trajectory_steps_per_s']:.3g} traj-steps/s "
        f"(first chunk {main_run['first_chunk_s_incl_compile']:.0f} s)"
    )
    r100 = batch_run("arc", 100.0, n, chunk)
    res["arc_100hz"] = r100
    print(
        f"ARC 100 Hz:  {r100['wall_s']:.1f} s ({r100['control_steps_per_s']:.3g} control-steps/s, "
        f"{r100['trajectory_steps_per_s']:.3g} plant-steps/s)"
    )
    small = int(math.ceil(2000 / ndev) * ndev)
    for kind in ("arc_seed", "lqr"):
        r = batch_run(kind, 1000.0, small, small)
        res[f"{kind}_1khz"] = r
        print(f"{kind} 1 kHz: {r['trajectory_steps_per_s']:.3g} traj-steps/s ({small} gain sets)")
    pa = plant_alone(small, 1000.0)
    res["plant_alone_1khz"] = pa
    print(f"plant alone 1 kHz: {pa['trajectory_steps_per_s']:.3g} traj-steps/s ({small} trajectories)")
    res["arc_cost_over_plant"] = pa["trajectory_steps_per_s"] / main_run["trajectory_steps_per_s"]
    for kind in ("arc", "arc_seed", "lqr"):
        s = numpy_step_times(kind)
        res[f"numpy_step_{kind}"] = s
        print(f"NumPy {kind:8s} step: median {s['median_us']:.1f} us, p99 {s['p99_us']:.1f} us")
    res["load_average_at_end"] = os.getloadavg()
    res["targets_met"] = {
        "1e4 x 12 s at 1 kHz <= 30 s": (not args.quick) and main_run["wall_s"] <= 30.0,
        "NumPy ARC step median <= 20 us": res["numpy_step_arc"]["median_us"] <= 20.0,
    }
    for k, ok in res["targets_met"].items():
        print(f"  {'met ' if ok else 'MISS'} {k}")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
