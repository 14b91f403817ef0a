"""One trial of a challenge policy in the embedded cell, as the engine and the `aic_model` node run it.

`AicEpisodePolicy` is an insertkit episode policy (`insert(cell) -> bool`), so the episode runner builds
the cell, scores the trial with `insertkit.scoring` and writes the usual record, and batches run in
parallel like any other (`run_staged_batch`). Inside `insert` it makes the stand-ins visible, loads the
participant's class by its dotted name, constructs it with the node stand-in, sends the `InsertCable`
goal (`insert_cable(task, get_observation, move_robot, send_feedback)`) and returns the policy's result;
the cell's clock is the node's. A goal the time limit cancels ends as the engine's does (no task end).

`insert` takes the simulated `Workcell` itself, not `RobotIO`: this is the challenge's side (its engine,
`aic_model` node and controller), which steps the simulator and publishes its state; the participant's
policy sees only the messages, and the ground-truth TF frames only with `--ground-truth`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from insertkit.aic.bridge import BridgeOptions, CellBridge, GoalCanceled
from insertkit.aic.loader import forget, load_policy_class, on_path
from insertkit.aic.messages import InterfaceRegistry
from insertkit.aic.node import AicNode, PolicyLogger
from insertkit.aic.rostime import SimClock
from insertkit.aic.standins import visible
from insertkit.aic.tf import Buffer
from insertkit.api import Task
from insertkit.episodes.privileged import LABELS
from insertkit.sim.workcell import TaskTimeoutError, Workcell


def task_message(task: Task) -> Any:
    """The trial's `aic_task_interfaces/Task` goal (insertkit's `Task.name` is the message's `id`)."""
    from aic_task_interfaces.msg import Task

    return Task(
        id=str(task.name),
        cable_type=task.cable_type,
        cable_name=task.cable_name,
        plug_type=task.plug_type,
        plug_name=task.plug_name,
        port_type=task.port_type,
        port_name=task.port_name,
        target_module_name=task.target_module_name,
        time_limit=round(task.time_limit),
    )


def make_node(bridge: CellBridge, logger: PolicyLogger, ground_truth: bool) -> AicNode:
    """The node a policy is constructed with. Its clock and buffer reach the cell only through closures,
    so no attribute of the node leads to the simulator; the buffer has frames only with ground truth."""

    def now_s() -> float:
        bridge.enter()  # reading the clock is a call: the computation before it is charged
        t = bridge.now()
        bridge.leave()
        return t

    def sleep(seconds: float) -> None:
        bridge.enter()
        bridge.advance(seconds)
        bridge.leave()

    buffer = Buffer()
    if ground_truth:
        world_T = bridge.ground_truth_frames()

        def stamp() -> Any:
            from builtin_interfaces.msg import Time

            ns = round(bridge.now() * 1e9)
            return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

        buffer._connect(world_T, stamp)
    return AicNode(SimClock(now_s, sleep), logger, buffer)


@dataclass
class AicEpisodePolicy:
    """A challenge policy class (by dotted name) as an insertkit episode policy. See the module doc."""

    policy: str
    options: BridgeOptions = BridgeOptions()
    path: tuple[str, ...] = ()
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.policy

    @property
    def privileged(self) -> tuple[str, ...]:
        return LABELS if self.options.ground_truth else ()

    def insert(self, cell: Workcell) -> bool:
        cell.time_limit = None  # the bridge cancels the goal itself (GoalCanceled escapes `except Exception`)
        logger = PolicyLogger(lambda: cell.time, echo=self.options.echo_log)
        bridge = CellBridge(cell, self.options, lambda level, msg: getattr(logger, level)(msg))
        self.diagnostics.clear()
        wall = {"policy_init": 0.0, "insert_cable": 0.0}
        with on_path(self.path), visible(InterfaceRegistry()):
            import sys

            before = set(sys.modules)
            try:
                cls = load_policy_class(self.policy)
                node = make_node(bridge, logger, self.options.ground_truth)
                w0 = time.perf_counter()
                policy = cls(node)
                wall["policy_init"] = time.perf_counter() - w0
                result = self._send_goal(policy, bridge, task_message(cell.task), logger, wall)
            finally:
                forget(self.policy, before)
                self.diagnostics.update(
                    bridge={**bridge.stats.to_json(), "dropped_targets": bridge.controller.dropped_targets},
                    wall_s=wall,
                    log=logger.lines,
                    log_lines=len(logger.lines),
                )
        return result

    @staticmethod
    def _send_goal(policy: Any, bridge: CellBridge, task: Any, logger: PolicyLogger, wall: dict) -> bool:
        def get_observation() -> Any:
            bridge.enter()
            obs = bridge.observation()
            bridge.leave()
            return obs

        def move_robot(motion_update: Any = None, joint_motion_update: Any = None) -> bool:
            bridge.enter()
            ok = bridge.move_robot(motion_update, joint_motion_update)
            bridge.leave()
            return ok

        def send_feedback(feedback: str) -> None:
            bridge.enter()
            bridge.send_feedback(feedback)
            bridge.leave()

        w0 = time.perf_counter()
        bridge.leave()  # the clock charges the policy's computation from here
        try:
            result = policy.insert_cable(
                task=task, get_observation=get_observation, move_robot=move_robot, send_feedback=send_feedback
            )
            bridge.enter()  # the time the policy spent after its last call, until it returned
        except GoalCanceled as exc:
            logger.info(f"goal canceled by the engine: {exc}")
            raise TaskTimeoutError(str(exc)) from None
        finally:
            wall["insert_cable"] = time.perf_counter() - w0
        if result is None:
            logger.warn("insert_cable() returned None. Assuming False...")
            result = False
        return bool(result)


@dataclass(frozen=True)
class AicFactory:
    """Zero-argument, picklable factory of an AicEpisodePolicy (batch workers rebuild it)."""

    policy: str
    options: BridgeOptions = BridgeOptions()
    path: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return self.policy

    def __call__(self) -> AicEpisodePolicy:
        return AicEpisodePolicy(self.policy, self.options, self.path)


def check_policy(policy: str, path: tuple[str, ...] = ()) -> type:
    """Load the policy once (and forget it) so a bad name or an unsupported import fails before any
    trial runs, as one line."""
    import sys

    with on_path(path), visible(InterfaceRegistry()):
        before = set(sys.modules)
        try:
            return load_policy_class(policy)
        finally:
            forget(policy, before)
