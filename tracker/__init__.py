"""insertkit.tracker: keypoints -> triangulation -> CAD-constrained GTSAM fit -> temporal aggregation ->
the target port's pose and covariance.

The episode runner's entry points::

    from insertkit.tracker import Tracker, LearnedDetector, tracker_cameras

    cams = tracker_cameras()                      # or tracker_cameras("calib.yaml", expect_size=(1152, 1024))
    tracker = Tracker(cams, detector=LearnedDetector(cams))
    tracker.set_focus("nic_card_mount_3", "sfp_port_0")
    result = tracker.update(images, world_T_tcp)  # or a dict of Detection per camera
    world_T_port, cov6 = result.port("nic_card_mount_3", "sfp_port_0")

Submodules import lazily here so that ``import insertkit.tracker`` stays cheap (torch loads only with the
learned detector).
"""

from __future__ import annotations

from typing import Any

_EXPORTS = {
    "Tracker": "insertkit.tracker.tracker",
    "TrackResult": "insertkit.tracker.tracker",
    "ComponentEstimate": "insertkit.tracker.tracker",
    "TrackerConfig": "insertkit.tracker.config",
    "Detection": "insertkit.tracker.detection",
    "OracleDetector": "insertkit.tracker.oracle",
    "OracleConfig": "insertkit.tracker.oracle",
    "LearnedDetector": "insertkit.tracker.learned",
    "LearnedConfig": "insertkit.tracker.learned",
    "tracker_cameras": "insertkit.tracker.calibration",
    "IcpConfig": "insertkit.tracker.icp",
    "IcpReport": "insertkit.tracker.icp",
    "refine_port": "insertkit.tracker.icp",
}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'insertkit.tracker' has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
