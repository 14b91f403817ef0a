"""`scoring.yaml` in the challenge engine's layout, from insertkit's episode records.

    total: <sum over trials>
    trial_1:
      tier_1: {score, message}
      tier_2:
        score: ...
        message: ...
        categories:
          insertion force: {score, message}
          contacts: {score, message}
          duration: {score, message}
          trajectory smoothness: {score, message}
          trajectory efficiency: {score, message}
      tier_3: {score, message}

The numbers are `insertkit.scoring`'s (the record's score); only the layout and the words are here. An
aborted (unscored) trial scores 0 everywhere, with the reason as its messages.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import yaml

from insertkit.scoring import FORCE_MAX_TIME_S, FORCE_THRESHOLD_N

CATEGORIES = ("insertion force", "contacts", "duration", "trajectory smoothness", "trajectory efficiency")

_TIER3_MESSAGES = {
    "full": "Cable insertion successful.",
    "wrong_port": "Cable inserted into the wrong port.",
    "partial": "Partial insertion.",
    "proximity": "No insertion; scored by the plug's distance to the port.",
    "no_task_end": "The task did not end with success: no Tier 3 score.",
}


def _entry(score: float, message: str) -> dict[str, Any]:
    return {"score": round(float(score), 6), "message": message}


def trial_scores(rec: Any) -> dict[str, Any]:
    """One trial's block (`rec` an `EpisodeRecord`)."""
    s = rec.score
    if not s:
        why = f"Trial not scored: {rec.abort_reason or rec.status}"
        zero = _entry(0.0, why)
        return {
            "tier_1": zero,
            "tier_2": {**zero, "categories": {c: zero for c in CATEGORIES}},
            "tier_3": zero,
        }
    bonus = "" if s["bonuses_awarded"] else " (bonuses need a task end with success and Tier 3 > 0)"
    categories = {
        "insertion force": _entry(
            s["force_penalty"],
            f"{s['force_time_above_s']:.3f} s above {FORCE_THRESHOLD_N:g} N "
            f"(penalty beyond {FORCE_MAX_TIME_S:g} s).",
        ),
        "contacts": _entry(
            s["contact_penalty"],
            "Off-limit contact." if s["contact_penalty"] < 0 else "No off-limit contacts.",
        ),
        "duration": _entry(s["duration"], f"Task duration {rec.duration_s:.2f} s.{bonus}"),
        "trajectory smoothness": _entry(
            s["smoothness"],
            f"Mean jerk {s['jerk_m_s3']:.3f} m/s^3 over {s['jerk_windows_counted']} windows.{bonus}",
        ),
        "trajectory efficiency": _entry(
            s["efficiency"], f"Path length {s['path_length_m']:.3f} m, d0 {rec.d0_m:.3f} m.{bonus}"
        ),
    }
    tier1_msg = "Model validation succeeded." if s["tier1"] > 0 else f"Policy failed: {rec.abort_reason}"
    return {
        "tier_1": _entry(s["tier1"], tier1_msg),
        "tier_2": {**_entry(s["tier2"], "Sum of the categories."), "categories": categories},
        "tier_3": _entry(s["tier3"], _TIER3_MESSAGES.get(s["tier3_kind"], s["tier3_kind"])),
    }


def scoring_document(records: Sequence[Any]) -> dict[str, Any]:
    doc: dict[str, Any] = {"total": round(sum(float(r.total) for r in records), 6)}
    for rec in records:
        doc[rec.trial] = trial_scores(rec)
    return doc


def scoring_yaml(records: Sequence[Any]) -> str:
    return yaml.safe_dump(scoring_document(records), sort_keys=False, default_flow_style=False)
