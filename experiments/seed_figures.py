"""Seed reproduction in simulation: ARC against LQR on the seed's section-5 rig
(Jiang 2020, Figs. 18-21), then the same under +-30 % parameter error and with
concealed physics.

    python experiments/seed_figures.py [--quick] [-o DIR]

The plant is `tsa_jax.TSAPlant` with the seed's section-5 parameters (m = 0.5 kg,
4000 N/m spring, R = 9.7 ohm, L = 0.3 mH, K_t = 0.1186, K_b = 0.0611) and the
string geometry of `tsa_jax.control.scenario.SEED_GEOMETRY_NOTE`, sampled at
100 Hz by the seed rig's sensors (quantisation and noise). Controllers: the
seed-faithful ARC and the corrected ARC with the seed's gains (k1 = 10, K = 3,
K1 = 7), the corrected ARC with gains from `tsa_jax.tune` (robust tuning over
plants drawn with 15 % spread), and the LQR with force feedback. Errors are
those of the simulated (true) load position. Writes PNG plots and
`seed_figures.json` to DIR (default experiments/results). No rig is involved.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tsa_jax.control import design as D  # noqa: E402
from tsa_jax.control import from_document, simulate  # noqa: E402
from tsa_jax.control import scenario as S  # noqa: E402

RATE = 100.0
SHAPES = ("sine", "trapezoid")
LABELS = {
    "arc_seed": "ARC, seed-faithful",
    "arc": "ARC, corrected (seed gains)",
    "arc_tuned": "ARC, corrected (tuned)",
    "lqr": "LQR + force feedback",
}


def tune_arc(quick: bool) -> tuple[dict, dict]:
    """Robustly tuned gains of the corrected ARC on the seed rig (sinusoid,
    one period, plants drawn with 15 % spread around the nominal model)."""
    from tsa_jax.tune import build, tune

    sc, model, _ = S.seed_case("nominal", "sine", RATE, periods=1)
    problem = build(
        "arc",
        model,
        S.seed_rig(),
        rate_hz=RATE,
        n_plants=4 if quick else 8,
        seed=1,
        default_sigma=0.15,
        max_rev=S.SEED_MAX_REV,
        ref=sc.ref,
        ref_info={"shape": "sine", "amplitude_m": 0.03, "period_s": 12.0},
        notes="seed rig",
    )
    res = tune(problem, n_candidates=64 if quick else 512, top_k=1 if quick else 3, steps=8 if quick else 40)
    info = {
        "score": res.score,
        "default_score": res.default_score,
        "source": res.source,
        "closed_loops": res.n_closed_loops,
        "search_s": res.search_s,
        "refine_s": res.refine_s,
        "plants": problem.n_plants,
        "plant_sigma": 0.15,
    }
    return res.gains, info


def run_case(case: str, shape: str, tuned: dict, periods: int):
    sc, model, sigma = S.seed_case(case, shape, RATE, periods)
    out, traces = {}, {}
    for name, kind, gains in (
        ("arc_seed", "arc_seed", None),
        ("arc", "arc", None),
        ("arc_tuned", "arc", tuned),
        ("lqr", "lqr", None),
    ):
        doc = D.design(
            kind,
            model,
            sc.rig,
            sc.ref,
            RATE,
            gains=gains,
            theta_rest=float(sc.y0[0]),
            max_rev=S.SEED_MAX_REV,
            default_sigma=sigma,
        )
        cl, m = simulate(
            from_document(doc, jnp.float64),
            sc.plant,
            sc.params,
            sc.y0,
            sc.ref,
            sc.dt,
            sc.substeps,
            sc.quanta,
            sc.noise,
            limits=sc.limits,
        )
        y = np.asarray(cl.y)
        lo, hi = sc.limits[1], sc.limits[2]
        out[name] = {
            "max_error_mm": 1e3 * float(m.max_err),
            "rms_error_mm": 1e3 * float(m.rms_err),
            "rms_voltage_V": float(m.rms_u),
            "twist_range_rev": [float(y[:, 0].min()) / (2 * np.pi), float(y[:, 0].max()) / (2 * np.pi)],
            "twist_inside_safe_range": bool(y[:, 0].min() >= lo and y[:, 0].max() <= hi),
            "finite": bool(np.isfinite(y).all()),
        }
        traces[name] = (cl, sc)
    return out, traces, sc


def plots(traces: dict, outdir: Path):
    t = None
    for shape, fig_no in (("sine", 18), ("trapezoid", 19)):
        tr = traces[shape]
        cl, sc = tr["arc"]
        t = sc.t
        fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        ax[0].plot(t, 1e3 * sc.ref[:, 0], "k--", lw=1, label="reference")
        for name in ("arc", "arc_tuned"):
            ax[0].plot(t, 1e3 * np.asarray(traces[shape][name][0].y)[:, 3], lw=1, label=LABELS[name])
            ax[1].plot(t, 1e3 * (np.asarray(traces[shape][name][0].y)[:, 3] - sc.ref[:, 0]), lw=1, label=LABELS[name])
        ax[0].set_ylabel("load position x [mm]")
        ax[1].set_ylabel("tracking error [mm]")
        ax[1].set_xlabel("t [s]")
        ax[0].legend(fontsize=8)
        ax[0].set_title(f"ARC, {shape} (seed Fig. {fig_no}; simulation)")
        fig.tight_layout()
        fig.savefig(outdir / f"fig{fig_no}_arc_{shape}.png", dpi=110)
        plt.close(fig)
    tr = traces["sine"]
    t = tr["arc"][1].t
    ref = tr["arc"][1].ref
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name in ("arc_seed", "lqr", "arc", "arc_tuned"):
        e = 1e3 * (np.asarray(tr[name][0].y)[:, 3] - ref[:, 0])
        ax[0].plot(t, e, lw=1, label=LABELS[name])
        if name != "arc_seed":
            ax[1].plot(t, e, lw=1, label=LABELS[name])
    ax[0].set_ylabel("tracking error [mm]")
    ax[1].set_ylabel("tracking error [mm] (zoom)")
    ax[1].set_xlabel("t [s]")
    ax[0].legend(fontsize=8)
    ax[0].set_title("ARC vs LQR, sinusoid (seed Fig. 20; simulation)")
    fig.tight_layout()
    fig.savefig(outdir / "fig20_errors_sine.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    cl = tr["arc"][0]
    ax.plot(t, np.asarray(cl.y)[:, 2], lw=1, label="current i (plant)")
    ax.plot(t, np.asarray(cl.ctrl.I_d), "--", lw=1, label="desired current I_d")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("current [A]")
    ax.legend(fontsize=8)
    ax.set_title("Corrected ARC, seed gains: current and desired current (seed Fig. 21; simulation)")
    fig.tight_layout()
    fig.savefig(outdir / "fig21_current_sine.png", dpi=110)
    plt.close(fig)


def robustness_plot(cases: dict, outdir: Path):
    names = list(cases)
    kinds = ("arc_seed", "lqr", "arc", "arc_tuned")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, shape in zip(axes, SHAPES, strict=True):
        w = 0.2
        for j, k in enumerate(kinds):
            vals = [cases[c][shape][k]["max_error_mm"] for c in names]
            ax.bar(np.arange(len(names)) + (j - 1.5) * w, vals, w, label=LABELS[k])
        ax.set_yscale("log")
        ax.set_xticks(np.arange(len(names)), [c.replace("_", "\n") for c in names], fontsize=7)
        ax.set_title(f"max tracking error, {shape} (simulation)")
        ax.axhline(2.0, color="k", lw=0.5, ls="--")
        ax.axhline(0.5, color="k", lw=0.5, ls=":")
    axes[0].set_ylabel("mm")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(outdir / "robustness.png", dpi=110)
    plt.close(fig)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small tuning run and one period (same keys)")
    p.add_argument("-o", "--outdir", type=Path, default=Path(__file__).parent / "results")
    args = p.parse_args()
    args.outdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tuned, tune_info = tune_arc(args.quick)
    print(f"tuned corrected ARC in {time.perf_counter() - t0:.0f} s: {tuned}")
    periods = 1 if args.quick else 2
    cases, traces = {}, {}
    for case in S.SEED_CASES:
        cases[case] = {}
        for shape in SHAPES:
            res, tr, _ = run_case(case, shape, tuned, periods)
            cases[case][shape] = res
            if case == "nominal":
                traces[shape] = tr
            print(f"{case:18s} {shape:9s} " + "  ".join(f"{k} {v['max_error_mm']:7.3f} mm" for k, v in res.items()))
    plots(traces, args.outdir)
    robustness_plot(cases, args.outdir)

    nom = cases["nominal"]["sine"]
    hard = [c for c in cases if c != "nominal"]
    worst = {k: {s: max(cases[c][s][k]["max_error_mm"] for c in hard) for s in SHAPES} for k in LABELS}
    targets = {
        "arc_max_error_mm <= 2 (sine, seed gains)": nom["arc"]["max_error_mm"] <= 2.0,
        "arc_tuned_max_error_mm <= 0.5 (sine)": nom["arc_tuned"]["max_error_mm"] <= 0.5,
        "ARC (seed gains) <= 2 mm in every case and shape": all(
            cases[c][s]["arc"]["max_error_mm"] <= 2.0 for c in cases for s in SHAPES
        ),
        "ARC (tuned) <= 0.5 mm in every case and shape": all(
            cases[c][s]["arc_tuned"]["max_error_mm"] <= 0.5 for c in cases for s in SHAPES
        ),
        "corrected ARC beats seed-faithful ARC and LQR in every case and shape": all(
            cases[c][s]["arc"]["max_error_mm"]
            < min(cases[c][s]["arc_seed"]["max_error_mm"], cases[c][s]["lqr"]["max_error_mm"])
            for c in cases
            for s in SHAPES
        ),
        "LQR degrades under +-30 % parameter error (worst vs nominal, sine)": worst["lqr"]["sine"]
        > nom["lqr"]["max_error_mm"],
        "twist inside the safe range in every run of the corrected ARC": all(
            cases[c][s][k]["twist_inside_safe_range"] for c in cases for s in SHAPES for k in ("arc", "arc_tuned")
        ),
    }
    sc, model, _ = S.seed_case("nominal", "sine", RATE, 1)
    as_printed = S.seed_reference("sine", RATE, 1) * 2.0  # 60 mm amplitude
    result = {
        "simulated": "every figure comes from the simulator (tsa_jax.TSAPlant), not from a rig",
        "rate_hz": RATE,
        "periods": periods,
        "arc_seed_max_error_mm": nom["arc_seed"]["max_error_mm"],
        "arc_max_error_mm": nom["arc"]["max_error_mm"],
        "arc_tuned_max_error_mm": nom["arc_tuned"]["max_error_mm"],
        "lqr_max_error_mm": nom["lqr"]["max_error_mm"],
        "trapezoid": {f"{k}_max_error_mm": cases["nominal"]["trapezoid"][k]["max_error_mm"] for k in LABELS},
        "worst_over_perturbed_cases_mm": worst,
        "cases": cases,
        "case_definitions": {
            c: {"true_overrides": o, "model_factors": f, "declared_relative_sigma": s}
            for c, (o, f, s) in S.SEED_CASES.items()
        },
        "seed_gains": D.SEED_GAINS,
        "tuned_gains": tuned,
        "tuning": tune_info,
        "geometry": S.SEED_GEOMETRY_NOTE,
        "rig": sc.rig.to_dict(),
        "true_params": sc.values,
        "twist_limits_rad": [sc.limits[1], sc.limits[2]],
        "twist_limits_note": "half the 10-turn rest twist (the seed's own 5-turn pretwist, below which its "
        "force transmission is irregular) to 63 rev (seed Table 2, low hysteresis)",
        "feasibility": {
            "sine_30mm_amplitude": S.feedforward(sc.values, sc.rig, sc.ref, sc.dt),
            "trapezoid_60mm": S.feedforward(sc.values, sc.rig, S.seed_reference("trapezoid", RATE, 1), sc.dt),
            "sine_60mm_amplitude_as_printed": S.feedforward(sc.values, sc.rig, as_printed, sc.dt),
        },
        "targets_met": targets,
        "twist_outside_safe_range": [
            {"case": c, "shape": s, "controller": k, "twist_range_rev": cases[c][s][k]["twist_range_rev"]}
            for c in cases
            for s in SHAPES
            for k in LABELS
            if not cases[c][s][k]["twist_inside_safe_range"]
        ],
        "wall_s": time.perf_counter() - t0,
    }
    (args.outdir / "seed_figures.json").write_text(json.dumps(result, indent=2) + "\n")
    for k, ok in targets.items():
        print(f"  {'met ' if ok else 'MISS'} {k}")
    print(f"wrote {args.outdir / 'seed_figures.json'} and plots ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
