"""What ground truth a run read, as the labels every summary table and JSON carries.

A real cell knows the task (plug type, target module and port, the configured grasp), its calibration,
its hand's CAD and what its sensors measure; everything read from the simulator's true state is
privileged. Two labels cover what insertkit's runs read:

- `port truth`: the true port pose (the `truth` and `noisy` port estimators, the tracker's `oracle`
  keypoint detector, the `gt_pose` ablation, the teacher, the simulated handoffs of `insertkit train`);
- `plug truth`: the true grasp, i.e. the plug's pose in the hand (the `truth` plug-pose estimator, the
  teacher, the simulated handoffs of `insertkit train`).

An empty list means deployable: what a real cell could run. A policy says what it reads with a
`privileged` attribute (a tuple of these labels); the built-in episode policies are known by name.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from insertkit.robot_io import LABELS, PLUG_TRUTH, PORT_TRUTH  # defined beside the Oracle they name

# Episode policies that drive the whole trial from ground truth, by name (their classes live below
# `episodes` and need not know these labels).
EPISODE_POLICIES: dict[str, tuple[str, ...]] = {"teacher": LABELS}


def ordered(labels: Iterable[str]) -> list[str]:
    """The distinct labels, `port truth` before `plug truth`, any other after them in sorted order."""
    found = set(labels)
    return [lab for lab in LABELS if lab in found] + sorted(found - set(LABELS))


def of_policy(policy: Any) -> list[str]:
    """What an episode policy (or a staged pipeline) reads: its `privileged` attribute, else what its
    name is known to read (the teacher), else nothing."""
    declared = getattr(policy, "privileged", None)
    if declared is None:
        declared = EPISODE_POLICIES.get(str(getattr(policy, "name", "")), ())
    return ordered(declared)


def describe(labels: Iterable[str]) -> str:
    """One line for a table caption or a log: `privileged: port truth, plug truth`; '' when deployable."""
    labs = ordered(labels)
    return f"privileged: {', '.join(labs)}" if labs else ""


__all__ = ["EPISODE_POLICIES", "LABELS", "PLUG_TRUTH", "PORT_TRUTH", "describe", "of_policy", "ordered"]
