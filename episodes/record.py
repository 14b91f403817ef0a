"""Episode records: what one trial did and how it scored, in a JSON-friendly form (SI units inside,
explicit pose keys), plus the arrays needed to recompute the score."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from insertkit.sim.scoring import ScoreBreakdown


@dataclass
class EpisodeRecord:
    trial: str
    seed: int
    policy: str
    plug_type: str
    target: str  # "<module>/<port>"
    task: dict[str, Any]
    board: dict[str, Any]  # the trial's scene in the engine's YAML shape
    status: str  # "ok" or "aborted"
    abort_reason: str | None = None
    insertion_event: str | None = None  # "<module>/<port>" that fired, if any
    insertion_correct: bool = False
    duration_s: float = 0.0
    d0_m: float = 0.0
    stage_times_s: dict[str, float] = field(default_factory=dict)
    wall_time_s: float = 0.0
    tip_in_port_final: dict[str, list[float]] | None = None
    world_T_tip_final: dict[str, list[float]] | None = None
    world_T_port: dict[str, list[float]] | None = None
    grasp_tcp_T_tip: dict[str, list[float]] | None = None
    offlimit_contacts: list[list[Any]] = field(default_factory=list)
    score: dict[str, Any] | None = None
    arrays: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def total(self) -> float:
        return float(self.score["total"]) if self.score else 0.0

    @property
    def full_insertion(self) -> bool:
        return bool(self.score and self.score["tier3_kind"] == "full")

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("arrays")
        return d


def score_dict(breakdown: ScoreBreakdown) -> dict[str, Any]:
    return breakdown.to_dict()
