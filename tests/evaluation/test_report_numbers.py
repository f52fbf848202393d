"""Numbers in report.md read as what they are: counts as integers, unmeasured as n/a."""

import pytest

from qnm_hw.evaluation.report import _fmt


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (20000.0, "20000"),  # shots spent: never 2e+04
        (1_500_000.0, "1500000"),
        (0.0, "0"),
        (float("nan"), "n/a"),
        (None, "n/a"),
        (0.1234567, "0.1235"),
        (3.3e-7, "3.300e-07"),
        (123456.5, "1.235e+05"),
    ],
)
def test_report_number_format(value, text):
    assert _fmt(value) == text
