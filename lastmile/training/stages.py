"""Stage labels of the last mile from the privileged state (training only): the targets of a stage
classifier over the global observer's view (`calib.global_camera.SIDE_CAMERA`, a fixed side view of the board).

- `approach`: the tip more than `align_standoff` before the mouth;
- `align`: closing in, between that and the mouth plane;
- `search`: at the mouth plane (within `face_band`) but off the axis by more than the capture radius,
  the tip on the port face;
- `insert`: on the axis at the mouth, or past it.

`classify/record.py` stores these labels per recorded step and `classify/stage.py` fits the classifier.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insertkit.transforms import Mat4

STAGES = ("approach", "align", "search", "insert")


@dataclass(frozen=True)
class StageConfig:
    align_standoff: float = 0.005  # m before the mouth where the approach ends
    face_band: float = 0.0005  # m: within this of the mouth plane is at the face
    capture_radius: float = 0.0005  # m off the axis past which the tip does not fall in


def stage_label(tip_in_port: Mat4, entrance_depth: float, config: StageConfig = StageConfig()) -> str:
    """The stage of the true tip pose in the port frame (`cell.tip_in_port()`)."""
    standoff = -(float(tip_in_port[2, 3]) + entrance_depth)  # > 0 before the mouth
    lateral = float(np.hypot(tip_in_port[0, 3], tip_in_port[1, 3]))
    if standoff > config.align_standoff:
        return "approach"
    if standoff > config.face_band:
        return "align"
    if standoff >= -config.face_band and lateral > config.capture_radius:
        return "search"
    return "insert"


__all__ = ["STAGES", "StageConfig", "stage_label"]
