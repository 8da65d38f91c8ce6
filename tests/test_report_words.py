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
