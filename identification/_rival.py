"""A named effect measured against its rival: the model with another effect in
its place, refitted alike (`findings[].rival`)."""

from __future__ import annotations

from tsa_jax._effects import effect_to_public

from ._stage import Stage, _gain
from ._thresholds import ACCEPT_REL


def named_finding(findings, effect: str, second: bool = False) -> dict:
    """The finding of `effect`, the second's where `second`."""
    return next(f for f in findings if f["effect"] == effect and f["second"] == second)


def against_rival(
    finding, named: Stage, rival: str, other: Stage, improvement: float, threshold: float = ACCEPT_REL
) -> None:
    """Record on `finding`, the named effect's, how the model `named` compares
    with `other`, the model with `rival` in its place, each refitted:
    `margin` = 1 - L_named / L_other (validation losses), and whether it
    clears `threshold`, the margin the effect had to clear to be accepted
    (ACCEPT_REL for the first, SECOND_REL for a second, over the first alone);
    under it this log cannot tell the two apart. `improvement` is the rival's
    own, over what the named effect's gain is measured against. At the
    detection limit two effects can fit a log equally well: blind run 32's
    2.9 ms delay (true model 0.91 % better than the baseline) was named a
    stiffening at +0.88 %, the delay refitted +0.84 %."""
    margin = _gain(other.val, named.val)
    finding["rival"] = {
        "effect": rival,
        "params": effect_to_public(rival, other.values),
        "val_loss": other.val["val_loss"],
        "improvement": improvement,
        "margin": margin,
        "threshold": threshold,
        "told_apart": bool(margin > threshold),
    }
