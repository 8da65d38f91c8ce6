"""Controller design from identified parameters: the `tsa-controller/1`
document of an ARC, a seed-faithful ARC or an LQR (NumPy only).

What the design derives, from `params.json` values, their standard errors and
the rig:
- the static map of the string along the working stroke (`static_map`): twist,
  tension, transmission ratio `h = theta r^2 / p` and the compliance factor
  `c_k = (dx/dtheta) / h`;
- parameter bounds: each identified value `v` with standard error `s` (or,
  where it is null, the default relative spread `DEFAULT_SIGMA`) spans
  `v (1 +- n_sigma s / v)`, floored at 20 % of `v`; the ARC's lumped parameters
  take the extremes of their factors. Effects that the model does not contain
  (strand and motor Coulomb friction, a constant torque) get bounds from
  `UNMODELLED` around zero;
- adaptation scales: `gain_k = gamma * range_k / (rms W_k * Z_TYP)`, so that the
  estimate crosses its range in about 1/gamma s when the regressor is typical
  and the sliding variable is 1 mm/s (seed's review, point 4);
- the seed's `K_tau(x) = alpha + beta exp(-gamma x)`, fitted to `h` over the
  stroke (`fit_k_tau`);
- the LQR of the linearised model at mid-stroke (`tsa_jax.control.lqr`).
"""

from __future__ import annotations

import math

import numpy as np

from .._kinematics import twist_limit
from .._rigconfig import RigConfig
from ..hil import _law_arc, _law_arc_seed
from ..hil.controllers import SCHEMA, check_document

DEFAULT_SIGMA = 0.10  # relative standard error assumed where params.json has none
N_SIGMA = 3.0
Z_TYP = 1e-3  # m/s
E2_TYP = 0.05  # A
UNMODELLED = {"mu_s": (-0.05, 0.3), "tau_c": (-0.002, 0.015), "d": (-0.01, 0.01)}  # -, N m, N m
MAX_REV = 35.0  # default upper end of the safe twist range (tsa_jax.synth)

SEED_GAINS = {"k1": 10.0, "K": 3.0, "K1": 7.0}  # Jiang 2020, section 5
DEFAULT_GAINS = {
    "arc": {
        **SEED_GAINS,
        "eps": 0.02,
        "delta": 0.02,
        "lam": 30.0,
        "eps1": 1.0,
        "delta1": 0.1,
        "gamma": 0.5,
        "gamma1": 0.2,
        "w_x": 10.0,
        "w_theta": 150.0,
    },
    "arc_seed": {
        **SEED_GAINS,
        "eps": 0.05,
        "eps1": 10.0,
        "gamma": 0.5,
        "gamma1": 1.0,
        "w_x": 30.0,
        "w_theta": 60.0,
    },
    "lqr": {"w_x": 10.0, "w_theta": 150.0},
}
BRYSON = {"e_max": 1e-3, "de_max": 0.01, "z_max": 1e-3, "u_max": 1.0}  # LQR weights (Bryson's rule)


def static_map(values: dict, rig: RigConfig, x: np.ndarray):
    """Quasi-static string along positions `x` [m]: tension `F = m g + k_ext (x -
    x_ext)`, twist `theta` that holds the load there (strands stretched by the
    tension), transmission `h = theta r^2 / p`, and `c_k = (dx/dtheta) / h`."""
    x = np.asarray(x, float)
    n, l0 = float(rig.n_strands), rig.string_length_m
    F = rig.load_mass_kg * rig.g_m_per_s2 + rig.spring_k_n_per_m * (x - rig.spring_free_x_m)
    p = values["p0"] - x
    l = np.full_like(x, l0)
    for _ in range(30):
        l = l0 + F * l / (n * p * values["k_s"])
    theta = np.sqrt(np.maximum(l * l - p * p, 0.0)) / values["r"]
    h = theta * values["r"] ** 2 / p
    if x.size > 2:
        c_k = 1.0 / (h * np.gradient(theta, x))
    else:
        c_k = np.ones_like(x)
    return {"F": F, "theta": theta, "h": h, "c_k": c_k}


def rest_length(values: dict, rig: RigConfig, theta0: float, x0: float = 0.0) -> float:
    """`p0` [m] for the rig at rest at twist `theta0` with the load at `x0`."""
    F = rig.load_mass_kg * rig.g_m_per_s2 + rig.spring_k_n_per_m * (x0 - rig.spring_free_x_m)
    q = theta0 * values["r"]
    l = rig.string_length_m
    for _ in range(50):
        p = math.sqrt(l * l - q * q)
        l = rig.string_length_m + F * l / (rig.n_strands * p * values["k_s"])
    return x0 + math.sqrt(l * l - q * q)


def twist_range(rig: RigConfig, r: float, theta_rest: float, max_rev: float = MAX_REV) -> tuple[float, float]:
    """Safe twist range [rad]: from half the rest twist (the pretwist keeps the
    string out of its irregular initial phase, seed section 5) up to the
    smaller of `max_rev` (the low-hysteresis limit) and 80 % of the packing
    limit of eqs. (8)-(9) (`tsa_jax.twist_limit`)."""
    theta_pack, _ = twist_limit(rig.string_length_m, r, rig.strand_radius_m, rig.n_strands)
    hi = min(max_rev * 2 * math.pi, 0.8 * float(theta_pack))
    return 0.5 * theta_rest, hi


def rel_sigma(name: str, values: dict, stderr: dict | None, default: float = DEFAULT_SIGMA) -> float:
    s = (stderr or {}).get(name)
    if s is None or not math.isfinite(float(s)) or values.get(name, 0.0) == 0.0:
        return default
    return abs(float(s) / values[name])


def factor_range(sig: float, n_sigma: float = N_SIGMA) -> tuple[float, float]:
    """Multiplicative range `(1 - n s, 1 + n s)`, floored at 0.2."""
    return max(1.0 - n_sigma * sig, 0.2), 1.0 + n_sigma * sig


def fit_k_tau(x: np.ndarray, h: np.ndarray) -> dict:
    """Least-squares `h(x) ~ alpha + beta exp(-gamma x)` (the seed's eq. 11):
    linear in alpha, beta for each gamma on a grid, then the best gamma."""
    x = np.asarray(x, float)
    span = max(np.ptp(x), 1e-6)
    best = None
    for gamma in np.geomspace(0.05 / span, 50.0 / span, 400):
        A = np.stack([np.ones_like(x), np.exp(-gamma * x)], axis=1)
        coef, *_ = np.linalg.lstsq(A, h, rcond=None)
        err = float(np.sqrt(np.mean((A @ coef - h) ** 2)))
        if best is None or err < best[0]:
            best = (err, float(coef[0]), float(coef[1]), float(gamma))
    err, alpha, beta, gamma = best
    return {
        "alpha": alpha,
        "beta": beta,
        "gamma": gamma,
        "rms_error_m": err,
        "rms_h_m": float(np.sqrt(np.mean(h**2))),
    }


def _bounds_of(value: float, lo_f: float, hi_f: float) -> list[float]:
    a, b = value * lo_f, value * hi_f
    return [min(a, b), max(a, b)]


def _along_reference(values, rig, ref, dt):
    """Quasi-static signals along the reference sampled every `dt` s (for the
    regressors' scales)."""
    x, dx, ddx = ref[:, 0], ref[:, 1], ref[:, 2]
    grid = np.linspace(x.min(), max(x.max(), x.min() + 1e-4), 200)
    sm = static_map(values, rig, grid)
    h = np.interp(x, grid, sm["h"])
    c_k = np.interp(x, grid, sm["c_k"])
    F = np.interp(x, grid, sm["F"]) + rig.load_mass_kg * ddx
    theta = np.interp(x, grid, sm["theta"])
    omega = dx / (c_k * h)
    hdot = np.gradient(h) / dt
    return {
        "x": x,
        "dx": dx,
        "ddx": ddx,
        "h": h,
        "c_k": c_k,
        "F": F,
        "theta": theta,
        "omega": omega,
        "hdot": hdot,
    }


def _rms(a, floor):
    return max(float(np.sqrt(np.mean(np.square(a)))), floor)


def design(
    kind: str,
    values: dict,
    rig: RigConfig,
    ref: np.ndarray,
    rate_hz: float = 100.0,
    stderr: dict | None = None,
    gains: dict | None = None,
    theta_rest: float | None = None,
    max_rev: float = MAX_REV,
    effects: dict | None = None,
    n_sigma: float = N_SIGMA,
    default_sigma: float = DEFAULT_SIGMA,
    notes: str = "",
) -> dict:
    """A `tsa-controller/1` document for `kind` from identified `values` (flat
    `Params` names, SI), their `stderr`, the rig and the reference `ref` (N, 3)
    the controller is designed for (its stroke sets the operating point)."""
    from . import lqr as _lqr

    if kind not in DEFAULT_GAINS:
        raise ValueError(f"unknown controller kind {kind!r}")
    ref = np.asarray(ref, float)
    dt_ref = 1.0 / rate_hz
    v = dict(values)
    sig = {k: rel_sigma(k, v, stderr, default_sigma) for k in ("R", "L_a", "K_t", "K_b", "J", "b", "r", "k_s")}
    if (stderr or {}).get("L_a") is None:
        sig["L_a"] = None  # not identifiable from 100 Hz data: wide bounds below
    fr = {k: factor_range(s, n_sigma) for k, s in sig.items() if s is not None}
    along = _along_reference(v, rig, ref, dt_ref)
    if theta_rest is None:
        theta_rest = float(static_map(v, rig, np.array([0.0]))["theta"][0])
    th_lo, th_hi = twist_range(rig, v["r"], theta_rest, max_rev)
    F_peak = float(np.max(along["F"]))
    limits = {
        "supply_v": rig.supply_v,
        "theta_min_rad": th_lo,
        "theta_max_rad": th_hi,
        "f_max_N": max(2.0 * F_peak, 20.0),
        "i_max_A": 1.5,
    }
    g = dict(DEFAULT_GAINS[kind])
    g.update(gains or {})
    Kt = v["K_t"]
    Kt_lo, Kt_hi = Kt * fr["K_t"][0], Kt * fr["K_t"][1]
    bounds, initial, scale = {}, {}, {}
    design_info = {
        "source": notes,
        "n_sigma": n_sigma,
        "default_sigma": default_sigma,
        "relative_sigma": sig,
        "stroke_m": [float(ref[:, 0].min()), float(ref[:, 0].max())],
        "theta_rest_rad": theta_rest,
        "peak_quasistatic_force_N": F_peak,
    }

    # step 2 (both ARCs): R, K_b, L_a
    if kind in ("arc", "arc_seed"):
        L_lo, L_hi = (0.2, 5.0) if sig["L_a"] is None else fr["L_a"]
        for name, f in (("R", fr["R"]), ("K_b", fr["K_b"]), ("L_a", (L_lo, L_hi))):
            bounds[name] = _bounds_of(v[name], *f)
            initial[name] = v[name]
        I_typ = _rms(along["h"] * along["F"] / Kt, 0.05)
        w_typ = _rms(along["omega"], 1.0)
        dI_typ = _rms(np.gradient(along["h"] * along["F"] / Kt) * rate_hz, 0.01)
        for name, w in (("R", I_typ), ("K_b", w_typ), ("L_a", dI_typ)):
            scale[name] = (bounds[name][1] - bounds[name][0]) / (w * E2_TYP)

    if kind == "arc":
        ck = float(np.mean(along["c_k"]))
        r_lo, r_hi = fr["r"]
        J_lo, J_hi = v["J"] * fr["J"][0], v["J"] * fr["J"][1]
        ctau = (r_lo**2, r_hi**2)
        ck_rng = (ck * ctau[0] / 1.1, ck * ctau[1] * 1.1)  # compliance known to about 10 %
        mu_lo, mu_hi = UNMODELLED["mu_s"]
        tc_lo, tc_hi = UNMODELLED["tau_c"]
        d_lo, d_hi = UNMODELLED["d"]
        mu0 = (effects or {}).get("mu_s", 0.0)
        tc0 = (effects or {}).get("tau_c", 0.0)
        b_lo, b_hi = v["b"] * fr["b"][0], v["b"] * fr["b"][1]
        rows = {
            "J_ck/K_t": (v["J"] / (ck * Kt), [J_lo / (ck_rng[1] * Kt_hi), J_hi / (ck_rng[0] * Kt_lo)]),
            "J/K_t": (v["J"] / Kt, [J_lo / Kt_hi, J_hi / Kt_lo]),
            "b/K_t": (v["b"] / Kt, [b_lo / Kt_hi, b_hi / Kt_lo]),
            "c_tau/K_t": (1.0 / Kt, [ctau[0] / Kt_hi, ctau[1] / Kt_lo]),
            "mu_c_tau/K_t": (mu0 / Kt, [mu_lo * ctau[1] / Kt_lo, mu_hi * ctau[1] / Kt_lo]),
            "tau_c/K_t": (tc0 / Kt, [tc_lo / Kt_lo, tc_hi / Kt_lo]),
            "d/K_t": (0.0, [d_lo / Kt_lo, d_hi / Kt_lo]),
        }
        h, F, om = along["h"], along["F"], along["omega"]
        typ = {
            "J_ck/K_t": _rms(along["ddx"] / h, 1.0),
            "J/K_t": _rms(along["hdot"] * om / h, 1.0),
            "b/K_t": _rms(om, 1.0),
            "c_tau/K_t": _rms(h * F, 1e-3),
            "mu_c_tau/K_t": _rms(h * F, 1e-3),
            "tau_c/K_t": 1.0,
            "d/K_t": 1.0,
        }
        for name in _law_arc.PARAMS:
            x0, (lo, hi) = rows[name]
            bounds[name] = [lo, hi]
            initial[name] = float(np.clip(x0, lo, hi))
            scale[name] = (hi - lo) / (typ[name] * Z_TYP)
        design_info["compliance_factor_c_k"] = ck
    elif kind == "arc_seed":
        grid = np.linspace(ref[:, 0].min(), ref[:, 0].max(), 200)
        sm = static_map(v, rig, grid)
        kt = fit_k_tau(grid, sm["h"])
        design_info["k_tau"] = kt
        r_lo, r_hi = fr["r"]
        f_scale = (r_lo**2, r_hi**2)
        alpha, beta, gam = kt["alpha"], kt["beta"], kt["gamma"]
        E = np.exp(-gam * along["x"])
        A = (rig.load_mass_kg * along["ddx"] + along["F"]) / Kt
        f_rng = 3.0 * v.get("f_c", 0.3) + 1.0  # N: friction and model error inside theta_3, theta_4
        rows = {
            "alpha": (alpha, _bounds_of(alpha, *f_scale)),
            "beta": (beta, _bounds_of(beta, *f_scale)),
            "alpha_fd": (0.0, [-abs(alpha) * f_scale[1] * f_rng, abs(alpha) * f_scale[1] * f_rng]),
            "beta_fd": (0.0, [-abs(beta) * f_scale[1] * f_rng, abs(beta) * f_scale[1] * f_rng]),
        }
        typ = {
            "alpha": _rms(A, 1.0),
            "beta": _rms(A * E, 1.0),
            "alpha_fd": 1.0 / Kt,
            "beta_fd": _rms(E, 1e-3) / Kt,
        }
        for name in _law_arc_seed.PARAMS:
            x0, (lo, hi) = rows[name]
            bounds[name] = [lo, hi]
            initial[name] = x0
            scale[name] = (hi - lo) / (typ[name] * Z_TYP)
    else:
        x_mid = 0.5 * (ref[:, 0].min() + ref[:, 0].max())
        h_op = float(static_map(v, rig, np.array([x_mid]))["h"][0])
        w = dict(BRYSON)
        w.update({k: g.pop(k) for k in list(g) if k in BRYSON})
        k_i, k_p, k_d = _lqr.design(h_op, v["K_t"], v["J"], v["R"], dt_ref, **w)
        g.update(k_i=k_i, k_p=k_p, k_d=k_d)
        design_info.update(lqr_weights=w, operating_point={"x_m": x_mid, "h_m": h_op})

    doc = {
        "schema": SCHEMA,
        "kind": kind,
        "rate_hz": float(rate_hz),
        "gains": {k: float(val) for k, val in g.items()},
        "bounds": bounds,
        "initial": initial,
        "adapt_scale": scale,
        "model": {
            "params": {
                k: float(v[k])
                for k in ("R", "L_a", "K_t", "K_b", "J", "b", "r", "k_s", "c_s", "f_c", "c_v", "p0")
                if k in v
            },
            "effects": dict(effects or {}),
            "rig": rig.to_dict(),
            "c_k": float(np.mean(along["c_k"])),
        },
        "limits": limits,
        "design": design_info,
    }
    return check_document(doc)
