"""Figures of a diagnosis (PNG): residuals against the state variable where the
mismatch lives, before/after overlays of the affected channels, the candidates'
scores against the acceptance threshold, and the learned correction."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import _locate as L  # noqa: E402
from ._correction import ramp_curve  # noqa: E402
from ._report import untold_rival  # noqa: E402

SCALE = {"theta": (1.0, "rad"), "i": (1e3, "mA"), "x": (1e3, "mm"), "f": (1.0, "N")}
STATE_LABEL = {
    "v": ("load speed", 1e3, "mm/s"),
    "omega": ("twist rate", 1.0, "rad/s"),
    "theta": ("twist", 1.0, "rad"),
    "x": ("load position", 1e3, "mm"),
    "u": ("voltage", 1.0, "V"),
    "t": ("time", 1.0, "s"),
}


def _binned(xv, yv, bins=30):
    edges = np.quantile(xv, np.linspace(0, 1, bins + 1))
    idx = np.clip(np.searchsorted(edges, xv, side="right") - 1, 0, bins - 1)
    centres = np.array([xv[idx == b].mean() for b in range(bins) if np.any(idx == b)])
    means = np.array([yv[idx == b].mean() for b in range(bins) if np.any(idx == b)])
    return centres, means


def plot_diagnosis(directory, log, states, before, after, located, findings, threshold, report) -> list[Path]:
    """`before`, `after`: residual series (N, 4) of the baseline and the final model."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    top = located[0] if located else None
    chans = [top["channel"]] if top else ["f"]
    if top:
        for m in located[1:]:
            if m["channel"] not in chans:
                chans.append(m["channel"])
    chans = chans[:2]

    # residuals against the state variable of the strongest pattern
    var = next(iter(top["state_region"])).strip("|") if top else "v"
    label, k_s, unit_s = STATE_LABEL.get(var, (var, 1.0, ""))
    fig, axes = plt.subplots(len(chans), 1, figsize=(9, 3.6 * len(chans)), squeeze=False)
    for ax, c in zip(axes[:, 0], chans, strict=True):
        j = L.CHANNELS.index(c)
        k_c, unit_c = SCALE[c]
        train = log.t <= report["split"]["train"][1]
        for series, name, color in ((before, "baseline", "C3"), (after, "final model", "C0")):
            ok = np.isfinite(series[:, j]) & train
            xs, ys = states[var][ok] * k_s, series[ok, j] * k_c
            ax.plot(xs, ys, ".", ms=1.0, color=color, alpha=0.25)
            cx, cy = _binned(xs, ys)
            ax.plot(cx, cy, "-o", ms=3, color=color, label=f"{name} (binned mean)")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel(f"{label} [{unit_s}]")
        ax.set_ylabel(f"{L.NAMES[c]} residual [{unit_c}]")
        ax.legend(fontsize=8)
    fig.suptitle("measured - predicted (training span), against the state where the mismatch lives")
    fig.tight_layout()
    paths.append(directory / "residuals_vs_state.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    # before/after overlays over the validation span
    t = log.t
    val = t >= report["split"]["validation"][0]
    fig, axes = plt.subplots(len(chans), 1, figsize=(11, 3.2 * len(chans)), squeeze=False, sharex=True)
    meas = {"theta": log.theta, "i": log.i, "x": log.x, "f": log.f}
    for ax, c in zip(axes[:, 0], chans, strict=True):
        j = L.CHANNELS.index(c)
        k_c, unit_c = SCALE[c]
        sel = val & np.isfinite(before[:, j]) & np.isfinite(after[:, j])
        ax.plot(t[sel], meas[c][sel] * k_c, ".", ms=1.5, color="0.4", label="measured")
        ax.plot(t[sel], (meas[c][sel] - before[sel, j]) * k_c, "-", lw=0.7, color="C3", label="baseline")
        ax.plot(t[sel], (meas[c][sel] - after[sel, j]) * k_c, "-", lw=0.7, color="C0", label="final model")
        ax.set_ylabel(f"{L.NAMES[c]} [{unit_c}]")
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time [s] (validation span, predicted from the data's states)")
    fig.tight_layout()
    paths.append(directory / "overlay.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig = candidates_figure(findings, threshold)
    paths.append(directory / "candidates.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def candidates_figure(findings, threshold):
    """Bar chart of each candidate's validation-loss gain alone against the
    baseline, with the acceptance threshold; one losing more than 20 % is
    drawn at -20 % (a first named only beside the second can lose 90 %
    alone), its value written; one not refitted in full is hatched."""
    floor = -20.0
    firsts = [f for f in findings if not f.get("second")]
    second = next((f["effect"] for f in findings if f.get("second") and f["accepted"]), None)
    raw = [100 * f["improvement"] if np.isfinite(f["improvement"]) else -np.inf for f in firsts]
    gains = [max(g, floor) for g in raw]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    colors = ["C2" if f["accepted"] else "0.6" for f in firsts]
    bars = ax.barh(range(len(firsts)), gains, color=colors)
    # a screening fit's gain (window states held) understates a full refit's
    screened = [b for b, f in zip(bars, firsts, strict=True) if not f.get("refitted", True)]
    for b in screened:
        b.set_hatch("//")
        b.set_edgecolor("white")
    if screened:
        screened[0].set_label("screening fit only (window states held)")
    # a rival the log cannot tell from the one named
    close = {untold_rival(f): f["effect"] for f in firsts if untold_rival(f)}
    ax.set_yticks(range(len(firsts)), [_candidate_label(f, second, close) for f in firsts], fontsize=8)
    ax.axvline(100 * threshold, color="C3", ls="--", label=f"acceptance threshold {100 * threshold:g} %")
    # room for the text right of the longest bar, in proportion to the span
    # drawn (a fixed 8 points left a 0.9 % bar in a tenth of the axis)
    longest, lowest = max(*gains, 100 * threshold), min(0.0, *gains)
    right = longest + 0.45 * (longest - lowest)
    for y, f in enumerate(firsts):
        alone = f", alone {raw[y]:+.0f} %" if raw[y] < floor else ""
        x = max(gains[y], 0) + 0.01 * (right - lowest)
        ax.text(x, y, f"score z {f['score']:.1f}{alone}", va="center", fontsize=8)
    ax.set_xlim(right=right)
    ax.set_xlabel("validation-loss improvement [%] (green: accepted)")
    ax.invert_yaxis()
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return fig


def _candidate_label(f, second, close=None) -> str:
    """The candidate's name, and what the forward selection did with it
    (`close`: rival -> the effect named, where the log cannot tell them apart)."""
    if f["effect"] in (close or {}):
        return f"{f['effect']}\n(not told apart from {close[f['effect']]})"
    if f.get("replaced_by"):
        return f"{f['effect']}\n(replaced by {f['replaced_by']['effect']})"
    if f.get("together") and f["accepted"]:
        instead = f", in place of {f['in_place_of']}" if f.get("in_place_of") else ""
        return f"{f['effect']}\n(named beside {second}{instead})"
    return f["effect"]


_AXES = {
    "load_static": "force on the load, up",
    "load_friction": "extra friction on the load",
    "shaft_static": "torque on the shaft, twisting",
    "shaft_friction": "extra friction in the drive",
}


def _drawn_scale(group: str, unit: str) -> float:
    """The factor from a correction group's profile to the curve drawn, in N or
    mN m: a friction profile enters the balance as +b tanh(speed / eps), beside
    -f_c tanh(...), so it is drawn negated, as the friction it adds."""
    k = 1.0 if unit == "N" else 1e3
    return -k if group.endswith("friction") else k


def plot_correction(directory, correction) -> Path:
    directory = Path(directory)
    groups = correction["groups"]
    fig, axes = plt.subplots(len(groups), 1, figsize=(8, 2.8 * len(groups)), squeeze=False)
    for ax, (g, d) in zip(axes[:, 0], groups.items(), strict=True):
        k, unit = (1e3, "mm") if d["variable"] == "x" else (1.0, "rad")
        kv, uv = _drawn_scale(g, d["unit"]), "N" if d["unit"] == "N" else "mN m"
        ax.plot(d["grid"] * k, d["profile"] * kv, color="C4", label="fitted correction")
        ax.axhline(0, color="k", lw=0.5)
        if d["active_range"] is not None:
            ax.axvspan(*(np.asarray(d["active_range"]) * k), color="C4", alpha=0.12, label="where it acts")
        if "knee" in d:  # the hinge it was read by
            ax.plot(
                d["grid"] * k,
                ramp_curve(d["grid"], d) * kv,
                "k--",
                lw=1,
                label=f"ramp, knee {d['knee'] * k:.1f} {unit}",
            )
        ax.legend(loc="best", fontsize=8)
        ax.set_xlabel(f"{d['variable']} [{unit}]")
        ax.set_ylabel(f"{_AXES[g]} [{uv}]")
    fig.suptitle("learned correction inside the physics (force on the load / torque on the shaft)")
    fig.tight_layout()
    path = directory / "correction.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
