"""The issue's figures on a slice of the 2 cm standoff set (slow: `python -m pytest -m slow`).

Thresholds are the issue's, not tuned to the measurements: position median <= 0.05 mm and p90 <= 0.25 mm,
yaw median <= 0.05 deg and p90 <= 0.25 deg, no wrong-port pick. The learned detector's median yaw meets its
figure on the full set only just (0.049 deg on 100 configurations, docs/track.md) and not on this slice
(0.0525 deg on the first 30): that check is a strict xfail, so it fails the day it starts passing here and
the docs need updating.
"""

import pytest

from insertkit.calib.camera import nominal_rig
from insertkit.tracker.diagnose import summarize
from insertkit.tracker.synth.diagnose import run_set
from insertkit.tracker.validation import load_set
from tests.conftest import REPO

pytestmark = pytest.mark.slow
SET = REPO / "datasets" / "validation" / "standoff_2cm"


@pytest.fixture(scope="module")
def oracle_summary():
    records, _ = run_set(load_set(SET).with_(n=30), nominal_rig(1.0), "oracle")
    return summarize(records)


@pytest.fixture(scope="module")
def learned_summary():
    from insertkit.tracker.learned import LearnedDetector

    cams = nominal_rig(1.0)
    records, _ = run_set(load_set(SET).with_(n=30), cams, "learned", learned=LearnedDetector(cams))
    return summarize(records)


def _check(s):
    assert s["wrong_port"] == 0 and s["missing"] == 0
    assert s["pos_err_mm"]["median"] <= 0.05 and s["pos_err_mm"]["p90"] <= 0.25
    assert s["yaw_err_deg"]["p90"] <= 0.25


def test_oracle_meets_the_figures(oracle_summary):
    _check(oracle_summary)
    assert oracle_summary["yaw_err_deg"]["median"] <= 0.05


def test_learned_meets_position_p90_yaw_and_wrong_port_figures(learned_summary):
    _check(learned_summary)


@pytest.mark.xfail(strict=True, reason="learned median yaw 0.0525 deg on this 30-config slice (0.049 on 100)")
def test_learned_median_yaw(learned_summary):
    assert learned_summary["yaw_err_deg"]["median"] <= 0.05
