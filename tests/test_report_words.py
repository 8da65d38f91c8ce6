"""The summary's words for asymmetric guide friction name the larger friction
first, in whichever direction it acts."""

from identification._report import _WORDS


def test_more_friction_rising_reads_rises_against_more():
    words = _WORDS["asymmetric_friction"]({"f_up": 0.52, "f_down": 0.14})
    assert words.startswith("the load rises against 0.52 N of guide friction but falls against only 0.14 N")


def test_more_friction_falling_reads_falls_against_more():
    """On a log of open-loop voltage steps the fit gave f_up 0.21, f_down 0.40 N, said as
    'rises against 0.21 N ... but falls against only 0.40 N'."""
    words = _WORDS["asymmetric_friction"]({"f_up": 0.21, "f_down": 0.40})
    assert words.startswith("the load falls against 0.40 N of guide friction but rises against only 0.21 N")
    assert words.endswith("the guide friction is asymmetric")
