"""Jacobian benchmark: the optimiser's dense Jacobian against the structured one.

    python experiments/bench_jacobian.py [--log CSV] [--steps N] [-o PATH]

The problem is the diagnosis's baseline fit of the bundled example (60 s at 100
Hz; the first 70 % cut into 2 s windows, each with 4 free initial-state
nuisances; the baseline's parameters free and the catalogue's held by the
mask), at its start values. Each Levenberg-Marquardt trial materialises the
Jacobian column by column; with `residuals` that is one pass through the
linearised simulation per column (F + W N), with `structured_residuals` the
columns come from one forward pass of F + N tangents per linearisation point
and every trial is a matrix product (`identification/_fit.py::_columns`).
Both run in this one process, after compilation, best of `--repeats`; the two
solvers' paths are compared as well (same steps, same sums of squares).

Then the structured Jacobian over the active columns only (`Problem.columns`,
as the diagnosis sets it: a held parameter's column is zero, so only the
tangents of active ones are taken) against all of them, on that problem and on
the learned correction's (the catalogue's and all four groups' weights in `z`,
one group active: load friction, the largest).

Last, the correction's feature library as it is (hats summed by interpolation,
the bumps' derivative by hand, held centres not differentiated:
`identification/_correction.py`) against the plain sums of its K hats and
bumps that JAX differentiates by its own rules, on that problem with the
load-friction group's weights nonzero (the mask holds the other groups' at
zero; their hats and bumps are evaluated all the same).

Last, the Levenberg-Marquardt step's linear solve: QR of the damped Jacobian
(optimistix's default), the same QR with the window nuisances eliminated
window by window (`identification/_window_qr.py`, which the fits use) and
Cholesky on the normal equations, on both problems, with the Jacobian's
condition number (why the fits keep QR: `identification/_fit.py::_lm`).
Synthetic rig, not a real one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path
from unittest import mock

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
root = Path(__file__).resolve().parent.parent
p.add_argument("--log", type=Path, default=root / "examples" / "example.csv")
p.add_argument("--steps", type=int, default=10, help="Levenberg-Marquardt steps timed per solver")
p.add_argument("--repeats", type=int, default=3)
p.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "bench_jacobian.json")
args = p.parse_args()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import lineax as lx  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402

import identification._correction_stage as C  # noqa: E402
from identification._correction import FeatureLibrary, _bumps, _hats  # noqa: E402
from identification._correction_stage import correction_problems, group_masks  # noqa: E402
from identification._fit import DEFAULT_OPTIONS, active_basis, initial_point, residuals, structured_residuals  # noqa: E402
from identification._stage import _mask, _most_active, _problems, catalogue_models  # noqa: E402
from identification._window_qr import WindowQR  # noqa: E402
from tsa_jax._effects import OMEGA_EPS, V_EPS  # noqa: E402
from tsa_jax.logs import read_log  # noqa: E402


def best_of(f, *a):
    out = jax.block_until_ready(f(*a))  # compiles
    times = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(f(*a))
        times.append(time.perf_counter() - t)
    return min(times), out


log = read_log(args.log)
models, datas, values, free = catalogue_models(log)
n, n_train = len(log), int(round(0.7 * len(log)))
sigma = np.stack([d.sigma for d in datas])
train, _, _, _ = _problems(models, datas, free, values, DEFAULT_OPTIONS, n_train, n, _mask(free), sigma)
y0 = initial_point(train, values)
W, N = y0[1].shape
F = len(free)

dense_jac = eqx.filter_jit(lambda y, q: jax.jacfwd(residuals)(y, q))
struct_jac = eqx.filter_jit(lambda y, q: jax.jacfwd(structured_residuals)(y, q))
t_dense_jac, Jd = best_of(dense_jac, y0, train)
t_struct_jac, Js = best_of(struct_jac, y0, train)
jac_diff = max(float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(a))) for a, b in zip(Jd, Js, strict=True))


def solver(fn, linear_solver=None):
    lm = optx.LevenbergMarquardt(
        rtol=DEFAULT_OPTIONS.rtol, atol=DEFAULT_OPTIONS.atol, linear_solver=linear_solver or lx.QR()
    )

    @eqx.filter_jit
    def run(y, q):
        sol = optx.least_squares(fn, lm, y, args=q, max_steps=args.steps, throw=False)
        r = residuals(sol.value, q)
        return sol.value, jnp.sum(r * r), sol.stats["num_steps"]

    return run


t_dense_lm, (yd, ssq_d, steps_d) = best_of(solver(lambda y, q: residuals(y, q)), y0, train)
structured_lm = solver(lambda y, q: structured_residuals(y, q))
t_struct_lm, (ys, ssq_s, steps_s) = best_of(structured_lm, y0, train)
ssq0 = float(jnp.sum(residuals(y0, train) ** 2))


def active_vs_all(problem, y):
    """Jacobian and LM steps with `problem.columns` against all columns."""
    every = dataclasses.replace(problem, columns=None)
    t_all, J_all = best_of(struct_jac, y, every)
    t_act, J_act = best_of(struct_jac, y, problem)
    diff = float(jnp.max(jnp.abs(J_all[0] - J_act[0])) / jnp.max(jnp.abs(J_all[0])))
    t_all_lm, (_, ssq_all, _) = best_of(structured_lm, y, every)
    t_act_lm, (_, ssq_act, _) = best_of(structured_lm, y, problem)
    return {
        "tangents_all": len(problem.free) + N,
        "tangents_active": problem.columns + N,
        "jacobian_all_s": t_all,
        "jacobian_active_s": t_act,
        "jacobian_speedup": t_all / t_act,
        "jacobian_max_rel_diff": diff,
        "lm_all_s": t_all_lm,
        "lm_active_s": t_act_lm,
        "lm_speedup": t_all_lm / t_act_lm,
        "ssq_all": float(ssq_all),
        "ssq_active": float(ssq_act),
    }


baseline_active = active_vs_all(dataclasses.replace(train, columns=_most_active(free)), y0)
cp = correction_problems(log, free, values, (), DEFAULT_OPTIONS, n_train, n, sigma)
group = "load_friction"
mask_c = jnp.asarray(group_masks(cp, F, (group,))[0], cp.train.mask.dtype)
assert float(jnp.sum(mask_c[F:])) > 0, group
# every weight 0.01 of its scale; the mask makes only the group's act
y_c = (cp.z0.at[F:].set(0.01), jnp.zeros_like(y0[1]))
correction_active = active_vs_all(eqx.tree_at(lambda q: q.mask, cp.train, mask_c), (cp.z0, jnp.zeros_like(y0[1])))


@dataclasses.dataclass(frozen=True)
class PlainLibrary(FeatureLibrary):
    """The same force and torque as the sums of the K hats and bumps."""

    def __call__(self, theta, omega, x, v, w):
        sx, sxw, st, stw, fx, fxw, ft, ftw, a, b, c, d = self.split(w)
        h_x, g_x = jnp.sum(_hats(x, sx, sxw[0]) * a, -1), jnp.sum(_bumps(x, fx, fxw[0]) * b, -1)
        h_t, g_t = jnp.sum(_hats(theta, st, stw[0]) * c, -1), jnp.sum(_bumps(theta, ft, ftw[0]) * d, -1)
        return h_x + g_x * jnp.tanh(v / V_EPS), h_t + g_t * jnp.tanh(omega / OMEGA_EPS)


def library_vs_plain():
    """Jacobian and LM steps of the correction's problem, the library as it is
    against `PlainLibrary` (its own compile: the library is static)."""
    with mock.patch.object(C, "FeatureLibrary", PlainLibrary):
        plain = correction_problems(log, free, values, (), DEFAULT_OPTIONS, n_train, n, sigma).train
    out = {}
    for tag, q in (("plain", plain), ("library", cp.train)):
        q = eqx.tree_at(lambda q: q.mask, q, mask_c)
        t_j, J = best_of(struct_jac, y_c, q)
        t_lm, (_, ssq, _) = best_of(structured_lm, y_c, q)
        out[tag] = (t_j, J, t_lm, float(ssq))
    (tp, Jp, lp, sp), (tl, Jl, ll, sl) = out["plain"], out["library"]
    return {
        "jacobian_plain_s": tp,
        "jacobian_library_s": tl,
        "jacobian_speedup": tp / tl,
        "jacobian_max_rel_diff": float(jnp.max(jnp.abs(Jp[0] - Jl[0])) / jnp.max(jnp.abs(Jp[0]))),
        "lm_plain_s": lp,
        "lm_library_s": ll,
        "lm_speedup": lp / ll,
        "ssq_plain": sp,
        "ssq_library": sl,
    }


correction_library = library_vs_plain()


def linear_solvers():
    """`--steps` LM steps by optimistix's QR of the damped Jacobian, by
    `WindowQR` and by Cholesky on the normal equations (`lineax.Normal`), on
    the baseline's problem and the correction's, with the Jacobian's condition
    number there (all columns, then each scaled to unit norm; zero ones dropped)."""
    out = {}
    for tag, q, y in (("baseline", train, y0), ("correction", eqx.tree_at(lambda q: q.mask, cp.train, mask_c), y_c)):
        Jz, Jnu = struct_jac(y, q)
        J = np.concatenate([np.asarray(Jz), np.asarray(Jnu).reshape(Jnu.shape[0], -1)], axis=1)
        norms = np.linalg.norm(J, axis=0)
        s_all = np.linalg.svd(J[:, norms > 0], compute_uv=False)
        s_unit = np.linalg.svd(J[:, norms > 0] / norms[norms > 0], compute_uv=False)
        row = {"cond": float(s_all[0] / s_all[-1]), "cond_columns_scaled": float(s_unit[0] / s_unit[-1])}
        by = (
            ("qr", lx.QR()),
            ("window_qr", WindowQR(int(q.weight.size), active_basis(q, q.mask.dtype))),
            ("normal_cholesky", lx.Normal(lx.Cholesky())),
        )
        for name, ls in by:
            t, (_, ssq, steps) = best_of(solver(lambda y, q: structured_residuals(y, q), ls), y, q)
            row |= {f"lm_{name}_s": t, f"ssq_{name}": float(ssq), f"steps_{name}": int(steps)}
        row["lm_speedup_window_qr"] = row["lm_qr_s"] / row["lm_window_qr_s"]
        row["lm_speedup_normal"] = row["lm_qr_s"] / row["lm_normal_cholesky_s"]
        out[tag] = row
    return out


linear_solver = linear_solvers()

out = {
    "log": str(args.log.name),
    "windows": W,
    "nuisances_per_window": N,
    "global_params": F,
    "columns_dense_pass": F + W * N,
    "tangents_structured_pass": F + N,
    "jacobian_dense_s": t_dense_jac,
    "jacobian_structured_s": t_struct_jac,
    "jacobian_speedup": t_dense_jac / t_struct_jac,
    "jacobian_max_rel_diff": jac_diff,
    "lm_steps": args.steps,
    "lm_dense_s": t_dense_lm,
    "lm_structured_s": t_struct_lm,
    "lm_speedup": t_dense_lm / t_struct_lm,
    "ssq_start": ssq0,
    "ssq_dense": float(ssq_d),
    "ssq_structured": float(ssq_s),
    "steps_dense": int(steps_d),
    "steps_structured": int(steps_s),
    "active_columns_baseline": baseline_active,
    "active_columns_correction": {"group": group, "free_params": len(cp.train.free), **correction_active},
    "correction_library": {"group": group, **correction_library},
    "linear_solver": linear_solver,
    "cpu_cores": os.cpu_count(),
    "machine": platform.machine(),
    "devices": [str(d) for d in jax.devices()],
}


def line(d: dict) -> str:
    return ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in d.items())


for k, v in out.items():
    if isinstance(v, dict) and all(isinstance(vv, dict) for vv in v.values()):
        v = "; ".join(f"{kk}: {line(vv)}" for kk, vv in v.items())
    elif isinstance(v, dict):
        v = line(v)
    print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
args.output.parent.mkdir(parents=True, exist_ok=True)
args.output.write_text(json.dumps(out, indent=2) + "\n")
print(f"wrote {args.output}")
