"""Episode records: what one trial did and how it scored, in a JSON-friendly form (SI units inside,
explicit pose keys), plus the arrays needed to recompute the score."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from insertkit.scoring import (
    ScoreBreakdown,
    Tier3Result,
    TrialTrace,
    entrance_depth_m,
    insertion_outcome,
    tier3_score,
)
from insertkit.transforms import pose_from_dict, translation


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
    # The ground truth the policy read (`episodes.privileged`: "port truth", "plug truth"); [] deployable.
    privileged: list[str] = field(default_factory=list)
    insertion_event: str | None = None  # "<module>/<port>" that fired, if any
    insertion_correct: bool = False
    success_returned: bool = False  # the policy returned True (task end); Tier 3 needs it
    policy_ok: bool = True  # the policy ran without raising (Tier 1)
    duration_s: float = 0.0
    d0_m: float = 0.0
    stage_times_s: dict[str, float] = field(default_factory=dict)
    wall_time_s: float = 0.0
    tip_in_port_final: dict[str, list[float]] | None = None
    world_T_tip_final: dict[str, list[float]] | None = None
    world_T_port: dict[str, list[float]] | None = None
    grasp_tcp_T_tip: dict[str, list[float]] | None = None
    offlimit_contacts: list[list[Any]] = field(default_factory=list)
    # Injected faults (`episodes.faults`): each with its outcome and what the tracker did.
    faults: list[dict[str, Any]] = field(default_factory=list)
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


def trace_from_record(
    rec: EpisodeRecord | dict[str, Any], arrays: Mapping[str, np.ndarray] | None = None
) -> TrialTrace | None:
    """The scorer's input rebuilt from a record (an `EpisodeRecord` or its JSON dict) and, for Tier 2, its
    arrays (`insertkit episode --arrays`: `t`, `tcp_vel`, `tcp_pos`, `t_force`, `force`); without arrays
    the trace has no motion or force samples, which is all Tier 3 needs. None for an aborted (unscored)
    record.

    The final tip is `world_T_tip_final` where the record has it (the runner's own xyz, bit for bit), else
    the tip pose in the port frame (`tip_in_port_final`) taken back to the world axes the partial-insertion
    box is in. The entrance frame is the port frame moved back along its axis by the plug's entrance
    depth, as the runner builds it. Records written before `success_returned` existed fall back to the
    stored `tier3_kind` for the task end only."""
    d = rec.to_json() if isinstance(rec, EpisodeRecord) else rec
    if d.get("status") != "ok" or d.get("tip_in_port_final") is None or d.get("world_T_port") is None:
        return None
    world_T_port = pose_from_dict(d["world_T_port"])
    if d.get("world_T_tip_final") is not None:
        world_p_tip = np.array(d["world_T_tip_final"]["xyz"], dtype=float)
    else:
        world_p_tip = (world_T_port @ pose_from_dict(d["tip_in_port_final"]))[:3, 3]
    entrance = world_T_port @ translation(0.0, 0.0, -entrance_depth_m(d["plug_type"]))
    success = d.get("success_returned")
    if success is None:
        success = bool(d.get("score")) and d["score"].get("tier3_kind") != "no_task_end"
    a = arrays if arrays is not None else {}
    empty = np.zeros((0, 3))
    return TrialTrace(
        plug_type=d["plug_type"],
        policy_ok=bool(d.get("policy_ok", True)),
        success_returned=bool(success),
        duration_s=float(d.get("duration_s", 0.0)),
        d0_m=float(d["d0_m"]),
        world_p_tip_end=world_p_tip,
        world_p_port_end=world_T_port[:3, 3],
        world_p_entrance_end=entrance[:3, 3],
        insertion=insertion_outcome(d.get("insertion_event"), d["target"]),
        t_vel=a.get("t", np.zeros(0)),
        tcp_vel=a.get("tcp_vel", empty),
        tcp_pos=a.get("tcp_pos", empty),
        t_force=a.get("t_force", np.zeros(0)),
        force=a.get("force", empty),
        off_limit_contact=bool(d.get("offlimit_contacts")),
    )


def tier3_from_record(rec: EpisodeRecord | dict[str, Any]) -> Tier3Result | None:
    """Tier 3 recomputed from a record alone with `scoring.tier3_score` (see `trace_from_record`); None for
    an aborted (unscored) record."""
    trace = trace_from_record(rec)
    return None if trace is None else tier3_score(trace)
