"""Figures of a fit: measured vs predicted, residuals, parameters with error bars,
and the K_tau curve. Written as PNG files (matplotlib, no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ._fit import FitResult, simulate_windows  # noqa: E402

CHANNELS = (
    ("theta", "twist [rad]", 1.0),
    ("i", "current [A]", 1.0),
    ("x", "load position [mm]", 1e3),
    ("f", "force [N]", 1.0),
)


def window_predictions(result: FitResult, log_index: int = 0):
    """(t, measured, predicted) of one log over its scored window samples."""
    problem, win = result.problem, result.windows
    out, _ = simulate_windows(problem, *result.solution)
    out = np.asarray(out)
    weight = np.asarray(problem.weight)
    data = result.logs[log_index]
    ts, ys, ps = [], [], []
    for w in np.flatnonzero(win.log == log_index):
        s = win.start[w]
        keep = weight[w, :, 0] > 0
        k = np.arange(win.length)[keep]
        ts.append(data.t[s + k])
        ys.append(np.asarray(problem.y)[w, keep])
        ps.append(out[w, keep])
    return np.concatenate(ts), np.concatenate(ys), np.concatenate(ps)


def plot_fit(result: FitResult, directory, prefix: str = "fit") -> list[Path]:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    t, y, p = window_predictions(result)
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    for c, (ax, (_, label, k)) in enumerate(zip(axes, CHANNELS, strict=True)):
        ax.plot(t, y[:, c] * k, ".", ms=1.5, color="0.5", label="measured")
        ax.plot(t, p[:, c] * k, "-", lw=0.8, color="C0", label="model (multiple shooting)")
        ax.set_ylabel(label)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"measured vs predicted, normalised loss {result.loss:.3g} (windows start from the data)")
    fig.tight_layout()
    paths.append(directory / f"{prefix}_channels.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    sigma = result.sigma[0]
    fig, axes = plt.subplots(4, 1, figsize=(11, 8), sharex=True)
    for c, (ax, (name, _, _)) in enumerate(zip(axes, CHANNELS, strict=True)):
        ax.plot(t, (y[:, c] - p[:, c]) / sigma[c], ".", ms=1.5, color="C3")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"{name} residual [sigma]")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("residuals in units of each sensor's noise")
    fig.tight_layout()
    paths.append(directory / f"{prefix}_residuals.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    unc = result.uncertainty
    if unc is not None:
        names = list(result.free) + [n for n in unc.stderr if n not in result.free]
        rel = [unc.rel_stderr.get(n, np.inf) for n in names]
        fig, ax = plt.subplots(figsize=(8, 0.45 * len(names) + 1.5))
        yk = np.arange(len(names))
        for j, n in enumerate(names):
            ok = unc.identifiable.get(n, False)
            r = min(rel[j], 1.0)
            ax.errorbar(0.0, j, xerr=2 * r * 100, fmt="o", color="C0" if ok else "C3", capsize=3)
            se = unc.stderr.get(n)
            text = (
                f"{result.values[n]:.4g} +- {se:.2g}" if se is not None else f"{result.values[n]:.4g}  not identifiable"
            )
            ax.text(105, j, text, va="center", fontsize=8)
        ax.set_yticks(yk, names)
        ax.set_xlim(-100, 100)
        ax.set_xlabel("+-2 standard errors [% of value] (red: not identifiable)")
        ax.invert_yaxis()
        fig.tight_layout()
        paths.append(directory / f"{prefix}_params.png")
        fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
        plt.close(fig)
    return paths


def plot_replay(measured, predicted, nrmse: dict, directory, name: str = "simulate_channels.png") -> Path:
    """The log's channels against an open-loop replay of its input (`simulate`),
    each with the replay's error below it."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(8, 1, figsize=(11, 12), sharex=True, gridspec_kw={"height_ratios": [3, 1] * 4})
    t = measured.t
    for c, (key, label, k) in enumerate(CHANNELS):
        top, bottom = axes[2 * c], axes[2 * c + 1]
        m, p = getattr(measured, key) * k, getattr(predicted, key) * k
        top.plot(t, m, ".", ms=1.5, color="0.5", label="measured")
        top.plot(t, p, "-", lw=0.8, color="C0", label="replay")
        top.set_ylabel(label)
        top.set_title(f"{key}: error {100 * nrmse[key]:.3g} % of the measured spread", fontsize=9, loc="left")
        bottom.plot(t, p - m, "-", lw=0.6, color="C3")
        bottom.axhline(0, color="k", lw=0.5)
        bottom.set_ylabel("replay -\nmeasured", fontsize=7)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"open-loop replay of {measured.path or 'the log'}'s input (one start, no window corrections)")
    fig.tight_layout()
    path = directory / name
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
