"""The scoring input of a workcell episode (`insertkit.scoring.TrialTrace`) from the live cell: shared by
the episode runner and the last-mile training harness, so both score the same way."""

from __future__ import annotations

import numpy as np

from insertkit.api import Task
from insertkit.scoring import InsertionOutcome, TrialTrace, insertion_outcome
from insertkit.sim.workcell import InsertionEvent, Workcell
from insertkit.transforms import translation


def insertion_of(event: InsertionEvent | None, task: Task) -> InsertionOutcome:
    """What a cell's insertion event (None: none fired) is for its task: the target port or a wrong one.
    The one classification the scorer's trace, the last-mile env and the demos recorder use."""
    fired = None if event is None else (event.module, event.port)
    return insertion_outcome(fired, (task.target_module_name, task.port_name))


def scoring_trace(cell: Workcell, success: bool, policy_ok: bool, duration: float) -> TrialTrace:
    """What the challenge scores of a cell's episode so far: its trace arrays, the final tip and port,
    the insertion outcome, off-limit contacts; `success` is whether the policy returned success."""
    a = cell.trace.arrays()
    port = cell.port().world_T_port
    entrance = port @ translation(0, 0, -cell.entrance_depth())
    outcome = insertion_of(cell.event, cell.task)
    return TrialTrace(
        plug_type=cell.plug_type,
        policy_ok=policy_ok,
        success_returned=success,
        duration_s=duration,
        d0_m=float(np.linalg.norm(cell.world_T_tip_start[:3, 3] - port[:3, 3])),
        world_p_tip_end=cell.world_T_tip()[:3, 3],
        world_p_port_end=port[:3, 3],
        world_p_entrance_end=entrance[:3, 3],
        insertion=outcome,
        t_vel=a["t"],
        tcp_vel=a["tcp_vel"],
        tcp_pos=a["tcp_pos"],
        t_force=a["t_force"],
        force=a["force"],
        off_limit_contact=bool(cell.offlimit_contacts),
    )
