"""The Recovery Buffer's episode-end gate (HIL-SERL's third buffer): an episode in which an error state
occurred and was left is a recovery, and its transitions from just before the first error state on are
copied to the recovery buffer, which the sampler draws from in a fixed share (`SamplerConfig.
recovery_fraction`; Demo : RL : Recovery = 4 : 4 : 2 is 0.4 / 0.2).

Error states, per step, from the privileged step state the rollout records (`rollout.StepState`; training
only): hard contact beside the mouth (force above `hard_force_n` with the tip at the face and off the
axis by more than the capture radius), a lateral offset beyond the capture range at the mouth, and a jam
(inside the port, pushing, no depth progress over `jam_steps`). "Left": a later step is free of them,
and by default the episode seated. An operator's y/n (`ask`) replaces the automatic verdict.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from insertkit.lastmile.rl.replay import ReplayBuffer
from insertkit.lastmile.training.prior import add_transitions
from insertkit.lastmile.training.rollout import EpisodeResult, StepState


@dataclass(frozen=True)
class RecoveryGate:
    capture_radius: float = 0.0005  # m off the true axis past which the tip does not fall in
    face_band: float = 0.001  # m: tip depth within this of the mouth plane counts as at the face
    hard_force_n: float = 3.0  # N: pressed hard (S1 starts at about 4 N)
    jam_force_n: float = 4.0  # N: pushing while inside
    jam_steps: int = 10  # steps of no progress that make a jam
    jam_progress: float = 0.0002  # m of depth over `jam_steps` below which it is no progress
    margin: int = 5  # steps before the first error state copied with it (how it got there)
    require_success: bool = True  # a recovery ends seated; False: leaving the error state is enough

    def __post_init__(self) -> None:
        for name in ("capture_radius", "face_band", "hard_force_n", "jam_force_n", "jam_progress"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"RecoveryGate.{name} must be finite and > 0, got {v!r}")
        if self.jam_steps < 1 or self.margin < 0:
            raise ValueError("RecoveryGate.jam_steps must be >= 1 and margin >= 0")


def error_states(trace: Sequence[StepState], gate: RecoveryGate = RecoveryGate()) -> NDArray[np.bool_]:
    """Per step: whether the state after it is an error state (module docstring)."""
    if not trace:
        return np.zeros(0, bool)
    lat = np.array([s.lateral_m for s in trace])
    depth = np.array([s.depth_m for s in trace])
    force = np.array([s.force_n for s in trace])
    at_face = np.abs(depth) <= gate.face_band
    off_axis = lat > gate.capture_radius
    hard_beside = at_face & off_axis & (force > gate.hard_force_n)
    beyond_capture = off_axis & (depth > -gate.face_band)  # at or past the mouth plane, off the axis
    inside = depth > gate.face_band
    progress = np.full(len(trace), np.inf)
    k = gate.jam_steps
    if len(trace) > k:
        progress[k:] = depth[k:] - depth[:-k]
    jam = inside & (force > gate.jam_force_n) & (progress < gate.jam_progress)
    return hard_beside | beyond_capture | jam


def recovery_start(
    result: EpisodeResult,
    gate: RecoveryGate = RecoveryGate(),
    ask: Callable[[EpisodeResult], bool] | None = None,
) -> int | None:
    """The first step to copy (`margin` before the first error state) if `result` is a recovery, else
    None. With `ask` (the operator's y/n), its answer decides whether an episode with an error state is one."""
    err = error_states(result.trace, gate)
    if not err.any():
        return None
    first = int(np.argmax(err))
    if ask is not None:
        keep = bool(ask(result))
    else:
        left = not err[-1] and bool((~err[first:]).any())
        keep = left and (result.insertion == "correct" or not gate.require_success)
    return max(0, first - gate.margin) if keep else None


def copy_recovery(
    result: EpisodeResult,
    buffer: ReplayBuffer,
    gate: RecoveryGate = RecoveryGate(),
    ask: Callable[[EpisodeResult], bool] | None = None,
) -> int:
    """Copy a recovery's transitions (from `recovery_start` to the end) to `buffer`; the rows copied."""
    start = recovery_start(result, gate, ask)
    if start is None:
        return 0
    rows = result.transitions[start:]
    add_transitions(buffer, rows)
    return len(rows)


def ask_operator(read: Callable[[str], str] = input) -> Callable[[EpisodeResult], bool]:
    """The operator's y/n at the episode's end (`read`: the console's `input` on a cell)."""

    def ask(result: EpisodeResult) -> bool:
        while True:
            answer = read(f"episode {result.index} ({result.insertion}): a recovery? [y/n] ").strip().lower()
            if answer in ("y", "yes", "n", "no"):
                return answer.startswith("y")

    return ask


__all__ = [
    "RecoveryGate",
    "ask_operator",
    "copy_recovery",
    "error_states",
    "recovery_start",
]
