"""Simulator benchmark: batched throughput, NumPy and diffrax ratios, gradient time.

    python experiments/bench_sim.py [--quick] [--devices N] [-o PATH]

12 s of a 100 Hz input at 10 substeps (1 kHz). Trajectory-steps per second are
B x 12 000 / wall time of the jitted, vmapped `tsa_jax.simulate` (outputs and
sensor model included), after compilation, best of the repeats. The NumPy twin
(`tsa_jax.numpy_plant`, vectorised over the batch) and diffrax (adaptive
Kvaerno5, one solve per sample interval, at the loosest tolerance whose worst
channel error, in sensor quanta, is no larger than the fast integrator's) run in
the same process, so the ratios share the machine's state.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("--quick", action="store_true", help="reduced run (< 60 s), same keys")
p.add_argument("--devices", type=int, default=os.cpu_count(), help="CPU devices to shard the batch over")
p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "bench_sim.json")
args = p.parse_args()
if args.devices > 1 and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}"
    )

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import tsa_jax as T  # noqa: E402
from tsa_jax.numpy_plant import NumpyTSA  # noqa: E402

DT, SUB, DURATION = 0.01, 10, 12.0
N = int(DURATION / DT)
STEPS = N * SUB
QUANTA = np.array([2 * np.pi / (64 * 19), 1.6e-3, 4e-5, 0.1])  # encoder, current, linear, force


def best_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


def setup(dtype):
    rig = T.Rig.make(n=2, l0=0.5, m=0.5, k_ext=300.0, x_ext=-0.03, dtype=dtype)
    plant = T.TSAPlant(rig)
    params = T.Params.nominal(dtype)
    theta0 = 5 * 2 * np.pi
    F0 = 0.5 * 9.81 + 300.0 * 0.03
    params = params.replace(p0=plant.equilibrium_length(jnp.asarray(theta0, dtype), F0, params))
    tau = plant.string(theta0, 0.0, 0.0, 0.0, params).tau_s
    y0 = jnp.array([theta0, 0.0, tau / params.K_t, 0.0, 0.0], dtype)
    return plant, params, y0


def inputs(batch, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(N) * DT
    amp = rng.uniform(0.8, 1.6, (batch, 1))
    freq = rng.uniform(0.15, 0.4, (batch, 1))
    return amp * np.sin(2 * np.pi * freq * t) + 0.3 * np.sin(2 * np.pi * 1.1 * t) + 0.2


def main():
    repeats = 2 if args.quick else 3
    results = {
        "devices": len(jax.devices()),
        "platform": jax.devices()[0].platform,
        "quick": args.quick,
        "duration_s": DURATION,
        "substeps": SUB,
        "dt": DT,
        "steps_per_trajectory": STEPS,
    }
    print(f"devices: {len(jax.devices())} x {jax.devices()[0].platform}; 12 s at 1 kHz = {STEPS} steps")

    # --- JAX, float32, batched -------------------------------------------------
    plant, params, y0 = setup(jnp.float32)
    # Batches run with the substep loop unrolled (faster for wide batches on CPU),
    # a single trajectory with it rolled (faster alone): see `tsa_jax.simulate`.
    batched = jax.jit(T.sharded_vmap(lambda u: T.simulate(plant, params, u, y0, DT, SUB, unroll=True).outputs))
    single = jax.jit(lambda u: T.simulate(plant, params, u[0], y0, DT, SUB).outputs[None])
    rows = []
    for B in (1, 256, 4096):
        u = jnp.asarray(inputs(B), jnp.float32)
        sim = single if B == 1 else batched
        t0 = time.perf_counter()
        jax.block_until_ready(sim(u))
        compile_s = time.perf_counter() - t0
        wall = best_time(lambda u=u, sim=sim: sim(u), repeats)
        rate = B * STEPS / wall
        results[f"steps_per_s_b{B}"] = rate
        results[f"jax_wall_s_b{B}"] = wall
        results[f"jax_first_call_s_b{B}"] = compile_s
        rows.append((B, wall, rate))
        print(f"JAX float32  B={B:5d}: {wall * 1e3:8.1f} ms  {rate:.3g} traj-steps/s  (first call {compile_s:.1f} s)")

    # --- NumPy, float64, the same integrator vectorised over the batch ---------
    np_plant = NumpyTSA(params.to_dict(), n=2.0, l0=0.5, m=0.5, k_ext=300.0, x_ext=-0.03)
    y0_np = np.asarray(y0, float)
    for B in (1, 256, 4096):
        if args.quick and B == 4096:
            # time a slice and scale: NumPy's cost is linear in samples
            n_quick = 200
            u = inputs(B)[:, :n_quick]
            t0 = time.perf_counter()
            np_plant.simulate(u, y0_np, DT, SUB)
            wall = (time.perf_counter() - t0) * N / n_quick
        else:
            u = inputs(B)
            t0 = time.perf_counter()
            np_plant.simulate(u, y0_np, DT, SUB)
            wall = time.perf_counter() - t0
        results[f"numpy_wall_s_b{B}"] = wall
        results[f"numpy_steps_per_s_b{B}"] = B * STEPS / wall
        results[f"ratio_numpy_b{B}"] = wall / results[f"jax_wall_s_b{B}"]
        print(
            f"NumPy        B={B:5d}: {wall * 1e3:8.1f} ms  {B * STEPS / wall:.3g} traj-steps/s  "
            f"-> JAX is {results[f'ratio_numpy_b{B}']:.1f}x faster"
        )

    # --- diffrax at matched accuracy, float64, one trajectory -------------------
    with jax.enable_x64(True):
        plant64, params64, y064 = setup(jnp.float64)
        u1 = jnp.asarray(inputs(1)[0])
        fast = eqx.filter_jit(lambda p, u: T.simulate(plant64, p, u, y064, DT, SUB).outputs)
        ref_tight = T.simulate_reference(plant64, params64, u1, y064, DT, rtol=1e-10, atol=1e-12).outputs

        def error(out):
            """Worst channel error in units of its sensor's quantum (theta, i, x, f)."""
            return float((jnp.abs(out - ref_tight).max(axis=0) / QUANTA).max())

        fast_out = fast(params64, u1)
        fast_err = error(fast_out)
        fast_wall = best_time(lambda: fast(params64, u1), repeats + 2)
        chosen = None
        for rtol in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
            solve = eqx.filter_jit(
                lambda p, u, rtol=rtol: (
                    T.simulate_reference(plant64, p, u, y064, DT, rtol=rtol, atol=rtol * 1e-3).outputs
                )
            )
            err = error(solve(params64, u1))
            print(f"diffrax rtol={rtol:.0e}: worst error {err:.4f} quanta (fast integrator: {fast_err:.4f})")
            if err <= fast_err:
                chosen = (rtol, err, best_time(lambda solve=solve: solve(params64, u1), repeats))
                break
        if chosen is None:
            raise RuntimeError("no diffrax tolerance matched the fast integrator's accuracy")
        rtol, err, dfx_wall = chosen
        results.update(
            fast_single_f64_wall_s=fast_wall,
            fast_error_quanta=fast_err,
            diffrax_rtol=rtol,
            diffrax_error_quanta=err,
            diffrax_single_wall_s=dfx_wall,
            ratio_diffrax_single=dfx_wall / fast_wall,
        )
        print(
            f"single 12 s trajectory, float64: fast {fast_wall * 1e3:.1f} ms, diffrax (rtol {rtol:.0e}) "
            f"{dfx_wall * 1e3:.1f} ms -> {dfx_wall / fast_wall:.0f}x"
        )

    # --- gradient of a 12 s loss, float32 ----------------------------------------
    u1 = jnp.asarray(inputs(1)[0], jnp.float32)
    target = T.simulate(plant, params.replace(k_s=4.4e4, R=10.0), u1, y0, DT, SUB).outputs
    sigma = jnp.array([5e-3, 1e-2, 4e-5, 0.1], jnp.float32)

    def loss(p):
        return jnp.sum(((T.simulate(plant, p, u1, y0, DT, SUB).outputs - target) / sigma) ** 2)

    grad = jax.jit(jax.grad(loss))
    t0 = time.perf_counter()
    jax.block_until_ready(grad(params))
    grad_compile = time.perf_counter() - t0
    grad_s = best_time(lambda: grad(params), repeats + 2)
    results.update(grad_12s_s=grad_s, grad_12s_first_call_s=grad_compile)
    print(f"gradient of a 12 s loss (20 parameters, float32): {grad_s * 1e3:.1f} ms (first call {grad_compile:.1f} s)")

    targets = {
        "steps_per_s_b4096 >= 1e8": results["steps_per_s_b4096"] >= 1e8,
        "ratio_numpy_b4096 >= 5": results["ratio_numpy_b4096"] >= 5,
        "ratio_diffrax_single >= 100": results["ratio_diffrax_single"] >= 100,
        "grad_12s_s <= 0.2": results["grad_12s_s"] <= 0.2,
    }
    results["targets_met"] = targets
    for k, ok in targets.items():
        print(f"  {'met ' if ok else 'MISS'} {k}")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
