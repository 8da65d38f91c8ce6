"""Output-error fitting by multiple shooting, through the simulator.

Every window is simulated from an initial state estimated from the data (plus
free per-window corrections, the nuisance parameters) in one vmapped call; the
residuals are the per-channel output errors divided by each sensor's noise
(maximum-likelihood weighting), so the mean squared residual is ~1 for a model
that explains the data to the noise. Parameters live in the coordinates their
`ParamSpec.transform` names (log for positive ones). Levenberg-Marquardt from
optimistix minimises the sum of squares; a window that diverges (NaN/inf)
contributes a large constant residual, so a step into divergence is rejected
without poisoning the Jacobian.
"""

from __future__ import annotations

import dataclasses
import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax import Array

import tsa_jax as T

from ._data import LogData, Windows, cut_windows
from ._model import FitModel
from ._progress import Progress
from ._window_qr import WindowQR

DIVERGED = 1e3  # residual (in noise standard deviations) of a non-finite output
CHUNK = 5  # optimiser steps per compiled call
WARMUP_STEPS = 10  # with `FitModel.hold_first` held, before everything is free
# `profile_nll` per scored sample by which another start's optimum must beat the
# first's (0.1 % in the noise levels) to be kept over it: on an effect-free
# calibration log two optima 9e-6 apart left residual patterns at |z| 2.1 and
# 5.4; on blind run 31's case 9 the nominal start's was 0.064 likelier.
START_TIE = 1e-3
START_NAMES = ("given", "equation error")  # `fit`'s start candidates, in order
# A log parameter started under this fraction of its scale, and still there at
# the optimum, is descended again from its scale (`fit`): in z = log p its
# Jacobian column scales with p, so from near zero it does not come back.
# Blind run 34's case 36: the baseline, motor Coulomb friction missing, fitted
# c_v 0.0018 N s/m; refitted with the friction from there, 0.00012 (c_s 15.6,
# true 4.98); revived, 1.95 at a lower loss (true 1.84; the fit of the whole
# log, 1.88 +- 0.20).
COLLAPSED = 1e-2
LOGIT_EDGE = 1e-12  # how close to its bounds a logit coordinate is started


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """Multiple-shooting and optimiser settings."""

    window_s: float = 2.0
    burn_in_s: float = 0.05
    substeps: int = 5  # 2 ms at 100 Hz: within 0.2 encoder counts of diffrax (tests/test_integrate.py)
    nuisances: bool = True
    max_steps: int = 40
    rtol: float = 1e-4
    atol: float = 1e-4
    equation_error_start: bool = True
    # descend from the given start and from the equation-error estimates both,
    # keeping the likelier optimum (`profile_nll`, by START_TIE over the one
    # whose start explains the data better); else from that one only
    every_start: bool = False
    reweight: bool = True
    # hold `FitModel.hold_first` through the first pass too, freeing them only
    # under the reweighted noise levels (a second path into the optimum)
    hold_until_reweighted: bool = False
    progress: bool = True


DEFAULT_OPTIONS = FitOptions()


class Problem(eqx.Module):
    """Everything the residual function needs; arrays are traced, so one compiled
    solver serves every problem of the same shapes."""

    models: FitModel  # one per log, stacked on a leading axis
    log_ids: Array  # (logs,): gives vmap an axis even when the models hold no arrays
    u: Array  # (W, L)
    y: Array  # (W, L, C)
    weight: Array  # (W, L, C)
    log: Array  # (W,) index into the stacked models
    features: dict  # name -> (W,)
    fixed: dict  # name -> value, for every parameter the model knows
    mask: Array  # (F,) 1 where a free parameter is active, 0 where held at `fixed`
    prior: Array  # (F,) ridge weights: residuals prior * z are appended (0: none)
    nu_fixed: Array  # (W, N) nuisances used when the solver's variable carries none
    dt: Array
    free: tuple[str, ...] = eqx.field(static=True)
    coords: tuple[tuple[str, float, float, float], ...] = eqx.field(static=True)  # transform, scale, lo, hi
    nuis_idx: tuple[int, ...] = eqx.field(static=True)
    nuis_scale: tuple[float, ...] = eqx.field(static=True)
    substeps: int = eqx.field(static=True)
    # At most this many entries of `mask` are ever 1 (None: all may be): the
    # Jacobian then takes this many columns of z, not one per free parameter.
    columns: int | None = eqx.field(static=True, default=None)


def _to_value(z, coord):
    transform, scale, lo, hi = coord
    if transform == "log":
        return scale * jnp.exp(z)
    if transform == "logit":
        return lo + (hi - lo) / (1.0 + jnp.exp(-z))
    # Linear coordinates are not clipped to their bounds: an effect starts at
    # zero, often its lower bound, where a clip would have no derivative (and the
    # fit could never leave it). Bounds are checked on the result instead.
    return scale * z


def _to_coord(value, coord):
    transform, scale, lo, hi = coord
    if transform == "log":
        return math.log(value / scale)
    if transform == "logit":
        # a value a fit left at a bound (its z past +-37, where s rounds to 0
        # or 1: a rest offset of blind run 38) starts the next fit just inside
        s = min(max((value - lo) / (hi - lo), LOGIT_EDGE), 1.0 - LOGIT_EDGE)
        return math.log(s / (1 - s))
    return value / scale


def values_of(problem: Problem, z) -> dict:
    vals = dict(problem.fixed)
    for k, (name, coord) in enumerate(zip(problem.free, problem.coords, strict=True)):
        vals[name] = jnp.where(problem.mask[k] > 0, _to_value(z[k], coord), problem.fixed[name])
    return vals


def _tree_index(tree, idx):
    return jax.tree_util.tree_map(lambda a: a[idx], tree)


@eqx.filter_jit
def simulate_windows(problem: Problem, z, nu):
    """Outputs (W, L, C) of every window, and the per-log parameters. Jitted: a
    call outside a trace compiles once per problem shape (inside one it inlines)."""
    vals = values_of(problem, z)
    per_log = jax.vmap(lambda m, _: m.params(vals))(problem.models, problem.log_ids)
    params_w = _tree_index(per_log, problem.log)
    models_w = _tree_index(problem.models, problem.log)
    y0 = jax.vmap(lambda m, p, f: m.initial_states(p, f))(models_w, params_w, problem.features)
    if problem.nuis_idx:
        y0 = y0.at[:, jnp.array(problem.nuis_idx)].add(nu * jnp.asarray(problem.nuis_scale))

    def one(m, p, u, x0):
        return T.simulate(m.plant, p, u, x0, problem.dt, problem.substeps).outputs

    return jax.vmap(one)(models_w, params_w, problem.u, y0), per_log


@eqx.filter_jit
def predict(problem: Problem, z):
    """Outputs (W, L, C) with no window nuisances (a span predicted from the
    data's states alone)."""
    nu = jnp.zeros((problem.u.shape[0], len(problem.nuis_idx)), z.dtype)
    return simulate_windows(problem, z, nu)[0]


def residuals(y, problem: Problem):
    """Normalised residuals (data, then ridge) at `y = (z, nu)`; `nu` None uses
    `problem.nu_fixed` (nuisances held, e.g. when screening candidates)."""
    z, nu = y
    if nu is None:
        nu = problem.nu_fixed
    out, per_log = simulate_windows(problem, z, nu)
    r = (out - problem.y) * problem.weight
    # Diverged windows: a large constant, so the step is rejected and its
    # derivative is zero instead of NaN.
    r = jnp.where(jnp.isfinite(r), r, DIVERGED * (problem.weight > 0)).ravel()
    h = problem.dt / problem.substeps
    barrier = jax.vmap(lambda m, p: m.penalties(p, h))(problem.models, per_log).ravel()
    return jnp.concatenate([r, problem.prior * problem.mask * z, barrier])


def active_basis(problem: Problem, dtype):
    """(K, F) rows e_idx of the first K active parameters (K = `problem.columns`,
    padded with zero rows; NaN if more than K are active); the identity when
    every column is taken."""
    F = len(problem.free)
    K = F if problem.columns is None else min(problem.columns, F)
    if K == F:
        return jnp.eye(F, dtype=dtype)
    on = problem.mask > 0
    basis = jax.nn.one_hot(jnp.nonzero(on, size=K, fill_value=F)[0], F, dtype=dtype)
    return jnp.where(jnp.sum(on) > K, jnp.nan, basis)


def _columns(y, problem: Problem):
    """Residuals and their derivative columns, by one vmapped forward pass: one
    column per global parameter, and one per nuisance coordinate n taken in every
    window at once. Window w's nuisances move only window w's rows, so that
    column's rows of window w are d r_w / d nu[w, n]: F + N tangents instead of
    F + W N (a 2 s window over 42 s: 21 windows, 4 nuisances each).

    A held parameter's column is zero (`values_of` takes its fixed value), so
    with `problem.columns` = K only the active ones are taken: K tangents
    e_idx, idx the first K indices where the mask is 1 (padded with F, whose
    one-hot row is zero), scattered back by J = C E (C: rows x K, E: K x F).
    A mask with more than K active entries is refused on the host
    (`check_columns`); traced, it gives a NaN Jacobian, never a wrong one (not
    `eqx.error_if`: its host callback keeps XLA's persistent cache from storing
    the program, and every process would compile the fits again)."""
    z, nu = y
    F = z.shape[0]
    basis = active_basis(problem, z.dtype)
    K = basis.shape[0]
    if nu is None:
        tz, tnu = basis, None
    else:
        W, N = nu.shape
        tz = jnp.concatenate([basis, jnp.zeros((N, F), z.dtype)])
        every = jnp.broadcast_to(jnp.eye(N, dtype=nu.dtype)[:, None, :], (N, W, N))
        tnu = jnp.concatenate([jnp.zeros((K, W, N), nu.dtype), every])

    def column(dz, dnu):
        return jax.jvp(lambda yy: residuals(yy, problem), (y,), ((dz, dnu),))

    r, cols = jax.vmap(column, out_axes=(None, 0))(tz, tnu)
    Jz = cols[:K].T if K == F else cols[:K].T @ basis
    return r, Jz, cols[K:]


def check_columns(problem: Problem, masks=None) -> None:
    """Refuse (ValueError) a mask, or any row of `masks` (default: the problem's
    own), that makes more parameters active than `problem.columns`."""
    if problem.columns is None:
        return
    most = int(np.max(np.sum(np.atleast_2d(np.asarray(problem.mask if masks is None else masks)) > 0, axis=-1)))
    if most > problem.columns:
        raise ValueError(f"{most} parameters active in a mask, more than Problem.columns = {problem.columns}")


@eqx.filter_custom_jvp
def structured_residuals(y, problem: Problem):
    """`residuals`, whose derivative in `y` is assembled from `_columns`: a
    Jacobian-vector product is then two matrix products, so the optimiser's
    Jacobian (materialised column by column at every trial step) costs one
    forward pass per linearisation point."""
    return residuals(y, problem)


@structured_residuals.def_jvp
def _structured_jvp(primals, tangents):
    y, problem = primals
    ty, tproblem = tangents
    if jax.tree_util.tree_leaves(tproblem):  # symbolic zeros arrive as None leaves
        raise NotImplementedError("structured_residuals is differentiable in y only, not in the problem's data")
    r, Jz, Jnu = _columns(y, problem)
    dz, dnu = (None, None) if ty is None else ty
    out = jnp.zeros_like(r) if dz is None else Jz @ dz
    if dnu is not None:
        W, N = dnu.shape
        n_data = problem.weight.size
        blocks = Jnu[:, :n_data].reshape(N, W, -1)  # (N, W, L C): window w's rows of each column
        out = out.at[:n_data].add(jnp.einsum("nwk,wn->wk", blocks, dnu).ravel())
    return r, out


@eqx.filter_jit
def jacobian(y, problem: Problem):
    """d residuals / d (z, nu) at `y`, forward mode (few columns, many rows)."""
    return jax.jacfwd(structured_residuals)(y, problem)


def _with_aux(y, problem: Problem):
    return structured_residuals(y, problem), None


def _lm(problem: Problem, rtol: float, atol: float):
    # The damped step by QR of [J; sqrt(lam) I], as optimistix's default, with
    # the window nuisances eliminated window by window and the held parameters
    # left out (`WindowQR`: the same solution; 10 steps 1.7x faster on the
    # example's baseline problem, 1.6x on the correction's, bench_jacobian.py).
    # Cholesky on the normal equations (lineax.Normal) is about as fast, but
    # cond(J) at the start reaches 8e15 (1e9 with its columns scaled), and on
    # blind run 12's first cable the correction's refits then took more steps
    # to higher sums of squares (5912 against 5086).
    return optx.LevenbergMarquardt(
        rtol=rtol,
        atol=atol,
        linear_solver=WindowQR(int(problem.weight.size), active_basis(problem, problem.mask.dtype)),
    )


def _lm_state(problem: Problem, y, rtol: float, atol: float):
    f_struct = jax.eval_shape(lambda yy: residuals(yy, problem), y)
    state = _lm(problem, rtol, atol).init(_with_aux, y, problem, {}, f_struct, None, frozenset())
    return eqx.partition(state, eqx.is_array)


@eqx.filter_jit
def lm_init(problem: Problem, y, rtol: float, atol: float):
    """Levenberg-Marquardt state at `y`, its array part (to be advanced by `lm_steps`)."""
    return _lm_state(problem, y, rtol, atol)[0]


@eqx.filter_jit
def lm_steps(problem: Problem, y, state, rtol: float, atol: float, n_steps: int):
    """`n_steps` Levenberg-Marquardt steps from `(y, state)` (none once optimistix's
    own test says converged); returns the last accepted point, the state, its sum
    of squares and whether optimistix terminated. The state (trust-region radius,
    pending trial point) carries over between calls: restarting the solver every
    chunk would throw its radius away and, on a hard start, reject every step.
    Only its arrays cross the call; the static part (traced functions) is rebuilt."""
    solver = _lm(problem, rtol, atol)
    static = _lm_state(problem, y, rtol, atol)[1]
    full = lambda dyn: eqx.combine(dyn, static)  # noqa: E731

    def body(_, carry):
        y, dyn = carry
        done, _ = solver.terminate(_with_aux, y, problem, {}, full(dyn), frozenset())

        def advance():
            y2, state2, _ = solver.step(_with_aux, y, problem, {}, full(dyn), frozenset())
            return y2, eqx.partition(state2, eqx.is_array)[0]

        return jax.lax.cond(done, lambda: (y, dyn), advance)

    y, state = jax.lax.fori_loop(0, n_steps, body, (y, state))
    done, _ = solver.terminate(_with_aux, y, problem, {}, full(state), frozenset())
    r = residuals(y, problem)
    return y, state, jnp.sum(r * r), done


def chunk_settled(before, ssq, stalled, rtol: float):
    """After a chunk of steps: `(settled, stalled)`, elementwise. Settled: the sum
    of squares moved by less than `rtol` relative, or no trial was accepted in two
    chunks running (one chunk of rejections only means the trust region is
    shrinking). `stalled` counts the chunks in a row that did not move."""
    moved = before != ssq
    stalled = np.where(moved, 0, stalled + 1)
    return (moved & (before - ssq <= rtol * ssq)) | (stalled >= 2), stalled


def _minimise(problem: Problem, y, options: FitOptions, progress: Progress):
    """Levenberg-Marquardt in compiled chunks of `CHUNK` steps until optimistix
    terminates or a chunk settles (`chunk_settled`; optimistix's own test also
    asks every coordinate to settle, which flat directions, such as an
    unidentifiable L_a, never do)."""
    check_columns(problem)
    ssq = float(_sum_squares(problem, y))
    state = lm_init(problem, y, options.rtol, options.atol)
    steps, ok, stalled = 0, False, 0
    while steps < options.max_steps:
        before = ssq
        y, state, ssq, done = lm_steps(problem, y, state, options.rtol, options.atol, CHUNK)
        steps += CHUNK
        ssq = float(ssq)
        progress.update(steps - 1, ssq)
        settled, stalled = chunk_settled(before, ssq, stalled, options.rtol)
        if bool(done) or bool(settled):
            ok = True
            break
    return y, ssq, steps, bool(ok)


@eqx.filter_jit
def _sum_squares(problem: Problem, y):
    r = residuals(y, problem)
    return jnp.sum(r * r)


def reweight(problem: Problem, y, window_log: np.ndarray, sigma: np.ndarray, quanta: np.ndarray):
    """Noise levels by maximum likelihood at `y`: each log's channel `sigma`
    (logs, C) scaled by the RMS of its normalised residuals, not below its
    quantisation noise `quanta / sqrt(12)`; `window_log` (W,) is each window's
    log. Returns the problem with the new weights, and the new `sigma`."""
    n_data = int(np.prod(problem.weight.shape))
    r = np.asarray(residuals(y, problem))[:n_data].reshape(problem.weight.shape)
    scored = np.asarray(problem.weight) > 0
    new = sigma.copy()
    for k in range(sigma.shape[0]):
        for c in range(sigma.shape[1]):
            v = r[window_log == k][..., c][scored[window_log == k][..., c]]
            # a descent that diverged (residuals past 1e154) or a channel left
            # unscored: inf or NaN, which its likelihood carries on (a start so
            # scored is not kept), without numpy's warnings on the console
            with np.errstate(over="ignore", invalid="ignore"):
                rms = math.sqrt(float(np.mean(v * v))) if v.size else math.nan
            new[k, c] = max(sigma[k, c] * rms, quanta[k, c] / math.sqrt(12.0), 1e-12)
    weight = np.where(scored, 1.0 / new[window_log][:, None, :], 0.0)
    return eqx.tree_at(lambda p: p.weight, problem, jnp.asarray(weight, problem.weight.dtype)), new


@dataclasses.dataclass
class FitResult:
    """`values`: every parameter (physical units; `p0` of the first log);
    `per_log`: the derived values per log (p0); `loss`: mean squared normalised
    residual over the scored samples; `uncertainty`: see `uncertainty.py`."""

    values: dict[str, float]
    free: tuple[str, ...]
    loss: float
    steps: int
    converged: bool
    wall_s: float
    problem: Problem
    solution: tuple
    per_log: list[dict[str, float]]
    windows: Windows
    sigma: np.ndarray  # (logs, C) noise standard deviation per channel, final weighting
    uncertainty: object = None
    start: dict = dataclasses.field(default_factory=dict)
    # the other descents' optima, (start name, problem, y, sigma) each, which
    # `_optima.rival_optimum` weighs against this one
    others: list = dataclasses.field(default_factory=list)
    # filled in by `fit_logs` for the TSA rig
    effects: tuple = ()
    logs: list = dataclasses.field(default_factory=list)
    p0_stderr: float | None = None
    k_tau: dict | None = None
    # what the check against a hidden optimum did (`_unhidden.unhidden`); None: nothing
    second_path: dict | None = None
    stderr_method: str | None = None  # `uncertainty`'s method for `.uncertainty` (set by `fit_logs`)


def build_problem(
    models: list[FitModel],
    datas: list[LogData],
    free: tuple[str, ...],
    values: dict[str, float],
    options: FitOptions,
    spans=None,
    mask=None,
    prior=None,
    columns: int | None = None,
) -> tuple[Problem, Windows]:
    """The multiple-shooting problem of `datas`; `columns` bounds how many
    parameters any mask it is given will make active (`Problem.columns`)."""
    if len({d.dt for d in datas}) != 1:
        raise ValueError("logs fitted together must share one sample rate")
    dt = datas[0].dt
    length = max(4, int(round(options.window_s / dt)))
    burn = int(round(options.burn_in_s / dt))
    win = cut_windows(datas, length, burn, spans)
    feats = {}
    for k, (m, d) in enumerate(zip(models, datas, strict=True)):
        f = m.start_features(d, win.start[win.log == k])
        for name, arr in f.items():
            feats.setdefault(name, np.zeros(win.count))[win.log == k] = arr
    specs = {s.name: s for s in models[0].specs()}
    unknown = [n for n in free if n not in specs]
    if unknown:
        raise KeyError(f"unknown parameter(s) to fit: {unknown}")
    dtype = jnp.result_type(float)
    fixed = {n: jnp.asarray(values.get(n, specs[n].nominal), dtype) for n in specs}
    coords = tuple((specs[n].transform, specs[n].scale, specs[n].lower, specs[n].upper) for n in free)
    nuis = models[0].nuisance_scales() if options.nuisances else {}
    own_prior = models[0].priors()
    prior = (np.zeros(len(free)) if prior is None else np.asarray(prior, float)) + np.array(
        [own_prior.get(n, 0.0) for n in free]
    )
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)
    return Problem(
        models=stacked,
        log_ids=jnp.arange(len(models)),
        u=jnp.asarray(win.u, dtype),
        y=jnp.asarray(win.y, dtype),
        weight=jnp.asarray(win.weight, dtype),
        log=jnp.asarray(win.log),
        features={k: jnp.asarray(v, dtype) for k, v in feats.items()},
        fixed=fixed,
        mask=jnp.ones(len(free), dtype) if mask is None else jnp.asarray(mask, dtype),
        prior=jnp.asarray(prior, dtype),
        nu_fixed=jnp.zeros((win.count, len(nuis)), dtype),
        dt=jnp.asarray(dt, dtype),
        free=tuple(free),
        coords=coords,
        nuis_idx=tuple(nuis),
        nuis_scale=tuple(nuis.values()),
        substeps=options.substeps,
        columns=columns,
    ), win


def initial_point(problem: Problem, values: dict[str, float]):
    """`(z, nu)` at `values` (a free name missing there: the problem's fixed
    value, its nominal unless given), the window corrections zero."""
    z = jnp.array(
        [
            _to_coord(float(values[n] if n in values else problem.fixed[n]), c)
            for n, c in zip(problem.free, problem.coords, strict=True)
        ]
    )
    nu = jnp.zeros((problem.u.shape[0], len(problem.nuis_idx)), z.dtype)
    return z, nu


def _descend(models, problem: Problem, free, y, sigma, quanta, options: FitOptions, label, t0, win, hold_first: bool):
    """The fit from `y`: a warm-up with `FitModel.hold_first` held (where
    `hold_first`), then one pass, or two with the noise levels reweighted
    between them (`quanta` (logs, C) bounds them below). Returns (problem, y,
    sigma, loss, steps, converged)."""
    passes = 2 if options.reweight else 1
    total_steps = 0
    hold = models[0].hold_first() if hold_first else ()
    warm = problem
    if any(n in free for n in hold):
        # Warm-up with these held at their start: fitted together from a poor
        # start, the guide friction and the string's stiffness can lock the load
        # in place (f_c ~ 10 N, k_s a tenth of the truth) before the motor's
        # constants have moved, a basin the fit does not leave.
        start = values_of(problem, y[0])  # held where the chosen start has them
        fixed = {**problem.fixed, **{n: start[n] for n in hold if n in free}}
        mask = problem.mask * jnp.asarray([n not in hold for n in free], problem.mask.dtype)
        warm = eqx.tree_at(lambda p: (p.mask, p.fixed), problem, (mask, fixed))
        progress = Progress(f"{label} warm-up", WARMUP_STEPS, options.progress)
        y, ssq, steps, _ = _minimise(warm, y, dataclasses.replace(options, max_steps=WARMUP_STEPS), progress)
        total_steps += steps
        progress.close(f"{progress.label}: loss {float(ssq) / win.scored:.4g} after {steps} steps")
    for k in range(passes):
        progress = Progress(label if passes == 1 else f"{label} {k + 1}/{passes}", options.max_steps, options.progress)
        held = options.hold_until_reweighted and k + 1 < passes and warm is not problem
        y, ssq, steps, ok = _minimise(warm if held else problem, y, options, progress)
        total_steps += steps
        loss = float(ssq) / win.scored
        progress.close(f"{progress.label}: loss {loss:.4g} after {steps} steps ({time.perf_counter() - t0:.1f} s)")
        if k + 1 < passes:
            # Noise levels by maximum likelihood: each log's channel scaled to the
            # RMS of its residuals (not below its quantisation noise), then refit.
            problem, sigma = reweight(problem, y, win.log, sigma, quanta)
    return problem, y, sigma, loss, total_steps, ok


def profile_nll(problem: Problem, y, window_log, sigma, quanta) -> float:
    """The negative log-likelihood per scored sample at `y` with each log's
    channel noise at its maximum-likelihood level, and the priors' (up to a
    constant): sum over logs k, channels c of n_kc log sigma*_kc, plus
    |prior z|^2 / 2, over sum n_kc;
    `window_log` (W,) each window's log, `sigma` and `quanta` as `reweight`'s."""
    _, best = reweight(problem, y, window_log, sigma, quanta)
    scored = np.asarray(problem.weight) > 0
    n = np.stack([scored[window_log == k].sum(axis=(0, 1)) for k in range(best.shape[0])])
    # the priors' share (ridge residuals w z: -log p = (w z)^2 / 2), so that an
    # optimum that leans on a parameter the prior confines pays for it
    ridge = np.asarray(problem.prior * problem.mask * y[0])
    return float((np.sum(n * np.log(best)) + 0.5 * float(ridge @ ridge)) / np.sum(n))


def _finite(v) -> bool:
    return v is not None and math.isfinite(v)


def fit(
    models: list[FitModel],
    datas: list[LogData],
    free: tuple[str, ...],
    start: dict[str, float],
    options: FitOptions = DEFAULT_OPTIONS,
    spans=None,
    label: str = "fit",
    mask=None,
    prior=None,
    y0=None,
    columns: int | None = None,
) -> FitResult:
    """Fit the `free` parameters, shared by all logs, from `start` (physical values;
    parameters not in `start` take their nominal values and, if not free, stay).
    `mask` (0/1 per free parameter) holds some at their start values inside the
    same compiled problem; `prior` adds ridge residuals `prior * z`; `y0` warm-starts
    from a previous solution `(z, nu)` (then no other start is tried); `columns`
    as `build_problem`'s."""
    t0 = time.perf_counter()
    specs = {s.name: s for s in models[0].specs()}
    values = {n: float(start.get(n, specs[n].nominal)) for n in specs}
    problem, win = build_problem(models, datas, free, values, options, spans, mask, prior, columns)
    candidates = [values]
    if y0 is None and options.equation_error_start:
        guess = {}
        for j, (m, d) in enumerate(zip(models, datas, strict=True)):
            d = d if spans is None else d.span(*spans[j])  # only the data being fitted
            for k, v in m.initial_guess(d, values).items():
                guess.setdefault(k, []).append(v)
        # an estimate outside the parameter's bounds (a flat direction of the
        # equation error, e.g. k_s 3e12 N/m on a soft rig) says nothing
        guess = {k: float(np.median(v)) for k, v in guess.items() if k in free}
        guess = {k: v for k, v in guess.items() if specs[k].lower <= v <= specs[k].upper}
        if guess:
            candidates.append({**values, **guess})
    # Start from whichever candidate explains the data better (the given start
    # or the equation-error estimates); with `every_start`, descend from each.
    scores = [float(_sum_squares(problem, initial_point(problem, c))) for c in candidates]
    scores = [s if np.isfinite(s) else np.inf for s in scores]
    order = [int(i) for i in np.argsort(scores, kind="stable")]
    if y0 is not None or not options.every_start:
        order = order[:1]
    sigma0 = np.stack([d.sigma for d in datas])  # (logs, C)
    quanta = np.stack([d.quanta for d in datas])
    tried = []
    for j in order:
        y = initial_point(problem, candidates[j]) if y0 is None else y0
        lab = label if len(order) == 1 else f"{label} from the {('given start', 'equation-error estimates')[j]}"
        run = _descend(models, problem, free, y, sigma0, quanta, options, lab, t0, win, y0 is None)
        nll = profile_nll(run[0], run[1], win.log, run[2], quanta) if len(order) > 1 else None
        tried.append((nll, j, run))
    kept = tried[0]
    for t in tried[1:]:
        if _finite(t[0]) and not kept[0] - t[0] <= START_TIE:  # NaN: the first not finite
            kept = t
    revived = None
    if y0 is None:
        kept, revived = _revive(
            models, problem, free, candidates[kept[1]], kept, sigma0, quanta, options, label, t0, win
        )
    _, j, (problem, y, sigma, loss, steps, ok) = kept
    vals = values_of(problem, y[0])
    _, per_log = simulate_windows(problem, y[0], y[1])
    out = {k: float(v) for k, v in vals.items()}
    per_log_vals = [{"p0": float(p0)} for p0 in np.atleast_1d(np.asarray(per_log.p0))] if hasattr(per_log, "p0") else []
    if per_log_vals:
        out["p0"] = per_log_vals[0]["p0"]
    return FitResult(
        values=out,
        free=tuple(free),
        loss=loss,
        steps=int(steps),
        converged=bool(ok),
        wall_s=time.perf_counter() - t0,
        problem=problem,
        solution=y,
        per_log=per_log_vals,
        windows=win,
        sigma=sigma,
        start={
            "chosen": START_NAMES[j],
            "scored_better": START_NAMES[order[0]],
            "scores": scores,
            "values": candidates[j],
            **({"nll": {START_NAMES[t[1]]: t[0] for t in tried}} if len(tried) > 1 else {}),
            **({"revived": revived} if revived else {}),
        },
        others=[(START_NAMES[t[1]], *t[2][:3]) for t in tried if t[2] is not kept[2]],
    )


def _revive(models, problem: Problem, free, start, kept, sigma, quanta, options, label, t0, win):
    """The free log parameters `start` had under COLLAPSED of their scale and
    the optimum `kept` (its nll, start index, `_descend`'s result) still has
    there, descended again from that optimum with them at their scale (no
    warm-up: the motor's constants have moved already). Returns the kept
    descent, that one's where it is the likelier and one of them came back,
    and the record (None: nothing revived)."""
    low = left_collapsed(problem, start, kept[2][1][0])
    if not low:
        return kept, None
    z = at_scale(problem, kept[2][1][0], low)
    lab = f"{label} ({', '.join(low)} from {'its' if len(low) == 1 else 'their'} scale)"
    run = _descend(models, problem, free, (z, kept[2][1][1]), sigma, quanta, options, lab, t0, win, False)
    first = kept[0] if kept[0] is not None else profile_nll(kept[2][0], kept[2][1], win.log, kept[2][2], quanta)
    nll = profile_nll(run[0], run[1], win.log, run[2], quanta)
    again = values_of(run[0], run[1][0])
    back = came_back(problem, again, low)
    # The likelier, however little (a descent that stopped at a bound of its
    # coordinates is not an optimum), where one of them came back. Else the
    # descent found another point of the same degenerate region: a stiffening
    # that stood in for radius growth had a quadratic string (k_s 291 N/m,
    # kappa 672 1/m); beside asymmetric friction, from k_s 4e4 its refit went
    # to k_s 7.7 and kappa 9660, likelier on the training span and no longer
    # better than the stiffening alone on the validation span, so the pair
    # that the radius growth replaces beside the asymmetry was not taken
    # (test_diagnose.py).
    better = bool(back) and _finite(nll) and not (_finite(first) and first <= nll)
    revived = {"params": low, "came_back": back, "nll": nll, "nll_without": first, "kept": bool(better)}
    return ((nll, kept[1], run) if better else kept), revived


def _collapsed(problem: Problem, values) -> list[str]:
    """The free log parameters of `problem` (not held by its mask) that
    `values` has under COLLAPSED of their scale."""
    on = np.asarray(problem.mask) > 0
    return [
        n
        for k, (n, c) in enumerate(zip(problem.free, problem.coords, strict=True))
        if on[k] and c[0] == "log" and float(values[n]) < COLLAPSED * c[1]
    ]


def left_collapsed(problem: Problem, before, z) -> list[str]:
    """The free log parameters that `before` (values) had under COLLAPSED of
    their scale and the point `z` (coordinates) still has there."""
    low = _collapsed(problem, before)
    still = _collapsed(problem, values_of(problem, z)) if low else []
    return [n for n in low if n in still]


def came_back(problem: Problem, values, names) -> list[str]:
    """Those of `names` that `values` has at COLLAPSED of their scale or above
    (a NaN has not come back)."""
    scale = dict(zip(problem.free, (c[1] for c in problem.coords), strict=True))
    return [n for n in names if float(values[n]) >= COLLAPSED * scale[n]]


def at_scale(problem: Problem, z, names):
    """`z` with the coordinates of `names` at their parameter's scale."""
    out = np.array(z)
    for n in names:
        j = problem.free.index(n)
        out[j] = _to_coord(problem.coords[j][1], problem.coords[j])
    return jnp.asarray(out, jnp.asarray(z).dtype)
