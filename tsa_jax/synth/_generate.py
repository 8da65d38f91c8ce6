"""Synthetic rig: logs from the plant under a data-collection controller.

The rig starts at rest at a pretwist, held by the controller; after a rest span
a PID loop at the log rate tracks a random multisine in twist inside the safe
range (plus a small voltage dither). The plant is simulated in float64 with the
chosen catalogue effects, observed through the sensor model, and written as a
`tsa-log/1` log; the truth goes to a separate file.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._effects import EFFECTS
from .._integrate import advance
from .._kinematics import twist_limit
from .._params import Params
from .._plant import TSAPlant
from .._rigconfig import RigConfig
from ..logs import Log, LogMeta
from ..sensors import SensorModel

TWO_PI = 2.0 * math.pi
NOMINAL = {"R": 9.7, "L_a": 3e-4, "K_t": 0.1186, "K_b": 0.0611}  # datasheet (seed)


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """What to generate. `values` are the true `Params` (flat dict of internal
    names; `p0` is derived from the initial equilibrium unless given)."""

    rig: RigConfig = dataclasses.field(default_factory=lambda: RigConfig(spring_k_n_per_m=300.0, spring_free_x_m=-0.03))
    values: dict = dataclasses.field(default_factory=dict)
    duration_s: float = 60.0
    rate_hz: float = 100.0
    substeps: int = 20
    seed: int = 0
    noise_seed: int | None = None  # sensor noise alone; default: from `seed`
    excitation: str = "multisine"  # or "steps": open-loop voltage steps
    pretwist_rev: float = 5.0
    max_rev: float = 35.0
    rest_s: float = 1.0
    kp: float = 2.0  # V/rad
    ki: float = 2.0  # V/(rad s)
    kd: float = 0.15  # V s/rad
    dither_v: float = 0.2
    step_v: float = 3.0
    step_s: float = 0.05
    noise_scale: float = 1.0
    # the linear encoder's grid against the true rest position, in quanta
    # (a real rig's rest reading is off by up to half a quantum; 0: none)
    x_phase: float = 0.0
    notes: str = ""
    hidden: object = None  # an off-catalogue mechanism (tsa_jax.synth._hidden), TSAPlant(extra=...)
    hidden_weights: tuple = ()
    hidden_info: dict | None = None


def safe_twist_range(cfg: SynthConfig, r: float) -> tuple[float, float]:
    """[pretwist, min(max_rev, 80 % of the packing limit of eqs. 8-9)] in rad."""
    theta_max, _ = twist_limit(cfg.rig.string_length_m, r, cfg.rig.strand_radius_m, cfg.rig.n_strands)
    hi = min(cfg.max_rev * TWO_PI, 0.8 * float(theta_max))
    lo = cfg.pretwist_rev * TWO_PI
    if hi <= lo:
        raise ValueError(f"no safe twist range: pretwist {lo:.1f} rad >= limit {hi:.1f} rad")
    return lo, hi


def multisine(rng: np.random.Generator, t: np.ndarray, lo: float, hi: float, rest_s: float, w_max: float):
    """Twist reference and its rate: a random-phase multisine (0.03-1.2 Hz,
    amplitudes falling as 1/f) faded in after `rest_s`, spanning [lo, hi] with
    speed below `w_max` [rad/s]."""
    freqs = np.geomspace(0.03, 1.2, 9) * rng.uniform(0.85, 1.15, 9)
    amps = (1.0 / freqs) * rng.uniform(0.5, 1.0, 9)
    phases = rng.uniform(0, TWO_PI, 9)
    s = (amps[:, None] * np.sin(TWO_PI * freqs[:, None] * t[None] + phases[:, None])).sum(0)
    ds = (amps[:, None] * TWO_PI * freqs[:, None] * np.cos(TWO_PI * freqs[:, None] * t[None] + phases[:, None])).sum(0)
    # Fade in from the rest twist (lo) with a smooth ramp over 3 s.
    tau = np.clip((t - rest_s) / 3.0, 0.0, 1.0)
    env = tau * tau * (3 - 2 * tau)
    denv = np.where((tau > 0) & (tau < 1), 6 * tau * (1 - tau) / 3.0, 0.0)
    span = hi - lo
    s_min, s_max = s.min(), s.max()
    shape = (s - s_min) / (s_max - s_min)  # in [0, 1]
    dshape = ds / (s_max - s_min)
    k = min(0.9 * span, 0.9 * w_max / max(np.abs(dshape).max(), 1e-9))
    base = 0.05 * span + k * shape
    ref = lo + env * base
    dref = denv * base + env * k * dshape
    return ref, dref


def _truth_params(cfg: SynthConfig, dtype) -> tuple[TSAPlant, Params, np.ndarray, float]:
    rig = cfg.rig.rig(dtype)
    plant = TSAPlant(rig, extra=cfg.hidden)
    vals = dict(cfg.values)
    params = Params.nominal(dtype, **{k: v for k, v in vals.items() if k != "p0"})
    params = params.replace(extra=jnp.asarray(cfg.hidden_weights, dtype))
    theta0 = cfg.pretwist_rev * TWO_PI
    theta0 = round(theta0 / cfg.rig.encoder_rad_per_count) * cfg.rig.encoder_rad_per_count
    F0 = float(rig.m * rig.g + rig.k_ext * (0.0 - rig.x_ext))
    p0 = vals.get("p0")
    if p0 is None:
        p0 = float(plant.equilibrium_length(jnp.asarray(theta0, dtype), F0, params))
    params = params.replace(p0=p0)
    s = plant.string(theta0, 0.0, 0.0, 0.0, params)
    i0 = float(s.tau_s / params.K_t)
    y0 = np.array([theta0, 0.0, i0, 0.0, 0.0])
    return plant, params, y0, theta0


@eqx.filter_jit
def _closed_loop(plant, params, y0, ref, dref, dither, gains, q_theta, supply, dt, u_open, closed, substeps):
    """PID on twist at the log rate (closed = 1) or the open-loop input `u_open`."""
    kp, ki, kd, kb_ff, u_bias = gains

    def step(carry, xs):
        y, th_prev, w_f, integ = carry
        r, dr, dz, uo = xs
        th_m = jnp.round(y[0] / q_theta) * q_theta
        w_f = 0.7 * w_f + 0.3 * (th_m - th_prev) / dt
        e = r - th_m
        u_pid = u_bias + kp * e + ki * integ + kd * (dr - w_f) + kb_ff * dr + dz
        u = jnp.clip(closed * u_pid + (1 - closed) * uo, -supply, supply)
        # anti-windup: integrate only while unsaturated
        integ = integ + jnp.where(jnp.abs(u_pid) < supply, e * dt, 0.0)
        samp = plant.sample(y, u, params)
        y_next = jnp.stack(advance(plant, y, u, params, dt, substeps))
        return (y_next, th_m, w_f, integ), (y, samp, u)

    carry0 = (y0, jnp.round(y0[0] / q_theta) * q_theta, jnp.zeros(()), jnp.zeros(()))
    _, (ys, samples, us) = jax.lax.scan(step, carry0, (ref, dref, dither, u_open))
    return ys, plant.observe(samples, params, dt), us


def generate(cfg: SynthConfig) -> tuple[Log, dict]:
    """A synthetic log and its truth (a `tsa-params/1` document with extras)."""
    rng = np.random.default_rng(cfg.seed)
    n = int(round(cfg.duration_s * cfg.rate_hz))
    dt = 1.0 / cfg.rate_hz
    t = np.arange(n) * dt
    with jax.enable_x64(True):
        dtype = jnp.float64
        plant, params, y0, theta0 = _truth_params(cfg, dtype)
        lo, hi = safe_twist_range(cfg, float(params.r))
        w_max = 0.35 * cfg.rig.supply_v / float(params.K_b)
        zeros = np.zeros(n)
        if cfg.excitation == "multisine":
            ref, dref = multisine(rng, t, theta0, hi, cfg.rest_s, w_max)
            dither = np.where(t > cfg.rest_s, cfg.dither_v * rng.standard_normal(n), 0.0)
            u_open, closed = zeros, 1.0
        elif cfg.excitation == "steps":
            ref, dref, dither = zeros + theta0, zeros, zeros
            hold = max(1, int(round(cfg.step_s * cfg.rate_hz)))
            levels = cfg.step_v * rng.uniform(-1, 1, n // hold + 1)
            u_open = np.repeat(levels, hold)[:n]
            u_open[t < cfg.rest_s] = 0.0
            closed = 0.0
        else:
            raise ValueError(f"unknown excitation {cfg.excitation!r} (multisine, steps)")
        u_bias = float(params.R) * y0[2]
        # The controller knows the datasheet K_b only (back-EMF feedforward).
        gains = jnp.array([cfg.kp, cfg.ki, cfg.kd, NOMINAL["K_b"], u_bias])
        ys, outputs, us = _closed_loop(
            plant,
            params,
            jnp.asarray(y0),
            jnp.asarray(ref),
            jnp.asarray(dref),
            jnp.asarray(dither),
            gains,
            cfg.rig.encoder_rad_per_count,
            cfg.rig.supply_v,
            dt,
            jnp.asarray(u_open),
            closed,
            cfg.substeps,
        )
        ys, outputs, us = np.asarray(ys), np.asarray(outputs), np.asarray(us)
        truth_values = params.to_dict()
    if not np.all(np.isfinite(ys)):
        raise FloatingPointError("the synthetic rig diverged; check the parameters")
    theta_true = ys[:, 0]
    if closed and (theta_true.max() > hi * 1.05 or theta_true.min() < 0):
        raise RuntimeError(f"twist left the safe range: [{theta_true.min():.1f}, {theta_true.max():.1f}] rad")
    sensors = SensorModel.seed_rig(cfg.rig, cfg.noise_scale, cfg.x_phase)
    meas = sensors.measure(outputs, rng if cfg.noise_seed is None else np.random.default_rng([cfg.noise_seed, 1]))
    effects = [e for e, spec in EFFECTS.items() if any(truth_values[k] != 0.0 for k in spec.internal)]
    meta = LogMeta(
        sample_rate_hz=cfg.rate_hz,
        rig=cfg.rig,
        nominal=dict(NOMINAL),
        notes=cfg.notes or f"synthetic rig (tsa_jax.synth, seed {cfg.seed}, {cfg.excitation})",
        sensors=sensors.sidecar(),
    )
    log = Log(t=t, u=us, i=meas[:, 1], theta=meas[:, 0], x=meas[:, 2], f=meas[:, 3], meta=meta, x_ref=None)
    from ..paramsfile import to_document

    truth = to_document(
        truth_values,
        effects,
        rig=cfg.rig.to_dict(),
        truth={
            "seed": cfg.seed,
            "noise_seed": cfg.noise_seed,
            "excitation": cfg.excitation,
            "sensors": sensors.truth(),
            "duration_s": cfg.duration_s,
            "rate_hz": cfg.rate_hz,
            "substeps": cfg.substeps,
            "twist_range_rad": [lo, hi],
            "hidden": cfg.hidden_info,
            "values": truth_values,
        },
    )
    return log, truth
