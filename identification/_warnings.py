"""The diagnosis's warnings about the log and the baseline: a validation span
where the load hardly moves, a baseline that predicts a channel poorly, a
validation span beyond the training span's range. NumPy only.
"""

from __future__ import annotations

import numpy as np

from . import _locate as L
from ._thresholds import POOR_NRMSE, STILL_RATIO

# the load's channels: the twist and current move with any excitation
STILL_CHANNELS = ("x", "f")


def still_channels(validation: dict, noise: dict) -> dict:
    """The channels of `validation` (name -> its measured series over the
    validation span) whose standard deviation there is under STILL_RATIO times
    the channel's noise level `noise[name]` (same unit): name -> (std, noise)."""
    out = {}
    for c, a in validation.items():
        spread = float(np.std(np.asarray(a, float)))
        if spread < STILL_RATIO * noise[c]:
            out[c] = (spread, float(noise[c]))
    return out


def still_warnings(still: dict) -> list[str]:
    """One warning if the load hardly moves over the validation span (`still`,
    from `still_channels`): a perfect model's nrmse there is noise / spread, so
    the validation loss weighs that channel's noise."""
    if not still:
        return []
    parts = []
    for c, (spread, s) in still.items():
        k, unit = L.shown_in(c)
        parts.append(
            f"the {L.NAMES[c]}'s standard deviation there is {k * spread:.2g} {unit}, {spread / s:.1f} times its "
            f"noise ({k * s:.2g} {unit}), so noise alone makes its error {100 * s / spread:.0f} % of its spread"
        )
    return [
        "over the validation span the load hardly moves: "
        + "; ".join(parts)
        + ". The validation loss, the mean of the four channels' squared relative errors, is then mostly that "
        "noise and cannot tell models of the load apart (a wrong effect can win on it, a real one lose), and "
        "the string's and load's parameters may be poorly determined; record a log whose excitation moves the load "
        "throughout before trusting the diagnosis (on the rig, a tracked trajectory: `python -m tsa_jax.hil run "
        "--trajectory sine:...`; in simulation, the closed-loop twist multisine of `python -m tsa_jax.synth`)"
    ]


def poor_fit_warnings(val_nrmse: dict, still: dict) -> list[str]:
    """A warning per channel the baseline predicts with an nrmse above
    POOR_NRMSE, but for the channels `still` (there noise explains it)."""
    return [
        f"the baseline predicts the validation {L.NAMES[c]} poorly (RMS error {100 * v:.0f} % of its spread): "
        "its parameters may sit in a wrong optimum that the training windows' state corrections hide; "
        "compare them with what the rig should have before trusting the diagnosis"
        for c, v in val_nrmse.items()
        if v > POOR_NRMSE and c not in still
    ]


# Where the validation span goes beyond the training span's range for more than
# this share of its samples (by more than COVERAGE_MARGIN of the range), its
# prediction there is an extrapolation: a mismatch that lives there cannot be
# fitted, and its validation loss says more about the range than the model.
COVERAGE_SHARE = 0.05
COVERAGE_MARGIN = 0.02


def coverage_warnings(channels: dict, n_train: int) -> list[str]:
    """A warning per channel of `channels` (name -> measured series; x and theta)
    whose validation samples (from `n_train` on) lie beyond the training span's
    range [min, max], widened by COVERAGE_MARGIN of its width, for more than
    COVERAGE_SHARE of them."""
    out = []
    for c, a in channels.items():
        words, (k, unit) = L.NAMES[c], L.shown_in(c)
        a = np.asarray(a, float)
        tr, va = a[:n_train], a[n_train:]
        lo, hi = float(tr.min()), float(tr.max())
        pad = COVERAGE_MARGIN * max(hi - lo, 1e-300)
        above, below = float(np.mean(va > hi + pad)), float(np.mean(va < lo - pad))
        for share, side, edge, far in ((above, "above", hi, va.max()), (below, "below", lo, va.min())):
            if share > COVERAGE_SHARE:
                out.append(
                    f"for {100 * share:.0f} % of the validation span the {words} is {side} anywhere the training "
                    f"span took it (to {k * far:.3g} {unit}, against {k * edge:.3g} {unit}): there the prediction "
                    "is an extrapolation, and a mismatch found only there cannot be fitted from the training "
                    f"span; to fit one there, record a log whose first {100 * n_train / a.size:.0f} % covers "
                    "that range"
                )
    return out
