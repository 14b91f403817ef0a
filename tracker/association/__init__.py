"""Which detection belongs to which part: component instances and the board pose hypothesis.

Detections carry a keypoint type but no instance, and the eval gives only the task, not the layout, so the
tracker has to find the cards and the rail each one stands on. The method:

1. **Lift.** The board lies flat at a known height (tight z/roll/pitch priors), and every keypoint's height
   above the board top is fixed by the CAD whatever the board's x, y, yaw and the rail offsets are. So each
   detected pixel, in any single view, back-projects to one world point: its ray meets the plane at its
   type's height.
2. **Component instances.** Per component kind, a multi-instance RANSAC in the board plane: two lifted
   detections of different types propose an in-plane rigid pose of one card (or SC port), the pose with the
   most detections within ``plane_gate`` wins, is refined (2-D Procrustes) and its detections are removed;
   repeat until nothing has ``min_instance_support`` detections of ``min_instance_types`` types.
3. **Board pose.** A generalized Hough transform over (yaw, x, y) of the board: for each yaw on a grid
   over the prior range, every board-feature detection votes for the board origins that put it on a model
   point of its type (corners are unique, rail-stripe ends repeat on all 7 rails), and every component
   instance votes along the segment of origins that put it on one of its kind's rails within the translation
   and yaw limits. The best-voted hypotheses are refined and re-scored by explained detections; the winner
   fixes the rail of every instance (the rail index is never a continuous variable).
4. **Cross-view check.** Detections of the same (instance, keypoint) in three or more views are triangulated
   (``geometry.triangulate_many``: all keypoints at once); one whose reprojection disagrees by more than
   the pixel gate is dropped.

One file per step: ``lifting``, ``instances``, ``rails``, ``hough``, ``hypotheses`` (scoring, rivals),
``visibility`` (features a hypothesis should show), ``cross_view``; ``tables`` holds the CAD facts they share.
The result initializes the GTSAM fit (``graph.py``), which then re-associates by projection.
"""

from __future__ import annotations

from insertkit.tracker.association.cross_view import cross_view_outliers
from insertkit.tracker.association.hypotheses import (
    BoardHypothesis,
    ambiguous_rivals,
    assignment,
    board_hypothesis,
)
from insertkit.tracker.association.instances import Instance, find_instances
from insertkit.tracker.association.lifting import Lifted, lift
from insertkit.tracker.association.rails import RAIL_PITCHES, place_on_rail

__all__ = [
    "RAIL_PITCHES",
    "BoardHypothesis",
    "Instance",
    "Lifted",
    "ambiguous_rivals",
    "assignment",
    "board_hypothesis",
    "cross_view_outliers",
    "find_instances",
    "lift",
    "place_on_rail",
]
