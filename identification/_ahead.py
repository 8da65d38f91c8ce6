"""Compile ahead: while the baseline fit runs, a background thread lowers and
compiles the functions the later stages of a diagnosis will call.

The shapes of every later problem are known before the baseline is fitted (the
windows are cut from the log), and only their numbers change. XLA's compiler
releases the GIL and the fit's scans keep mostly one core busy, so on two cores
the compilation of the screening, score-test and correction functions overlaps
the fit instead of following it. `jax` caches the executable of `f.lower(...)
.compile()` per shapes and static arguments, so the later call finds it.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._candidates import _init_masks, _step_masks, score_problem
from ._correction import _linearise
from ._fit import CHUNK, Problem, _sum_squares, jacobian, lm_init, lm_steps, predict, simulate_windows

THREAD = "compile-ahead"  # the background thread's name prefix


class Ahead:
    """Jobs run one after another in one background thread; `wait(key)` blocks
    until that job is done (re-raising its error), so a stage never compiles
    what is being compiled for it. `enabled=False` runs nothing."""

    def __init__(self, enabled: bool = True):
        self._pool = ThreadPoolExecutor(1, thread_name_prefix=THREAD) if enabled else None
        self._jobs: dict[str, Future] = {}
        self.waited_s = 0.0  # how long the stages stood waiting for a compilation

    def submit(self, key: str, job) -> None:
        if self._pool is not None:
            self._jobs[key] = self._pool.submit(job)

    def wait(self, key: str) -> None:
        job = self._jobs.pop(key, None)
        if job is not None:
            t0 = time.perf_counter()
            job.result()
            self.waited_s += time.perf_counter() - t0

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


def still_compiling() -> bool:
    """A compile-ahead thread is still running a job (after `close`, one the
    diagnosis no longer needs: pending jobs are cancelled, a running XLA
    compilation cannot be)."""
    return any(t.name.startswith(THREAD) and t.is_alive() for t in threading.enumerate())


def finish(code: int):
    """Exit a command-line run with `code`. The interpreter would join the
    compile-ahead thread first, waiting out a compilation nobody needs (the
    learned correction's, 15-30 s, on a log that needed no correction); with
    one still running, the output is flushed and the process ends at once."""
    sys.stdout.flush()
    sys.stderr.flush()
    if still_compiling():
        os._exit(code)
    sys.exit(code)


def _compile(f, *args) -> None:
    f.lower(*args).compile()


def schedule(
    ahead: Ahead,
    train: Problem,
    val: Problem,
    y0,
    n_masks: int,
    rtol: float,
    chunk: int,
    correction=None,
    lm_tol=(1e-4, 1e-4),
):
    """Queue, in the order the diagnosis needs them: the window outputs and the
    validation prediction, the score test (one Jacobian, `score_problem`), the
    vmapped candidate fit over `n_masks` masks, and (if given:
    `CorrectionProblems`) the learned correction's Gauss-Newton pieces
    ("correction") and its full refit's Levenberg-Marquardt steps ("correction
    refit", at `lm_tol` = (rtol, atol) of the fit options). Arguments mirror
    the later calls exactly (same pytree structure, shapes, dtypes and static
    values)."""
    z, nu = y0
    F = len(train.free)
    masks = jnp.asarray(np.ones((n_masks, F)))

    def outputs():
        _compile(simulate_windows, train, z, nu)
        _compile(predict, val, z)

    def score():
        _compile(jacobian, y0, score_problem(train))

    def candidates():
        p = eqx.tree_at(lambda q: q.nu_fixed, train, nu)
        y = (jnp.stack([z] * n_masks), None)
        states = _init_masks(p, masks, y, rtol)
        _compile(_step_masks, p, masks, y, states, rtol, chunk)

    ahead.submit("outputs", outputs)
    ahead.submit("score", score)
    ahead.submit("candidates", candidates)
    if correction is not None:
        c = correction

        def groups():
            _compile(_linearise, c.train, c.z0, nu)
            _compile(_sum_squares, c.train, (c.z0, nu))
            _compile(predict, c.val, c.z0)

        def refit():
            # the chosen group's full refit (`_minimise`: window states free too)
            y = (c.z0, nu)
            _compile(lm_steps, c.train, y, lm_init(c.train, y, *lm_tol), *lm_tol, CHUNK)
            _compile(simulate_windows, c.train, c.z0, nu)

        # two jobs: the groups' held fits run while the refit's steps compile
        ahead.submit("correction", groups)
        ahead.submit("correction refit", refit)
