"""Human interventions: teleoperation sources mapped to the bounded TCP-frame delta actions the automatic
takeover executes, with a deadman, and the intervention curriculum.

A source (`KeyboardSource`, `SpaceMouseSource` in `spacemouse.py`) is polled once per env step and
returns a `TeleopCommand`: a 6-D twist in [-1, 1] in the TCP frame (x y z, rx ry rz) and whether the
deadman is held. `teleop_action` turns it into the env action (a TCP-frame delta of the commanded
target, `DEFAULT_ACTION_SCALE` per unit, clipped to `TeleopConfig.max_action`), or None when the deadman
is released: then the learner's actor acts. `TeleopTakeover` plugs a source into the rollout as a
`Takeover` whose `act` may decline a step, so human and automatic interventions share one code path;
what the operator executed is what is stored (HIL-SERL's rule: every transition to the online buffer,
the intervened ones also to the prior; `Trainer`).

The curriculum (`InterventionCurriculum`): the operator may finish whole insertions, then only the
approach (while the estimated tip is still `approach_gate` before the mouth, from the handoff's port and
in-hand estimates and the commanded pose: deploy inputs), then nothing. Intervention steps are counted
per episode (`EpisodeResult.intervention_steps`, a column of episodes.csv).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from insertkit.api import Handoff
from insertkit.errors import InsertkitError
from insertkit.transforms import Mat4, inv

PHASES = ("whole", "approach", "none")


class TeleopError(InsertkitError, ValueError):
    """A teleoperation source or curriculum is misconfigured (names the field and the fix)."""


@dataclass(frozen=True)
class TeleopCommand:
    twist: NDArray[np.float64]  # (6,) in [-1, 1], TCP frame: x y z translation, rx ry rz rotation
    deadman: bool


class TeleopSource(Protocol):
    def poll(self) -> TeleopCommand:
        """The operator's command now (drains whatever the device sent since the last poll)."""


@dataclass(frozen=True)
class TeleopConfig:
    deadzone: float = 0.05  # |twist| below this is zero (a resting 3D mouse drifts a few counts)
    gain: float = 1.0  # action units per unit of twist
    # Never more than half the automatic takeover's reach per step (1 mm, 0.01 rad): an operator's
    # full deflection is a fast but bounded motion.
    max_action: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.deadzone < 1.0:
            raise TeleopError(f"TeleopConfig.deadzone must be in [0, 1), got {self.deadzone}")
        if not (np.isfinite(self.gain) and self.gain > 0):
            raise TeleopError(f"TeleopConfig.gain must be finite and > 0, got {self.gain}")
        if not 0.0 < self.max_action <= 1.0:
            raise TeleopError(f"TeleopConfig.max_action must be in (0, 1], got {self.max_action}")


def teleop_action(
    command: TeleopCommand, config: TeleopConfig = TeleopConfig()
) -> NDArray[np.float64] | None:
    """The env action of `command` (a TCP-frame delta, clipped to the config's bound), or None without
    the deadman (the operator is not intervening)."""
    if not command.deadman:
        return None
    t = np.asarray(command.twist, float).reshape(6)
    if not np.all(np.isfinite(t)):
        return np.zeros(6)  # a garbled report holds still rather than jump
    t = np.where(np.abs(t) < config.deadzone, 0.0, t)
    return np.clip(config.gain * t, -config.max_action, config.max_action)


# --- keyboard ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KeyEvent:
    key: str
    pressed: bool  # False: released


# key -> (twist axis, sign); TCP frame, +z is the insertion direction (the plug's axis)
DEFAULT_KEYMAP: Mapping[str, tuple[int, float]] = {
    "d": (0, 1.0),
    "a": (0, -1.0),
    "w": (1, 1.0),
    "s": (1, -1.0),
    "e": (2, 1.0),
    "q": (2, -1.0),
    "l": (3, 1.0),
    "j": (3, -1.0),
    "i": (4, 1.0),
    "k": (4, -1.0),
    "o": (5, 1.0),
    "u": (5, -1.0),
}


class KeyboardSource:
    """Held keys as a twist: each held key adds `speed` on its axis (`keymap`); the deadman is a held
    `deadman_key`. `events()` returns the key events since the last call (a terminal or GUI hook on a
    real cell; `ScriptedEvents` in tests)."""

    def __init__(
        self,
        events: Callable[[], Iterable[KeyEvent]],
        keymap: Mapping[str, tuple[int, float]] = DEFAULT_KEYMAP,
        deadman_key: str = "space",
        speed: float = 1.0,
    ) -> None:
        if deadman_key in keymap:
            raise TeleopError(
                f"KeyboardSource.deadman_key {deadman_key!r} is also a motion key; pick another"
            )
        for key, (axis, _) in keymap.items():
            if not 0 <= axis < 6:
                raise TeleopError(f"KeyboardSource.keymap[{key!r}] axis {axis}: use 0..5 (x y z rx ry rz)")
        self.events, self.keymap, self.deadman_key, self.speed = events, dict(keymap), deadman_key, speed
        self.held: set[str] = set()

    def poll(self) -> TeleopCommand:
        for ev in self.events():
            (self.held.add if ev.pressed else self.held.discard)(ev.key)
        twist = np.zeros(6)
        for key in self.held:
            if key in self.keymap:
                axis, sign = self.keymap[key]
                twist[axis] += sign * self.speed
        return TeleopCommand(np.clip(twist, -1.0, 1.0), self.deadman_key in self.held)


class ScriptedEvents:
    """A key-event source from a script: `script[i]` are the events delivered at the i-th poll."""

    def __init__(self, script: Mapping[int, Sequence[KeyEvent]]) -> None:
        self.script, self.polls = dict(script), 0

    def __call__(self) -> list[KeyEvent]:
        events = list(self.script.get(self.polls, ()))
        self.polls += 1
        return events


# --- the curriculum -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InterventionCurriculum:
    """Which interventions the operator may make per episode: `phases[i] = (first_episode, phase)`,
    sorted; phase "whole" (any step), "approach" (only while the estimated tip is more than
    `approach_gate` before the mouth), "none"."""

    phases: tuple[tuple[int, str], ...] = ((0, "whole"), (20, "approach"), (40, "none"))
    approach_gate: float = 0.001  # m

    def __post_init__(self) -> None:
        starts = [int(s) for s, _ in self.phases]
        if not self.phases or starts[0] != 0 or starts != sorted(starts):
            raise TeleopError(
                f"InterventionCurriculum.phases {self.phases}: start at episode 0, first episodes increasing"
            )
        bad = [p for _, p in self.phases if p not in PHASES]
        if bad:
            raise TeleopError(f"InterventionCurriculum phase(s) {bad}: use {list(PHASES)}")

    def phase(self, episode: int) -> str:
        current = self.phases[0][1]
        for start, name in self.phases:
            if episode >= start:
                current = name
        return current


def estimated_standoff(handoff: Handoff, world_T_cmd: Mat4) -> float:
    """Tip-to-mouth distance along the estimated port axis at the commanded pose, from the handoff's
    port and in-hand estimates (deploy inputs; positive before the mouth)."""
    port_T_tip = inv(handoff.world_T_port) @ world_T_cmd @ handoff.tcp_T_tip
    return -(float(port_T_tip[2, 3]) + handoff.entrance_depth)


@dataclass
class TeleopTakeover:
    """A teleoperation source as the rollout's takeover from step 0: it acts on the steps the deadman is
    held and the curriculum's `phase` allows, and declines (None) the others, when the actor acts."""

    source: TeleopSource
    phase: str = "whole"
    config: TeleopConfig = TeleopConfig()
    curriculum_gate: float = 0.001  # m: the "approach" phase's gate
    actor_bounded: bool = False
    handoff: Handoff | None = field(default=None, repr=False)

    def start(self, env: Any, handoff: Handoff) -> None:
        if self.phase not in PHASES:
            raise TeleopError(f"TeleopTakeover.phase {self.phase!r}: use {list(PHASES)}")
        self.handoff = handoff

    def allowed(self, world_T_cmd: Mat4) -> bool:
        if self.phase == "none":
            return False
        if self.phase == "approach":
            assert self.handoff is not None
            return estimated_standoff(self.handoff, world_T_cmd) > self.curriculum_gate
        return True

    def act(self, env: Any, obs: Mapping[str, Any]) -> NDArray[np.float64] | None:
        action = teleop_action(self.source.poll(), self.config)  # polled every step: drains the device
        if action is None or not self.allowed(env.commanded_world_T_tcp):
            return None
        return action

    def sync(self, world_T_cmd: Mat4) -> None:
        pass  # it reads the env's command every step


__all__ = [
    "DEFAULT_KEYMAP",
    "PHASES",
    "InterventionCurriculum",
    "KeyEvent",
    "KeyboardSource",
    "ScriptedEvents",
    "TeleopCommand",
    "TeleopConfig",
    "TeleopError",
    "TeleopSource",
    "TeleopTakeover",
    "estimated_standoff",
    "teleop_action",
]
