"""Run scored insertion episodes on the embedded workcell, one trial at a time or a batch in parallel.

An episode policy has `name` and `insert(cell) -> bool` (the challenge's `insert_cable`: return True
when done). The runner builds the cell from the trial and a seed, lets the policy drive it until it
returns, the insertion event fires, or the task's time limit passes, then scores it like the challenge.

The runner hands every policy the simulated `Workcell`, which is both `RobotIO` and `Oracle`. A deployable
policy (`DeployableEpisodePolicy`: the staged pipeline) takes it as `RobotIO`; a policy that needs the
simulator (`SimulatedEpisodePolicy`: the teacher reads the Oracle, the AIC bridge plays the challenge's
engine around the cell) says so by its type. The runner itself reads the truth to record and score the
trial, as the challenge's engine does.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Protocol

import yaml

from insertkit.board.config import ENGINE_SAMPLE_LIMITS, Trial, TrialSet, dump_trials
from insertkit.episodes import privileged
from insertkit.episodes.faults import Fault, inject
from insertkit.episodes.record import EpisodeRecord
from insertkit.robot_io import Oracle, RobotIO
from insertkit.scoring import score_trial
from insertkit.sim.trace import scoring_trace
from insertkit.sim.workcell import SimulationUnstableError, TaskTimeoutError, Workcell
from insertkit.sim.world import WorldOptions
from insertkit.transforms import inv, pose_to_dict


class DeployableEpisodePolicy(Protocol):
    """Drives the trial through what a real cell gives; the truth, where the cell has it, reaches it only
    through `oracle_of(cell)`, for diagnostics and labelled privileged parts (`episodes.staged`)."""

    @property
    def name(self) -> str: ...  # read-only: a class attribute or a property

    def insert(self, cell: RobotIO) -> bool: ...


class SimulatedEpisodePolicy(Protocol):
    """Needs the simulated cell itself: its Oracle (the teacher, `geometry_ctrl.teacher.TeacherCell`) or the
    simulator under it (`aic.run.AicEpisodePolicy`, the challenge's engine and controller around it)."""

    @property
    def name(self) -> str: ...

    def insert(self, cell: Workcell) -> bool: ...


# Both run here: the runner's cell is a Workcell, which is a RobotIO too.
EpisodePolicy = DeployableEpisodePolicy | SimulatedEpisodePolicy


@dataclass(frozen=True)
class RunOptions:
    grasp_noise: bool = True
    world: WorldOptions = WorldOptions()
    faults: tuple[Fault, ...] = ()  # injected sensor faults (episodes.faults), for robustness runs


def trial_document(trial: Trial) -> dict:
    """The trial in the engine's own YAML shape (scene + tasks), for the episode record."""
    doc = yaml.safe_load(dump_trials(TrialSet(ENGINE_SAMPLE_LIMITS, (trial,))))
    return doc["trials"][trial.name]


def new_record(trial: Trial, seed: int, policy: str, labels: list[str] | None = None) -> EpisodeRecord:
    """The record of a trial before it runs (status ok, nothing scored yet)."""
    task = trial.task
    return EpisodeRecord(
        trial=trial.name,
        seed=seed,
        policy=policy,
        plug_type=task.plug_type,
        target=f"{task.target_module_name}/{task.port_name}",
        task=dict(task.__dict__),
        board=trial_document(trial)["scene"],
        status="ok",
        privileged=list(labels or []),
    )


def failed_record(trial: Trial, seed: int, policy: str, exc: BaseException) -> EpisodeRecord:
    """An unscored (aborted) record of a trial that failed outside the episode's own handling (building
    its policy or cell): the batch records the reason and goes on."""
    return lost_record(trial, seed, policy, f"episode failed: {type(exc).__name__}: {exc}")


def lost_record(trial: Trial, seed: int, policy: str, reason: str) -> EpisodeRecord:
    """An unscored (aborted) record with `reason`, for a trial that gave no record of its own (it failed,
    ran past `--trial-timeout`, or its worker process died); its policy did not finish (Tier 1 lost)."""
    record = new_record(trial, seed, policy)
    record.status, record.abort_reason, record.policy_ok = "aborted", reason, False
    return record


def run_episode(
    trial: Trial, policy_factory: Callable[[], EpisodePolicy], seed: int, options: RunOptions | None = None
) -> EpisodeRecord:
    """One scored episode. Same trial, policy and seed give the same trajectory."""
    options = options or RunOptions()
    wall0 = time.perf_counter()
    policy = policy_factory()
    task = trial.task
    record = new_record(trial, seed, policy.name, privileged.of_policy(policy))
    cell = Workcell(trial, seed=seed, options=options.world, grasp_noise=options.grasp_noise)
    cell.time_limit = float(task.time_limit)
    fault_logs = inject(cell, options.faults)
    policy_ok, success = True, False
    try:
        success = bool(policy.insert(cell))
    except SimulationUnstableError as exc:
        record.status, record.abort_reason = "aborted", str(exc)
    except TaskTimeoutError:
        success = False  # the engine cancels the goal: no task end, so no Tier 3 and no bonuses
    except (Exception, SystemExit) as exc:  # a crashing policy (or one calling sys.exit) loses Tier 1
        policy_ok, record.abort_reason = False, f"policy raised {type(exc).__name__}: {exc}"
    duration = _duration(cell)
    record.duration_s = duration
    record.success_returned, record.policy_ok = success, policy_ok
    record.stage_times_s = dict(getattr(cell, "stage_times", {}))
    record_truth(record, cell)
    if record.status == "ok":
        record.arrays = cell.trace.arrays()
        try:
            trace = scoring_trace(cell, success, policy_ok, duration)
            record.d0_m = trace.d0_m
            record.score = score_trial(trace).to_dict()
        except Exception as exc:  # a sensor fault (NaN F/T) voids this trial, not the batch
            record.status, record.abort_reason = "aborted", f"not scored: {type(exc).__name__}: {exc}"
    diagnostics = getattr(policy, "diagnostics", None) or {}
    record.faults = [log.outcome(record, diagnostics) for log in fault_logs]
    cell.close()
    record.wall_time_s = time.perf_counter() - wall0
    return record


def record_truth(record: EpisodeRecord, truth: Oracle) -> None:
    """How the trial really ended, into `record`: the true port, the tip in it, the grasp, the off-limit
    contacts and the insertion event. Ground truth on purpose: the record is the engine's view, which
    scores against it; no policy reads it."""
    port = truth.port().world_T_port
    record.world_T_port = pose_to_dict(port)
    record.world_T_tip_final = pose_to_dict(truth.world_T_tip())
    record.tip_in_port_final = pose_to_dict(inv(port) @ truth.world_T_tip())
    record.grasp_tcp_T_tip = pose_to_dict(truth.tcp_T_tip_true)
    record.offlimit_contacts = [[t, a, b] for t, a, b in truth.offlimit_contacts[:20]]
    if truth.event is not None:
        record.insertion_event = f"{truth.event.module}/{truth.event.port}"
        record.insertion_correct = record.insertion_event == record.target


def _duration(cell: Workcell) -> float:
    """Episode seconds; MuJoCo resets its clock when the physics diverges, so an unstable episode ends at
    its last recorded cycle rather than at a negative time."""
    if cell.time >= 0.0:
        return cell.time
    return float(cell.trace.t[-1]) if cell.trace.t else 0.0


def worker_pool(workers: int, initializer: Callable[[], None] | None = None) -> ProcessPoolExecutor:
    """The batch's worker processes, spawned, not forked: a fork after torch (the parent checks the
    tracker's detector) or the renderer started their thread pools leaves the child waiting on locks no
    thread will release."""
    return ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=initializer
    )


def _run_one(args: tuple) -> EpisodeRecord:
    trial, factory, seed, options = args
    return run_episode(trial, factory, seed, options)


def run_batch(
    trials: Sequence[Trial],
    policy_factory: Callable[[], EpisodePolicy],
    seed: int,
    workers: int = 1,
    options: RunOptions | None = None,
    progress: Callable[[EpisodeRecord], None] | None = None,
) -> list[EpisodeRecord]:
    """Trial i runs with seed `seed + i`, so a parallel run gives the same records as a serial one."""
    jobs = [(trial, policy_factory, seed + i, options) for i, trial in enumerate(trials)]
    records: list[EpisodeRecord] = []
    if workers <= 1:
        for job in jobs:
            rec = _run_one(job)
            records.append(rec)
            if progress:
                progress(rec)
        return records
    with worker_pool(workers) as pool:
        for rec in pool.map(_run_one, jobs):
            records.append(rec)
            if progress:
                progress(rec)
    return records
