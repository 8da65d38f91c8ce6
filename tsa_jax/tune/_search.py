"""Batched gain search, then gradient refinement through the closed loop.

1. Candidates: the design's default gains and `n - 1` gain sets drawn
   log-uniformly from the problem's search space.
2. Every candidate runs against every sampled plant: `n x plants` closed loops,
   vmapped (and sharded over the devices) in chunks of `chunk`.
3. The best `top_k` are refined by Adam on the log-gains, with the gradient of
   the smooth objective through the closed loops of all plants; gains stay in
   the search space (projected).
The winner is the best non-smooth score among the candidates and the refined
gain sets (so the result is never worse than the default, on these plants).
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._batch import sharded_vmap
from ._problem import Problem, batched_evaluator
from ._progress import Progress


@dataclasses.dataclass
class TuneResult:
    gains: dict  # name -> float, the winner
    score: float  # its aggregate objective
    default_score: float
    per_plant: dict  # metrics of the winner, name -> list over plants
    default_per_plant: dict
    n_candidates: int
    n_closed_loops: int
    search_s: float
    refine_s: float
    refined: list  # per refined start: {"start_score", "score", "steps"}
    source: str  # "default", "search" or "refined"


def _clip_to_space(problem: Problem, gains: dict) -> dict:
    return {k: float(np.clip(v, *problem.space[k])) for k, v in gains.items()}


def candidates(problem: Problem, n: int, seed: int = 0) -> dict:
    """`n` gain sets (name -> (n,) array); the first is the design default."""
    rng = np.random.default_rng(seed)
    default = _clip_to_space(problem, {k: problem.doc["gains"][k] for k in problem.names})
    out = {}
    for k in problem.names:
        lo, hi = problem.space[k]
        draw = np.exp(rng.uniform(math.log(lo), math.log(hi), n))
        draw[0] = default[k]
        out[k] = draw
    return out


def _aggregate(J: np.ndarray) -> np.ndarray:
    return 0.5 * (J.mean(axis=-1) + J.max(axis=-1))


def evaluate_gain_sets(problem: Problem, gains: dict, chunk: int = 1024, progress: bool = True, evaluator=None):
    """Objective (n, plants) and metrics (name -> (n, plants)) of every gain set
    against every plant."""
    n = len(next(iter(gains.values())))
    M = problem.n_plants
    total = n * M
    ndev = len(jax.devices())
    chunk = max(ndev, (min(chunk, total) // ndev) * ndev)
    cand = np.repeat(np.arange(n), M)
    plant = np.tile(np.arange(M), n)
    run = evaluator or batched_evaluator(problem)
    J = np.empty(total)
    metrics: dict[str, np.ndarray] = {}
    bar = Progress(total, f"{problem.kind}: closed loops") if progress else None
    for start in range(0, total, chunk):
        idx = np.arange(start, start + chunk) % total  # the last chunk wraps (same compiled shape)
        g = {k: jnp.asarray(v[cand[idx]], problem.dtype) for k, v in gains.items()}
        p = jax.tree_util.tree_map(lambda a, ix=plant[idx]: a[ix], problem.params)
        y = tuple(c[plant[idx]] for c in problem.y0)
        m = run(g, p, y)
        j = np.asarray(problem.objective(m))
        keep = min(chunk, total - start)
        J[start : start + keep] = j[:keep]
        for f in dataclasses.fields(m):
            metrics.setdefault(f.name, np.empty(total))[start : start + keep] = np.asarray(getattr(m, f.name))[:keep]
        if bar:
            done = (start + keep) // M
            Jd = J[: done * M].reshape(done, M)
            best = np.min(_aggregate(np.where(np.isfinite(Jd), Jd, np.inf))) if done else math.nan
            bar.update(keep, f"best {best:.4g}")
    return J.reshape(n, M), {k: v.reshape(n, M) for k, v in metrics.items()}


def refine(problem: Problem, start: dict, steps: int = 40, lr: float = 0.05, progress: bool = True, label: str = ""):
    """Adam on log-gains from `start`, gradient of the smooth objective averaged
    (L1 and L4) over the plants. Returns the last gain set and the loss history."""
    names = problem.names
    lo = {k: math.log(problem.space[k][0]) for k in names}
    hi = {k: math.log(problem.space[k][1]) for k in names}
    over_plants = sharded_vmap(problem.one, in_axes=(None, 0, 0))

    def loss(u):
        g = {k: jnp.exp(u[k]) for k in names}
        J = problem.objective(over_plants(g, problem.params, problem.y0), smooth=True)
        return 0.5 * (J.mean() + jnp.mean(J**4) ** 0.25)

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    u = {k: jnp.asarray(math.log(start[k]), problem.dtype) for k in names}
    opt = optax.adam(lr)
    state = opt.init(u)
    history = []
    bar = Progress(steps, f"{problem.kind}: gradient {label}") if progress else None
    for _ in range(steps):
        val, grad = value_and_grad(u)
        grad = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), grad)
        history.append(float(val))
        upd, state = opt.update(grad, state, u)
        u = optax.apply_updates(u, upd)
        u = {k: jnp.clip(u[k], lo[k], hi[k]) for k in names}
        if bar:
            bar.update(1, f"loss {float(val):.4g}")
    return {k: float(jnp.exp(u[k])) for k in names}, history


def tune(
    problem: Problem,
    n_candidates: int = 512,
    top_k: int = 3,
    steps: int = 40,
    lr: float = 0.05,
    chunk: int = 1024,
    seed: int = 0,
    progress: bool = True,
) -> TuneResult:
    t0 = time.perf_counter()
    cands = candidates(problem, n_candidates, seed)
    evaluator = batched_evaluator(problem)
    J, metrics = evaluate_gain_sets(problem, cands, chunk, progress, evaluator)
    score = _aggregate(np.where(np.isfinite(J), J, np.inf))
    search_s = time.perf_counter() - t0
    order = np.argsort(score)
    pool = [({k: float(v[i]) for k, v in cands.items()}, float(score[i]), "search" if i else "default") for i in order]
    default_score = float(score[0])
    best_gains, best_score, source = pool[0]
    t1 = time.perf_counter()
    refined = []
    if steps > 0:
        starts = [p for p in pool[:top_k] if math.isfinite(p[1])]
        ends = []
        for k, (g0, s0, _) in enumerate(starts):
            g1, hist = refine(problem, g0, steps, lr, progress, f"{k + 1}/{len(starts)}")
            ends.append(g1)
            refined.append({"start_score": s0, "smooth_loss": [hist[0], hist[-1]] if hist else [], "steps": steps})
        if ends:
            stacked = {k: np.array([g[k] for g in ends]) for k in problem.names}
            Je, _ = evaluate_gain_sets(problem, stacked, chunk, False, evaluator)
            se = _aggregate(np.where(np.isfinite(Je), Je, np.inf))
            for r, s in zip(refined, se, strict=True):
                r["score"] = float(s)
            i = int(np.argmin(se))
            if se[i] < best_score:
                best_gains, best_score, source = ends[i], float(se[i]), "refined"
    refine_s = time.perf_counter() - t1

    # the winner's and the default's metrics per plant
    both = {k: np.array([best_gains[k], cands[k][0]]) for k in problem.names}
    _, mb = evaluate_gain_sets(problem, both, chunk, False, evaluator)
    per = lambda row: {k: [float(x) for x in v[row]] for k, v in mb.items()}  # noqa: E731
    return TuneResult(
        gains=best_gains,
        score=best_score,
        default_score=default_score,
        per_plant=per(0),
        default_per_plant=per(1),
        n_candidates=n_candidates,
        n_closed_loops=n_candidates * problem.n_plants,
        search_s=search_s,
        refine_s=refine_s,
        refined=refined,
        source=source,
    )
