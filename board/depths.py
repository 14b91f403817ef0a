"""Entrance depths of the ports, per plug type: the one definition the CAD, the workcell, the rewards and
the challenge's scorer share (../shared/reference/aic_task_board.md).

A module of plain constants, apart from `cad.py`, because `insertkit.scoring` needs them and must import
without trimesh (and the simulator): the scorer runs where only numpy is installed.
"""

from __future__ import annotations

SFP_ENGAGEMENT = 0.0458  # SFP: mouth (entrance) frame to port frame, 45.8 mm
SC_ENGAGEMENT = 0.01564  # SC: entrance (top face) to port base frame, 15.64 mm

ENTRANCE_DEPTH = {"sfp": SFP_ENGAGEMENT, "sc": SC_ENGAGEMENT}
