"""The summary's words for asymmetric guide friction name the larger friction
first, in whichever direction it acts; those for a learned friction profile
say which way it acts."""

import pytest

from identification._report import _WORDS, correction_summary


def test_more_friction_rising_reads_rises_against_more():
    words = _WORDS["asymmetric_friction"]({"f_up": 0.52, "f_down": 0.14})
    assert words.startswith("the load rises against 0.52 N of guide friction but falls against only 0.14 N")


def test_more_friction_falling_reads_falls_against_more():
    """On a log of open-loop voltage steps the fit gave f_up 0.21, f_down 0.40 N, said as
    'rises against 0.21 N ... but falls against only 0.40 N'."""
    words = _WORDS["asymmetric_friction"]({"f_up": 0.21, "f_down": 0.40})
    assert words.startswith("the load falls against 0.40 N of guide friction but rises against only 0.21 N")
    assert words.endswith("the guide friction is asymmetric")


X_REGION = "x between 9.0 and 15.0 mm"
T_REGION = "twist between 0.0 and 5.0 rev"


@pytest.mark.parametrize(
    "group, unit, region, more, less",
    [
        (
            "load_friction",
            "N",
            [0.009, 0.015],
            f"extra friction on the load of up to 0.64 N for {X_REGION}, opposing the motion",
            f"less friction on the load, by up to 0.64 N, for {X_REGION} than elsewhere",
        ),
        (
            "shaft_friction",
            "N m",
            [0.0, 31.4159],
            f"extra friction torque in the drive of up to 0.64 mN m for {T_REGION}",
            f"less friction torque in the drive, by up to 0.64 mN m, for {T_REGION} than elsewhere",
        ),
    ],
)
def test_a_friction_profile_is_said_the_way_it_acts(group, unit, region, more, less):
    """The profile enters the balance as +b tanh(speed / eps): its extreme
    negative (`sign` -1) is friction added there, positive is friction less
    there than over the rest of the range (the constant part sits in f_c)."""
    peak = 0.64 if unit == "N" else 0.64e-3
    for sign, words in ((-1.0, more), (1.0, less)):
        d = {
            "active_range": region,
            "peak": peak,
            "unit": unit,
            "sign": sign,
            "variable": "x" if unit == "N" else "theta",
        }
        said, detail = correction_summary({"groups": {group: d}})
        assert said == words
        assert ("smoother" in detail["mechanism"][0] or "freer" in detail["mechanism"][0]) == (sign > 0)


NRMSE = {"theta": 0.1, "i": 0.1, "x": 0.1, "f": 0.1}


def _doc(base_loss: float, final_loss: float, final: dict, base: dict | None = None) -> dict:
    """The parts of a report `_summary` reads: baseline, final and warnings."""
    baseline = {"val_loss": base_loss, "val_nrmse": NRMSE, **({"params": base} if base is not None else {})}
    return {"baseline": baseline, "final": {"val_loss": final_loss, "params": final}, "warnings": []}


def _first(effect: str, params: dict, improvement: float, channel: str, **more) -> dict:
    """An accepted first effect's finding, its error on `channel` halved."""
    nrmse = {**NRMSE, channel: 0.05}
    found = {"effect": effect, "params": params, "val_nrmse": nrmse, "improvement": improvement}
    return {**found, "accepted": True, "second": False, **more}


def _rival(effect: str, params: dict, improvement: float, margin: float, threshold: float) -> dict:
    margins = {"margin": margin, "threshold": threshold, "told_apart": margin > threshold}
    return {"effect": effect, "params": params, "improvement": improvement, **margins}


def _summary_with(rival):
    from identification._report import _summary

    report = _doc(1.0, 0.99, {"kappa": 50.8})
    named = _first("nonlinear_stiffness", {"kappa": 50.8}, 0.0088, "x", **({"rival": rival} if rival else {}))
    delay = {**named, "effect": "sensor_delay", "params": {"d": 0.00237}, "accepted": False}
    delay.pop("rival", None)
    return _summary(report, [], ("nonlinear_stiffness",), [named, delay], None, None)


@pytest.mark.parametrize("margin, said", [(0.0004, True), (0.02, False)])
def test_a_rival_within_the_margin_is_said_and_one_beyond_it_is_not(margin, said):
    """Blind run 32's 2.9 ms delay, named a stiffening at +0.88 %, the delay
    refitted alone +0.84 %: the summary says the log cannot tell them apart;
    a rival the named effect beats by more than ACCEPT_REL is not mentioned."""
    from identification._thresholds import ACCEPT_REL

    words = _summary_with(_rival("sensor_delay", {"d": 0.00237}, 0.0084, margin, ACCEPT_REL))
    sentence = (
        "A sensor delay (d = 2.37 ms) fits the validation span almost as well (0.84 % better than the "
        "baseline, against 0.88 %): string stiffening beats it by 0.04 %, under the 0.5 % an effect must "
        "gain, so this log cannot tell the two apart."
    )
    assert (sentence in words) == said, words
    assert "cannot tell" not in _summary_with(None)


@pytest.mark.parametrize("margin, said", [(0.004, True), (0.03, False)])
def test_a_second_effect_and_its_rival_beside_the_first_are_said_against_the_second_margin(margin, said):
    """A second effect is measured against the best other pair refitted beside
    the first, on SECOND_REL, the margin a second must gain over the first
    alone (here 0.4 % is under it, though over ACCEPT_REL): the summary says
    the log cannot tell the two apart beside the first."""
    from identification._report import _summary
    from identification._thresholds import SECOND_REL

    report = _doc(1.0, 0.46, {"mu_s": 0.0616, "d": 0.0129})
    first = _first("strand_friction", {"mu_s": 0.0616}, 0.527, "f")
    rival = _rival("nonlinear_stiffness", {"kappa": 31.1}, 0.0906, margin, SECOND_REL)
    second = {**first, "effect": "sensor_delay", "params": {"d": 0.0129}, "improvement": 0.0945, "second": True}
    words = _summary(report, [], ("strand_friction", "sensor_delay"), [first, {**second, "rival": rival}], None, None)
    sentence = (
        "Beside strand friction, string stiffening (kappa = 31.1 1/m) fits the validation span almost as well "
        "(9.06 % better than strand friction alone, against 9.45 %): a sensor delay beats it by "
        f"{100 * margin:.2g} %, under the 1 % a second effect must gain, so this log cannot tell the two apart."
    )
    assert (sentence in words) == said, words
    assert "cannot tell" not in _summary(report, [], ("strand_friction", "sensor_delay"), [first, second], None, None)


@pytest.mark.parametrize("improvement, margin, said", [(0.525, 0.0042, True), (0.512, 0.0307, False)])
def test_a_first_effects_rival_where_a_second_is_named_is_said_of_the_two_alone(improvement, margin, said):
    """Where a second effect follows the first, the first keeps its rival, the
    best other refitted leader not named: both alone against the baseline, on
    ACCEPT_REL. The summary says it of the two alone."""
    from identification._report import _summary
    from identification._thresholds import ACCEPT_REL

    report = _doc(1.0, 0.46, {"mu_s": 0.0616, "d": 0.0129})
    rival = _rival("nonlinear_stiffness", {"kappa": 31.1}, improvement, margin, ACCEPT_REL)
    first = _first("strand_friction", {"mu_s": 0.0616}, 0.527, "f")
    second = {**first, "effect": "sensor_delay", "params": {"d": 0.0129}, "improvement": 0.0945, "second": True}
    words = _summary(report, [], ("strand_friction", "sensor_delay"), [{**first, "rival": rival}, second], None, None)
    sentence = (
        f"Alone, string stiffening (kappa = 31.1 1/m) fits the validation span almost as well ({100 * improvement:.3g} "
        f"% better than the baseline, against 52.7 %): strand friction beats it by {100 * margin:.2g} %, under the "
        "0.5 % an effect must gain, so this log cannot tell the two apart."
    )
    assert (sentence in words) == said, words
    assert "cannot tell" not in _summary(report, [], ("strand_friction", "sensor_delay"), [first, second], None, None)


@pytest.mark.parametrize("source", ["correction fit, weights zeroed", "catalogue refit"])
def test_a_correction_over_a_refitted_model_says_both_gains(source):
    """Blind run 32's sticky stretch: the loss fell 39 % from the baseline, of
    which the correction was credited 19 %, over the model at the parameters
    fitted beside it (weights zeroed), 25 % better than the baseline. The
    summary says both shares, and which parameters moved."""
    from identification._report import _summary

    before = {"R": 9.7, "k_s": 4.0e4, "f_c": 0.30, "c_v": 2.3, "p0": 0.5}
    after = {"R": 9.71, "k_s": 4.1e4, "f_c": 0.455, "c_v": 4.4e-108, "p0": 0.9}
    report = _doc(1.18e-3, 7.15e-4, after, before)
    correction = {
        "gain": 0.194,
        "reference": {"adopted": True, "improvement": 0.248, "source": source},
        "groups": {
            "load_friction": {
                "active_range": [0.0091, 0.0154],
                "peak": 0.64,
                "unit": "N",
                "sign": -1.0,
                "variable": "x",
            }
        },
    }
    words = _summary(report, [], (), [], correction, correction)
    assert "It cuts the validation loss by 19 %." in words
    if source == "catalogue refit":
        assert (
            "finds a better optimum, 25 % lower in validation loss; the correction cuts what is left by 19 %" in words
        )
    else:
        assert (
            "Fitted beside the correction, the model's own parameters moved (c_v 2.3 -> 0 N s/m, "
            "f_c 0.3 -> 0.455 N): at those values, its weights zeroed, the model predicts 25 % better than "
            "fitted without it, and the correction cuts what is left by 19 %."
        ) in words


@pytest.mark.parametrize(
    "name, value, shown",
    [("d", 0.00237, "2.37 ms"), ("tau_c", 0.00765, "7.65 mN m"), ("i_off", -0.0306, "-30.6 mA"), ("mu_s", 0.3, "0.3")],
)
def test_effect_parameters_are_shown_in_the_units_the_sentences_use(name, value, shown):
    from identification._report import _fmt

    assert _fmt(name, value) == shown


@pytest.mark.parametrize("gain, said", [(0.044, True), (0.003, False), (0.08, False)])
def test_a_correction_under_its_margin_is_said_as_a_hint(gain, said):
    """Blind run 34's sticky stretch (0.35 N at 5.3-12.0 mm; true model
    4.4 % better than the baseline): the learned correction found extra
    friction at 5.4-11.9 mm for +4.4 %, under its 5 % margin. The summary
    says where it acts, as a hint; a gain under ACCEPT_REL is not worth a
    sentence, and one over the margin is accepted and said otherwise."""
    from identification._report import _summary

    report = _doc(8.87e-4, 8.87e-4, {}, {})
    group = {"active_range": [0.0054, 0.0119], "peak": 0.35, "unit": "N", "sign": -1.0, "variable": "x"}
    correction = {"gain": gain, "groups": {"load_friction": group}}
    words = _summary(report, [], (), [], correction, None)
    sentence = (
        "A learned correction fitted to the structure left finds extra friction on the load of up to 0.35 N for "
        "x between 5.4 and 11.9 mm, opposing the motion (suggests: a rough or sticky stretch of the guide "
        f"(x between 5.4 and 11.9 mm)), but cuts the validation loss by only {100 * gain:.1f} %, under the 5 % "
        "a learned correction must gain: a hint, not accepted."
    )
    assert (sentence in words) == said, words
    # one that cleared its margin and was dropped later is said by _unconfirmed instead
    assert "a hint" not in _summary(report, [], (), [], {**correction, "dropped": True}, None)


def test_parameters_the_log_does_not_pin_down_are_said_with_their_values():
    """The final model's parameters without a standard error (not identifiable)
    are named in the summary, with what they are and the value the report
    holds; none where every one is identifiable."""
    from identification._report import _summary

    report = _doc(1.0, 0.5, {"c_s": 10.75, "c_v": 0.0319, "R": 9.7})
    report["final"]["not_identifiable"] = {"c_s": "relative standard error 1.31 > 0.5", "c_v": "in a near-null"}
    words = _summary(report, [], (), [], None, None)
    assert words.endswith(
        "Not identifiable from this log, so not to be relied on: strand internal damping c_s (10.8 N s/m), "
        "guide viscous friction c_v (0.0319 N s/m)."
    ), words
    report["final"]["not_identifiable"] = {}
    assert "Not identifiable" not in _summary(report, [], (), [], None, None)
