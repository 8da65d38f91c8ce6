"""Standard errors and identifiability at the optimum.

Gauss-Newton: with the normalised residuals r(z) and their Jacobian A over every
fitted coordinate (globals and per-window nuisances), the information is A^T A
and the noise scale s^2 = r.r / (n - P) is estimated from the residuals. The
plain estimate Cov = s^2 (A^T A)^-1 assumes white residuals; inside a window they
are not (quantisation of a slow signal, small model errors that persist along a
trajectory), so the default is the cluster-robust sandwich over windows,
Cov = (A^T A)^-1 (sum_w g_w g_w^T) (A^T A)^-1 with g_w = A_w^T r_w, which holds
whatever the correlation inside a window. (`method="gn"` instead inflates the
plain estimate by the residuals' integrated autocorrelation time;
`method="channels"` is the sandwich Cov = (A^T A)^-1 (sum_c s_c^2 tau_c
A_c^T A_c) (A^T A)^-1 with each channel c's own noise scale and
autocorrelation time, for weights that are not the noise's; `method="hessian"`
the cluster sandwich with the exact Hessian A^T A + T for its bread, where the
outputs bend within the errors and Gauss-Newton's curvature overstates the
information: `_hessian`.)

A parameter is *not identifiable* when its relative standard error exceeds a
threshold, or when it carries weight in a near-null direction of the global
information (nuisances eliminated by a Schur complement, scaled to unit
diagonal): then the report gives that direction instead of a number.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._fit import FitResult, check_columns, jacobian, residuals, values_of
from ._hessian import second_order_term


@dataclasses.dataclass
class Uncertainty:
    stderr: dict[str, float | None]  # physical units; None where not identifiable
    rel_stderr: dict[str, float]
    identifiable: dict[str, bool]
    reasons: dict[str, str]
    null_directions: list[dict[str, float]]  # unit vectors in the fitted coordinates (log: relative change)
    noise_scale: float  # s, the residual RMS per degree of freedom
    autocorrelation_time: float
    correlation: np.ndarray  # between the global parameters in `names`
    cov_z: np.ndarray  # their covariance in the fitted coordinates
    names: tuple[str, ...]  # the free parameters the outputs depend on
    # their Gauss-Newton step -(A^T A)^-1 A^T r from the point given: how far
    # the optimum of the linearised problem lies (0 at a converged fit)
    step_z: np.ndarray
    # name -> why its error was widened past the curvature's (`_optima.widen`)
    widened: dict[str, str] = dataclasses.field(default_factory=dict)

    def mark_unresolved(self, name: str, reason: str) -> None:
        """A parameter held (not fitted) because the data cannot resolve it."""
        self.stderr[name], self.rel_stderr[name], self.identifiable[name] = None, math.inf, False
        self.reasons[name] = reason

    def to_json(self) -> dict:
        return {
            "noise_scale": self.noise_scale,
            "autocorrelation_time": self.autocorrelation_time,
            "rel_stderr": {k: (v if math.isfinite(v) else None) for k, v in self.rel_stderr.items()},
            "not_identifiable": {k: self.reasons[k] for k, ok in self.identifiable.items() if not ok},
            "null_directions": self.null_directions,
            "widened": dict(self.widened),
        }


def _channel_taus(r: np.ndarray, weight: np.ndarray, max_lag: int = 30) -> list[float | None]:
    """Integrated autocorrelation time of the scored residuals `r` (W, L, C)
    along the windows, per channel (Sokal's window: stop at the first
    non-positive rho); None for a channel with nothing scored."""
    taus = []
    W, L, C = r.shape
    for c in range(C):
        x = r[..., c]
        m = weight[..., c] > 0
        denom = np.sum((x * m) ** 2)
        if denom == 0:
            taus.append(None)
            continue
        tau = 1.0
        for k in range(1, min(max_lag, L - 1)):
            both = m[:, k:] & m[:, :-k]
            rho = np.sum(x[:, k:] * x[:, :-k] * both) / denom
            if rho <= 0:
                break
            tau += 2.0 * rho
        taus.append(tau)
    return taus


def channel_meat(A: np.ndarray, r: np.ndarray, channel: np.ndarray, taus, dof_ratio: float = 1.0) -> np.ndarray:
    """sum_c s_c^2 tau_c A_c^T A_c: the covariance of A^T e for noise e white
    within each channel c (rows `channel == c`) with variance s_c^2 =
    r_c.r_c / (n_c dof_ratio), inflated by its autocorrelation time tau_c."""
    meat = np.zeros((A.shape[1], A.shape[1]))
    for c, tau in enumerate(taus):
        rows = channel == c
        if tau is None or not rows.any():
            continue
        s2 = float(r[rows] @ r[rows]) / (np.count_nonzero(rows) * dof_ratio)
        meat += s2 * tau * (A[rows].T @ A[rows])
    return meat


# above this relative standard error (of a parameter fitted in log
# coordinates) a parameter is said not identifiable
REL_THRESHOLD = 0.5


def too_uncertain(rel: float, threshold: float = REL_THRESHOLD) -> str:
    """The reason given for a relative standard error `rel` past `threshold`."""
    return f"relative standard error {rel:.3g} > {threshold}"


# `uncertainty`'s methods; the fit command takes the first (`fit_logs`'s default)
STDERR_METHODS = ("hessian", "cluster", "gn", "channels")


def _inverse(M: np.ndarray, by_magnitude: bool = False) -> np.ndarray:
    """The pseudo-inverse of the symmetric `M` over its eigenvalues above 1e-14
    of the largest; with `by_magnitude`, of their magnitudes."""
    evals, evecs = np.linalg.eigh(M)
    if by_magnitude:
        evals = np.abs(evals)
    keep = evals > evals.max() * 1e-14
    return (evecs[:, keep] / evals[keep]) @ evecs[:, keep].T


def _exact_bread(problem, y, residual, info, active, blind) -> np.ndarray:
    """The inverse of the exact Hessian `A^T A + T` (`_hessian`; `residual` every
    row of `residuals` at `y`) over the columns of `info` (the active, seen
    parameters, then the nuisances), its eigenvalues taken by magnitude: a fit
    stopped short of its optimum can sit where the sum of squares bends down
    along some direction, and there a negative curvature bounds a parameter no
    less than a positive one (not proven better)."""
    T = second_order_term(problem, y, residual)
    F = len(problem.free)
    glob = np.flatnonzero(active)[~blind]
    idx = np.concatenate([glob, np.arange(F, T.shape[0])])
    return _inverse(info + T[np.ix_(idx, idx)], by_magnitude=True)


def uncertainty(
    result: FitResult, rel_threshold: float = REL_THRESHOLD, null_ratio: float = 1e-9, method: str = "cluster"
) -> Uncertainty:
    """Standard errors of `result.free` (physical units): `method` "cluster" (the
    sandwich over windows, default), "gn" (s^2 tau (A^T A)^-1), "channels"
    (per-channel noise), or "hessian" (the cluster sandwich with the exact
    Hessian A^T A + T for its bread instead of Gauss-Newton's A^T A: `_hessian`)."""
    return uncertainty_at(
        result.problem, result.solution, result.values, result.windows.scored, rel_threshold, null_ratio, method
    )


def uncertainty_at(
    problem,
    y,
    values: dict,
    scored: int,
    rel_threshold: float = REL_THRESHOLD,
    null_ratio: float = 1e-9,
    method="cluster",
) -> Uncertainty:
    """`uncertainty` of the parameters active in `problem` (its mask) at the
    solution `y = (z, nu)`, whose physical values are `values`; `scored`: the
    number of scored residuals."""
    check_columns(problem)
    jac = jacobian(y, problem)
    n_data = int(np.prod(problem.weight.shape))
    r_all = np.asarray(residuals(y, problem))
    r = r_all[:n_data]  # the data, without ridge residuals
    Jz = np.asarray(jac[0])[:n_data]
    Jn = np.asarray(jac[1])[:n_data].reshape(r.size, -1)
    active = np.asarray(problem.mask) > 0
    names = tuple(n for n, a in zip(problem.free, active, strict=True) if a)
    Jz = Jz[:, active]
    # Parameters the outputs do not depend on at all (L_a at 100 Hz: the current
    # settles in microseconds) carry no information; leave them out of the algebra.
    sens = np.linalg.norm(Jz, axis=0)
    blind = sens <= 1e-9 * max(sens.max(), 1e-300)
    seen = tuple(n for n, b in zip(names, blind, strict=True) if not b)
    blind_names = tuple(n for n, b in zip(names, blind, strict=True) if b)
    names = seen
    Jz = Jz[:, ~blind]
    A = np.concatenate([Jz, Jn], axis=1)
    n_glob = Jz.shape[1]
    n = scored
    dof = max(n - A.shape[1], 1)
    s2 = float(r @ r) / dof
    taus = _channel_taus(r.reshape(problem.weight.shape), np.asarray(problem.weight))
    seen_taus = [t for t in taus if t is not None]
    tau = float(np.mean(seen_taus)) if seen_taus else 1.0  # the mean over channels
    info = A.T @ A
    inv = _inverse(info)
    if method in ("cluster", "hessian"):
        # Cluster-robust (sandwich) covariance with the windows as clusters: it
        # holds for any correlation of the residuals inside a window.
        W = problem.weight.shape[0]
        G = np.einsum("wkp,wk->wp", A.reshape(W, -1, A.shape[1]), r.reshape(W, -1))
        meat = G.T @ G * (W / max(W - 1, 1)) * ((n - 1) / dof)
        bread = inv if method == "cluster" else _exact_bread(problem, y, r_all, info, active, blind)
        cov = (bread @ meat @ bread)[:n_glob, :n_glob]
    elif method == "gn":
        cov = s2 * tau * inv[:n_glob, :n_glob]
    elif method == "channels":
        # Each channel its own noise scale and correlation time: the fit's
        # weights need not be the noise's (under the diagnosis's refits the
        # current's mean squared residual was 0.2 and the twist's 0.9).
        W, L, C = problem.weight.shape
        rows = np.asarray(problem.weight).ravel() > 0
        channel = np.tile(np.arange(C), W * L)
        meat = channel_meat(A[rows], r[rows], channel[rows], taus, dof / n)
        cov = (inv @ meat @ inv)[:n_glob, :n_glob]
    else:
        raise ValueError(f"unknown method {method!r} ({', '.join(STDERR_METHODS)})")
    se_z = np.sqrt(np.maximum(np.diag(cov), 0.0))

    # Global information with the nuisances eliminated (Schur complement).
    if Jn.shape[1]:
        Inn = info[n_glob:, n_glob:]
        Izn = info[:n_glob, n_glob:]
        S = info[:n_glob, :n_glob] - Izn @ np.linalg.solve(
            Inn + 1e-12 * np.eye(len(Inn)) * np.trace(Inn) / len(Inn), Izn.T
        )
    else:
        S = info
    d = np.sqrt(np.maximum(np.diag(S), 1e-300))
    Sn = S / np.outer(d, d)
    lam, V = np.linalg.eigh(Sn)
    coords = dict(zip(problem.free, problem.coords, strict=True))
    stderr, rel, ident, reasons = {}, {}, {}, {}
    null_dirs = []
    weak = lam < lam.max() * null_ratio
    in_null = np.zeros(n_glob, bool)
    for k in np.flatnonzero(weak):
        # back from unit-diagonal to the fitted coordinates (relative changes for
        # log-parametrised quantities): the direction a user can read
        v = V[:, k] / d
        v = v / np.linalg.norm(v)
        in_null |= np.abs(v) > 0.3
        null_dirs.append({names[j]: float(v[j]) for j in np.argsort(-np.abs(v)) if abs(v[j]) > 0.05})
    dscale = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.outer(np.maximum(dscale, 1e-300), np.maximum(dscale, 1e-300))
    at = None  # the values at y, for names `values` lacks (the rest offset of a stage's dict)
    for j, name in enumerate(names):
        transform, scale, lo, hi = coords[name]
        if name in values:
            v = values[name]
        else:
            at = values_of(problem, y[0]) if at is None else at
            v = float(at[name])
        if transform == "log":
            se = abs(v) * se_z[j]
        elif transform == "logit":
            s = (v - lo) / (hi - lo)
            se = (hi - lo) * s * (1 - s) * se_z[j]
        else:
            se = scale * se_z[j]
        rel[name] = float(se / abs(v)) if v != 0 else math.inf
        if in_null[j]:
            ident[name], reasons[name] = (
                False,
                "in a near-null direction of the information (see null_directions)",
            )
        elif transform == "log" and se_z[j] > rel_threshold:
            ident[name], reasons[name] = False, too_uncertain(rel[name], rel_threshold)
        else:
            ident[name], reasons[name] = True, ""
        stderr[name] = float(se) if ident[name] else None
    for name in blind_names:
        stderr[name], rel[name], ident[name] = None, math.inf, False
        reasons[name] = "the outputs do not depend on it in this log (zero sensitivity)"
    return Uncertainty(
        stderr=stderr,
        rel_stderr=rel,
        identifiable=ident,
        reasons=reasons,
        null_directions=null_dirs,
        noise_scale=math.sqrt(s2),
        autocorrelation_time=tau,
        correlation=corr,
        cov_z=cov,
        names=names,
        step_z=-(inv @ (A.T @ r))[:n_glob],
    )


__all__ = [
    "REL_THRESHOLD",
    "STDERR_METHODS",
    "Uncertainty",
    "channel_meat",
    "too_uncertain",
    "uncertainty",
    "uncertainty_at",
]
