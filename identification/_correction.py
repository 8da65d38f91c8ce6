"""A generic learned correction inside the physics, for mismatches outside the
catalogue: a sparse regression over a feature library that enters the load's
force balance and the shaft's torque balance.

    F_corr(x, v)       = sum_k h_k(x) a_k     + g_k(x) b_k tanh(v / v_eps)         [N]
    tau_corr(theta, w) = sum_k h_k(theta) c_k + g_k(theta) d_k tanh(omega / w_eps) [N m]

over the range the training span visits. The forces' h_k are piecewise-linear
hats (`_hats`: a linear spline), continued beyond the outer centres by their
outer segment's line: a validation span that goes higher than the training one
meets a cable's pull where it is largest (bumps alone fell to zero there, in
blind run 8), and a ramp is represented exactly away from its knee, so its
slope carries on (Gaussian bumps continued by their tangent at the edge: eight
fitted by least squares to a cable's 0.365 N/mm ramp of blind run 9 have -0.12
N/mm there, and the correction gained 86 % where the true cable gains 99.6 %).
The friction's g_k are Gaussian bumps, more of them than hats (a sticky
stretch has sharp edges: `FeatureLibrary`), that keep their edge value
(`_bumps`; continued linearly, a friction grew without bound: blind run 10). a, c are
position-dependent forces (a spring, a cable, a magnet), b, d position-dependent
friction (a rough stretch of guide, a tight spot of the strands). The weights
enter the dynamics linearly, so each group is fitted alone, ridge-regularised,
by a few Levenberg-Marquardt steps taken on the host (`fit_groups`: a compiled
Jacobian, the damped step by least squares), not by a second compiled solver;
one Jacobian at the start serves every group's first step. A friction
profile's median is then moved into the constant friction beside it
(`recentred`: only their difference is seen). The result is described by
where it acts, how large it is and which state variables it depends on.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

import tsa_jax as T
from tsa_jax._effects import OMEGA_EPS, V_EPS

from ._fit import Problem, _sum_squares, residuals

GROUPS = ("load_static", "load_friction", "shaft_static", "shaft_friction")


@dataclasses.dataclass(frozen=True)
class FeatureLibrary:
    """`extra` term of `TSAPlant`. Weights `w`, in `names()` order: for each
    basis (the static hats, then the friction bumps) its x centres and width and
    its theta centres and width, then a (n_static), b (n_friction), c
    (n_static), d (n_friction); centres and widths are held, a-d fitted.
    Hashable, and the same for every log, so one compiled fit serves them all.

    Friction has more centres than the forces: a sticky stretch of 4-8 mm has
    sharp edges, and with 8 bumps over a 20 mm stroke the correction gained 62 %
    on blind run 12's where the true model gains 85 % (12: 84 %). The forces'
    slope beyond the range is their outer segment's, which shortens as centres
    are added: at 12 everywhere, run 12's cables fell from 97.8 % and 99.3 % to
    95.7 % and 97.7 %."""

    n_static: int = 8
    n_friction: int = 12

    def bases(self) -> tuple[tuple[str, int], ...]:
        """(name prefix, centres) of each basis, in their order in `w`."""
        return (("", self.n_static), ("f", self.n_friction))

    def split(self, w) -> tuple:
        """`w` cut into its twelve parts: per basis (static, then friction) its
        x centres, x width, theta centres and theta width; then a, b, c, d."""
        sizes = [n for _, K in self.bases() for n in (K, 1, K, 1)] + [self.size(g) for g in GROUPS]
        ends = np.cumsum((0, *sizes))
        return tuple(w[i:j] for i, j in zip(ends[:-1], ends[1:], strict=True))

    def __call__(self, theta, omega, x, v, w):
        sx, sxw, st, stw, fx, fxw, ft, ftw, a, b, c, d = self.split(w)
        # Forces go on along their outer segment beyond the outer centres,
        # friction keeps its edge value: continued by its tangent, a sticky
        # stretch near the top of the training range became a friction growing
        # without bound above it (in blind run 10, 13 times the baseline's
        # validation loss on a log whose validation span rose 10 mm higher).
        # Centres and widths are held (no fit frees them), but they reach the
        # simulation in one weight vector with the fitted a-d, so their tangents
        # are dense zeros: dropped here, they cost nothing in the Jacobian's
        # forward pass (the library took 70 % of it, bench_jacobian.py).
        sx, sxw, st, stw, fx, fxw, ft, ftw = map(jax.lax.stop_gradient, (sx, sxw, st, stw, fx, fxw, ft, ftw))
        force = _spline(x, sx, sxw[0], a) + _bump_sum(x, fx, fxw[0], b) * jnp.tanh(v / V_EPS)
        torque = _spline(theta, st, stw[0], c) + _bump_sum(theta, ft, ftw[0], d) * jnp.tanh(omega / OMEGA_EPS)
        return force, torque

    def size(self, group: str) -> int:
        """How many weights `group` (one of GROUPS) has."""
        return self.n_static if group.endswith("static") else self.n_friction

    def names(self) -> tuple[str, ...]:
        """The weights' names, in their order in `w`."""
        out = []
        for basis, K in self.bases():
            for var in ("x", "t"):
                out += [f"{basis}c{var}{k}" for k in range(K)] + [f"{basis}w{var}"]
        return (*out, *weight_names(self))


def _hats(s, centres, width):
    """Piecewise-linear hats max(0, 1 - |s - c_k| / w), shape (..., K), for
    centres spaced by w: any weighted sum interpolates its weights linearly, and
    beyond the outer centres the outer two hats continue their lines (1 + u and
    1 - u, u = (s - c_k) / w), so the sum goes on along its outer segment."""
    s = jnp.asarray(s)[..., None]
    u = (s - centres) / width
    K = centres.shape[-1]
    k = jnp.arange(K)
    up = jnp.where(k == K - 1, 1.0 + u, jnp.where(k == K - 2, 1.0 - u, 0.0))
    down = jnp.where(k == 0, 1.0 - u, jnp.where(k == 1, 1.0 + u, 0.0))
    inside = jnp.maximum(1.0 - jnp.abs(u), 0.0)
    return jnp.where(s > centres[-1], up, jnp.where(s < centres[0], down, inside))


def _spline(s, centres, width, coef):
    """sum_k h_k(s) coef_k for the hats of `_hats` (centres spaced by `width`),
    as the linear interpolation it is: coef_i + (u - i)(coef_i+1 - coef_i),
    u = (s - c_0) / width, i = floor(u) clipped to [0, K - 2] (so beyond the
    outer centres the outer segment goes on). Two weights gathered instead of K
    hats built and summed."""
    K = centres.shape[-1]
    u = (jnp.asarray(s) - centres[0]) / width
    i = jax.lax.stop_gradient(jnp.clip(jnp.floor(u), 0, K - 2))
    k = i.astype(jnp.int32)
    lo = coef[k]
    return lo + (u - i) * (coef[k + 1] - lo)


@jax.custom_jvp
def _bump_sum(s, centres, width, coef):
    """sum_k g_k(s) coef_k for the bumps of `_bumps`. Its derivative is taken by
    hand: d/ds is one number per sample, formed once, and the weights' tangents
    meet the bumps in one product, where JAX's own rule would push every tangent
    through each of the K bumps."""
    return jnp.sum(_bumps(s, centres, width) * coef, axis=-1)


def _bump_sum_jvp(primals, tangents):
    s, centres, width, coef = primals
    ds, dc, dw, dcoef = tangents
    if not (isinstance(dc, SymbolicZero) and isinstance(dw, SymbolicZero)):  # moving centres: JAX's rule
        pairs = zip(primals, tangents, strict=True)
        dense = tuple(jnp.zeros_like(p) if isinstance(t, SymbolicZero) else t for p, t in pairs)
        return jax.jvp(lambda *a: jnp.sum(_bumps(*a[:3]) * a[3], axis=-1), primals, dense)
    g, dg = jax.jvp(lambda q: _bumps(q, centres, width), (s,), (jnp.ones_like(s),))
    out = jnp.sum(g * coef, axis=-1)
    tangent = jnp.zeros_like(out)
    if not isinstance(ds, SymbolicZero):
        tangent = tangent + jnp.sum(dg * coef, axis=-1) * ds
    if not isinstance(dcoef, SymbolicZero):
        tangent = tangent + g @ dcoef
    return out, tangent


_bump_sum.defjvp(_bump_sum_jvp, symbolic_zeros=True)


def _bumps(s, centres, width):
    """Gaussian bumps exp(-(s_e - c_k)^2 / 2 w^2), shape (..., K), s_e = s
    clipped to [c_0, c_K-1]: beyond the outer centres each keeps its edge
    value, so any weighted sum stays bounded there."""
    edge = jnp.clip(jnp.asarray(s), centres[0], centres[-1])[..., None]
    return jnp.exp(-0.5 * ((edge - centres) / width) ** 2)


def library_specs(lib: FeatureLibrary, x_range, theta_range) -> tuple[tuple, dict]:
    """ParamSpecs of the library's weights and the held values of centres and
    widths (spread over the ranges the log visits). The specs are static in the
    compiled fit, so they carry no per-log number: the centres travel as values
    and one compilation serves every log."""
    specs, held = [], {}

    def spec(name, nominal, scale, lo, hi, doc):
        specs.append(T.ParamSpec(name, "", nominal, lo, hi, "linear", scale, "correction", doc))

    for basis, K in lib.bases():
        for var, span, floor, unit, bound in (("x", x_range, 1e-4, "m", 10.0), ("t", theta_range, 1e-2, "rad", 1e4)):
            centres, width = _grid(span, K, floor)
            for k in range(K):
                spec(f"{basis}c{var}{k}", 0.0, 1.0, -bound, bound, f"{var} centre [{unit}]")
                held[f"{basis}c{var}{k}"] = centres[k]
            spec(f"{basis}w{var}", 1.0, 1.0, 0.0, bound, f"{var} width [{unit}]")
            held[f"{basis}w{var}"] = width
    for g, scale in zip(GROUPS, (0.1, 0.1, 1e-3, 1e-3), strict=True):
        for k in range(lib.size(g)):
            spec(f"{g}{k}", 0.0, scale, -1e3, 1e3, f"{g} weight {k}")
    assert tuple(sp.name for sp in specs) == lib.names()
    return tuple(specs), held


def _grid(span, K, floor):
    """K centres spread over `span`, spaced by the width (at least `floor`):
    on a span shorter than (K - 1) floor they spread about its middle instead,
    so that the hats stay spaced by their width and interpolate their weights."""
    width = (span[1] - span[0]) / (K - 1)
    if width >= floor:
        return [float(v) for v in np.linspace(*span, K)], float(width)
    mid = 0.5 * (span[0] + span[1])
    return [float(mid + (k - 0.5 * (K - 1)) * floor) for k in range(K)], float(floor)


def weight_names(lib: FeatureLibrary) -> tuple[str, ...]:
    return tuple(f"{g}{k}" for g in GROUPS for k in range(lib.size(g)))


def _weights(lib: FeatureLibrary, values: dict, group: str) -> np.ndarray:
    return np.array([values[f"{group}{k}"] for k in range(lib.size(group))])


def _basis(lib: FeatureLibrary, values: dict, group: str, grid) -> np.ndarray:
    """`group`'s basis functions (hats or bumps) on `grid`, shape (len(grid), K),
    at the centres and width held in `values`."""
    var = "x" if group.startswith("load") else "t"
    prefix, basis = ("", _hats) if group.endswith("static") else ("f", _bumps)
    centres = np.array([values[f"{prefix}c{var}{k}"] for k in range(lib.size(group))])
    return np.asarray(basis(jnp.asarray(grid), jnp.asarray(centres), values[f"{prefix}w{var}"]))


# The catalogue's constant friction beside each friction group. The load sees
# only f_c - b(x) (the friction enters as -f_c tanh(v / v_eps), the profile as
# +b(x) tanh(v / v_eps)), the shaft tau_c - d(theta) where motor Coulomb
# friction is in the model; so a fit splits a constant between them as its
# ridge and its start make it. Beside a 0.7 N sticky stretch of 6 mm on a
# 0.3 N guide the correction's refit left f_c at 0.134 N and the rest of the
# friction in a profile negative everywhere (f_down = f_c - f_asym came out
# -0.06 N: unphysical, where 0.1 N was true).
FOLDS = {"load_friction": "f_c", "shaft_friction": "tau_c"}


def recentred(lib: FeatureLibrary, values: dict, group: str, x_range, theta_range, lower: float = 0.0) -> dict:
    """`values` with `group`'s profile less its median m over the range
    (`describe`'s grid) and m taken from the constant friction `FOLDS[group]`:
    f_c' = f_c - m, b'(x) = b(x) - m, so f_c' - b'(x) = f_c - b(x) and the
    friction outside the stretch where the profile acts is f_c'. The constant
    is represented in the bumps by least squares, to about 1 % of m (4 % at
    the ends of the range). f_c' is kept at or above `lower` (its bound); a
    group without a fold is returned as it is."""
    name = FOLDS.get(group)
    if name is None or name not in values:
        return dict(values)
    grid = np.linspace(*(x_range if group.startswith("load") else theta_range), 200)
    B = _basis(lib, values, group, grid)
    w = _weights(lib, values, group)
    m = float(np.median(B @ w))
    m = min(m, float(values[name]) - lower)  # the constant friction stays physical
    ones = np.linalg.lstsq(B, np.ones(grid.size), rcond=None)[0]
    out = {**values, name: float(values[name]) - m}
    out.update({f"{group}{k}": float(v) for k, v in enumerate(w - m * ones)})
    return out


def describe(lib: FeatureLibrary, values: dict, x_range, theta_range) -> dict:
    """What the fitted correction looks like: its size per group, where it acts,
    and the mechanism that pattern suggests."""
    xs = np.linspace(*x_range, 200)
    ts = np.linspace(*theta_range, 200)
    out = {}
    for g in GROUPS:
        grid = xs if g.startswith("load") else ts
        profile = _basis(lib, values, g, grid) @ _weights(lib, values, g)
        # A constant part is what the baseline's own terms (f_c, the spring's
        # preload) trade against: where it acts is read off the profile less its
        # median, as the contiguous stretch around its extreme above half of it.
        rel = profile - np.median(profile)
        j = int(np.argmax(np.abs(rel)))
        peak = float(abs(rel[j]))
        active = np.zeros_like(grid, bool)
        if peak > 0:
            above = (np.abs(rel) > 0.5 * peak) & (np.sign(rel) == np.sign(rel[j]))
            lo = hi = j
            while lo > 0 and above[lo - 1]:
                lo -= 1
            while hi < grid.size - 1 and above[hi + 1]:
                hi += 1
            active[lo : hi + 1] = True
        out[g] = {
            "peak": peak,
            "unit": "N" if g.startswith("load") else "N m",
            "variable": "x" if g.startswith("load") else "theta",
            "active_range": [float(grid[active].min()), float(grid[active].max())] if active.any() else None,
            "sign": float(np.sign(rel[j])) if peak > 0 else 0.0,
            "profile": profile,
            "grid": grid,
        }
        ramp = hinge(grid, profile) if g.endswith("static") and peak > 0 else None
        if ramp is not None:
            # A force that sets in at a knee and grows from there (a cable, a
            # second spring): where it acts starts at the knee, not where it is
            # largest (the top of the stroke).
            out[g].update(
                ramp,
                active_range=[ramp["knee"], float(grid[-1])]
                if ramp["side"] == "above"
                else [float(grid[0]), ramp["knee"]],
                sign=float(np.sign(ramp["slope"])),
                peak=float(abs(ramp["slope"]) * ramp["reach"]),
            )
    return out


HINGE_R2 = 0.95


def hinge(grid: np.ndarray, profile: np.ndarray, min_r2: float = HINGE_R2) -> dict | None:
    """The best hinge `c + s max(g - k, 0)` (side "above") or `c + s max(k - g, 0)`
    ("below") through `profile`, least squares over knees `k` on the grid (its
    outer tenths excluded), if it explains at least `min_r2` of the profile's
    variance and clearly more than a straight line (that has no knee); else
    None. Returns knee, slope (per unit of the grid's variable), offset `c`,
    side, the distance it acts over (reach) and r2 (`ramp_curve` draws it)."""
    sst = float(np.sum((profile - profile.mean()) ** 2))
    if sst <= 0:
        return None
    n, best = grid.size, None
    for side in ("above", "below"):
        for k in grid[n // 10 : n - n // 10]:
            h = _hinge_basis(grid, k, side)
            A = np.stack([np.ones_like(grid), h], axis=1)
            coef, *_ = np.linalg.lstsq(A, profile, rcond=None)
            r2 = 1.0 - float(np.sum((A @ coef - profile) ** 2)) / sst
            if best is None or r2 > best["r2"]:
                reach = float(grid[-1] - k if side == "above" else k - grid[0])
                best = {
                    "knee": float(k),
                    "slope": float(coef[1]),
                    "offset": float(coef[0]),
                    "side": side,
                    "reach": reach,
                    "r2": r2,
                }
    # a straight line over the whole range (an extra spring) has no knee
    line = np.polyval(np.polyfit(grid, profile, 1), grid)
    r2_line = 1.0 - float(np.sum((line - profile) ** 2)) / sst
    return best if best["r2"] >= min_r2 and best["r2"] - r2_line > 0.005 else None


def _hinge_basis(grid, knee, side):
    return np.maximum((grid - knee) if side == "above" else (knee - grid), 0.0)


def ramp_curve(grid, ramp: dict) -> np.ndarray:
    """The hinge `hinge` found, on `grid`."""
    return ramp["offset"] + ramp["slope"] * _hinge_basis(grid, ramp["knee"], ramp["side"])


@eqx.filter_jit
def _linearise(problem: Problem, z, nu):
    """Residuals and their Jacobian in `z` (nuisances held at `nu`)."""
    f = lambda zz: residuals((zz, nu), problem)  # noqa: E731
    return f(z), jax.jacfwd(f)(z)


def fit_groups(problem: Problem, masks: np.ndarray, z0, nu, max_iter: int = 6, rtol: float = 1e-3, report=None):
    """Fit each row of `masks` (the active columns of `z`) from `z0`, the window
    nuisances held at `nu`, by `levenberg_marquardt` on the host with the
    Jacobian from the compiled `_linearise`. `problem.mask` must cover every
    row's columns (a column outside a row stays at `z0`, for a weight zero).
    The correction's weights enter the dynamics linearly, so a few steps do;
    one Jacobian at `z0` serves every row's first step. Returns the solutions
    (one row per mask) and their sums of squares."""
    r0, J0 = (np.asarray(a) for a in _linearise(problem, z0, nu))
    linearise = lambda z: tuple(np.asarray(a) for a in _linearise(problem, jnp.asarray(z), nu))  # noqa: E731
    sum_squares = lambda z: float(_sum_squares(problem, (jnp.asarray(z), nu)))  # noqa: E731
    zs, ssqs = [], []
    for g, m in enumerate(np.asarray(masks)):
        step = None if report is None else (lambda it, ssq, g=g: report(g, it, ssq))
        z, ssq = levenberg_marquardt(
            linearise, sum_squares, np.array(z0), np.flatnonzero(m > 0), (r0, J0), max_iter, rtol, step
        )
        zs.append(z)
        ssqs.append(ssq)
    return jnp.asarray(np.stack(zs)), np.asarray(ssqs)


UNDAMPED = 1e-2


def levenberg_marquardt(linearise, sum_squares, z, cols, first, max_iter: int = 6, rtol: float = 1e-3, report=None):
    """Levenberg-Marquardt in the columns `cols` of `z`: the damped step
    `min |r + J dz|^2 + lam |D dz|^2` (D: the columns' norms) by least squares,
    `lam` raised tenfold until the sum of squares falls and lowered after a
    success. `linearise(z)` gives `(r, J)`, `first` is that at the start.
    Stops after `max_iter` steps, when no step lowers the sum of squares, or
    when a step taken at `lam <= UNDAMPED` (within about 1 % of Gauss-Newton's)
    gains under `rtol` of it. Returns the point and its sum of squares."""
    (r, J), lam = first, 1e-3
    ssq = float(r @ r)
    for it in range(max_iter):
        if it:
            r, J = linearise(z)
        A = J[:, cols]
        norms = np.linalg.norm(A, axis=0)
        D = np.maximum(norms, 1e-12 * max(norms.max(), 1e-300))
        for _ in range(8):
            M = np.concatenate([A, np.sqrt(lam) * np.diag(D)])
            dz = np.linalg.lstsq(M, np.concatenate([-r, np.zeros(len(cols))]), rcond=None)[0]
            trial = z.copy()
            trial[cols] += dz
            new = sum_squares(trial)
            if np.isfinite(new) and new < ssq:
                break
            lam *= 10.0
        else:
            break
        # A step the damping shortened gains little because it is short, not
        # because the minimum is near: only a nearly undamped step's gain says so.
        settled = ssq - new <= rtol * new and lam <= UNDAMPED
        lam = max(lam / 10.0, 1e-9)
        z, ssq = trial, new
        if report:
            report(it + 1, ssq)
        if settled:
            break
    return z, ssq
