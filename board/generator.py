"""Seeded random trials inside a :class:`~insertkit.board.limits.BoardLimits` (default
:data:`~insertkit.board.limits.GENERATOR_LIMITS`): :func:`random_trial`, :func:`random_trial_set`.
"""

from __future__ import annotations

import numpy as np

from .exceptions import UnknownNameError
from .limits import (
    BOARD_PITCH,
    BOARD_ROLL,
    BOARD_X_RANGE,
    BOARD_Y_RANGE,
    BOARD_YAW_RANGE,
    BOARD_Z,
    GENERATOR_LIMITS,
    NIC_YAW_LIMIT,
    NOMINAL_CABLE_RPY,
    NOMINAL_GRIPPER_OFFSET,
    BoardLimits,
)
from .names import (
    _MODULE_PLUG,
    ALL_RAILS,
    CABLE_TYPE_FOR_PLUG,
    HOME_JOINT_POSITIONS,
    MODULE_PORTS,
    MOUNT_RAILS,
    NIC_RAILS,
    PLUG_NAMES,
    PLUG_TYPES,
    SC_RAILS,
)
from .trial import BoardConfig, CableConfig, Pose6, RailEntity, Task, Trial, TrialSet
from .trial_write import engine_scoring_section

__all__ = ["random_trial", "random_trial_set"]


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(min(max(rng.uniform(lo, hi), lo), hi))


def random_trial(
    rng: np.random.Generator,
    plug_type: str | None = None,
    limits: BoardLimits = GENERATOR_LIMITS,
    name: str = "trial_1",
) -> Trial:
    """A random trial within ``limits`` (default :data:`GENERATOR_LIMITS`, see there for why).

    Board x, y, yaw uniform in :data:`BOARD_X_RANGE`, :data:`BOARD_Y_RANGE`, :data:`BOARD_YAW_RANGE`
    (z, roll, pitch fixed); 1-5 NIC cards on distinct random rails (translation uniform in
    ``limits.nic_rail``, yaw uniform in +-10 deg); 1-2 SC ports (translation in ``limits.sc_rail``, yaw 0);
    each mount rail present with probability 1/2 (translation in ``limits.mount_rail``). The target is a
    random present module of ``plug_type`` (``None``: sfp or sc with equal odds), with a random port on a
    NIC card. One cable ``cable_0`` at the nominal grasp; one task ``task_1``, time limit 180 s. The same
    generator state gives the same trial.
    """
    if plug_type is not None and plug_type not in PLUG_TYPES:
        raise UnknownNameError("plug_type", plug_type, PLUG_TYPES)
    pose = Pose6(
        _uniform(rng, *BOARD_X_RANGE),
        _uniform(rng, *BOARD_Y_RANGE),
        BOARD_Z,
        BOARD_ROLL,
        BOARD_PITCH,
        _uniform(rng, *BOARD_YAW_RANGE),
    )
    rails = {r: RailEntity.absent() for r in ALL_RAILS}
    n_nic = int(rng.integers(1, len(NIC_RAILS) + 1))
    for i in sorted(int(i) for i in rng.choice(len(NIC_RAILS), size=n_nic, replace=False)):
        t = _uniform(rng, limits.nic_rail.min_translation, limits.nic_rail.max_translation)
        yaw = _uniform(rng, -NIC_YAW_LIMIT, NIC_YAW_LIMIT)
        rails[NIC_RAILS[i]] = RailEntity(True, f"nic_card_{i}", t, 0.0, 0.0, yaw)
    n_sc = int(rng.integers(1, len(SC_RAILS) + 1))
    for i in sorted(int(i) for i in rng.choice(len(SC_RAILS), size=n_sc, replace=False)):
        t = _uniform(rng, limits.sc_rail.min_translation, limits.sc_rail.max_translation)
        rails[SC_RAILS[i]] = RailEntity(True, f"sc_mount_{i}", t, 0.0, 0.0, 0.0)
    for rail in MOUNT_RAILS:
        if rng.random() < 0.5:
            t = _uniform(rng, limits.mount_rail.min_translation, limits.mount_rail.max_translation)
            rails[rail] = RailEntity(True, rail.replace("_rail", ""), t, 0.0, 0.0, 0.0)
    board = BoardConfig(pose, rails)

    plug = plug_type if plug_type is not None else ("sfp" if rng.random() < 0.5 else "sc")
    candidates = [m for m in board.present_modules() if _MODULE_PLUG[m] == plug]
    module = candidates[int(rng.integers(len(candidates)))]
    ports = MODULE_PORTS[module]
    port = ports[int(rng.integers(len(ports)))] if len(ports) > 1 else ports[0]
    cable = CableConfig(
        "cable_0", NOMINAL_GRIPPER_OFFSET[plug], *NOMINAL_CABLE_RPY, True, CABLE_TYPE_FOR_PLUG[plug]
    )
    task = Task("task_1", "sfp_sc", cable.name, plug, PLUG_NAMES[plug], plug, port, module, 180.0)
    return Trial(name=name, board=board, cables={cable.name: cable}, tasks=(task,))


def random_trial_set(
    seed: int,
    n: int,
    plug_type: str | None = None,
    limits: BoardLimits = GENERATOR_LIMITS,
) -> TrialSet:
    """``n`` random trials ``trial_1..trial_n`` from ``np.random.default_rng(seed)``, with the sample's
    home joints, ``task_board_limits = limits`` and the sample's ``scoring`` block, ready for
    :func:`save_trials`."""
    if n < 1:
        raise ValueError(f"random_trial_set needs n >= 1, got {n}")
    rng = np.random.default_rng(seed)
    trials = tuple(random_trial(rng, plug_type, limits, name=f"trial_{i + 1}") for i in range(n))
    return TrialSet(limits, trials, HOME_JOINT_POSITIONS, {"scoring": engine_scoring_section()})
