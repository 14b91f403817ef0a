"""Batches of staged episodes with each policy's diagnostics (`run_staged_batch`): serial, in a spawned
worker pool, or each trial in a watched worker (`trial_timeout`); resumable from finished results and
interruptible, the finished results carried by the `Interrupted` exception. Works for any episode policy;
`episodes.staged` builds the staged one."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import as_completed
from dataclasses import dataclass
from typing import Any

# The pipeline, imported with this module: a watched worker loads it at start-up (which the deadline does
# not count, `episodes.watchdog`), not when it unpickles its first trial's factory.
import insertkit.episodes.staged  # noqa: F401  (see above)
from insertkit.board.config import Trial
from insertkit.episodes.interrupt import Interrupted, worker_signals
from insertkit.episodes.record import EpisodeRecord
from insertkit.episodes.runner import RunOptions, failed_record, lost_record, run_episode, worker_pool
from insertkit.episodes.watchdog import run_watched


@dataclass
class StagedResult:
    record: EpisodeRecord
    diagnostics: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        return {**self.record.to_json(), "staged": self.diagnostics}


def _run_one(args: tuple) -> StagedResult:
    trial, factory, seed, options = args
    made: list[Any] = []

    def make() -> Any:
        made.append(factory())
        return made[-1]

    try:
        rec = run_episode(trial, make, seed, options)
    except (Exception, SystemExit) as exc:  # e.g. the policy's constructor: this trial fails, not the batch
        rec = failed_record(trial, seed, getattr(factory, "name", "policy"), exc)
    diag = dict(getattr(made[0], "diagnostics", {})) if made else {}
    if diag:
        diag["lastmile_policy"] = rec.policy
    return StagedResult(rec, diag)


def _lost(job: tuple, reason: str) -> StagedResult:
    trial, factory, seed, _ = job
    return StagedResult(lost_record(trial, seed, getattr(factory, "name", "policy"), reason), {})


def run_staged_batch(
    trials: Sequence[Trial],
    policy_factory: Callable[[], Any],
    seed: int,
    workers: int = 1,
    options: RunOptions | None = None,
    progress: Callable[[StagedResult], None] | None = None,
    done: Mapping[int, StagedResult] | None = None,
    trial_timeout: float | None = None,
) -> list[StagedResult]:
    """`run_batch` that also returns each policy's diagnostics (handoff offsets, estimate errors, the
    last-mile log). Trial i runs with seed `seed + i`; a parallel run equals a serial one. Works for any
    episode policy (those without `diagnostics` get an empty dict).

    `done` holds results already finished (by trial index, from a resumed journal): those trials are not
    run again. `progress` is called with each newly finished result as it finishes (in completion order
    with workers). On `Interrupted` (episodes.interrupt) no trial is launched any more, running workers are
    stopped, and the exception carries the finished results in trial order.

    `trial_timeout` (s of wall time): each trial runs in a spawned worker process that is killed when
    the trial runs longer (`episodes.watchdog`); its record is aborted with the reason, the batch goes on."""
    jobs = [(trial, policy_factory, seed + i, options) for i, trial in enumerate(trials)]
    slots: list[StagedResult | None] = [None] * len(jobs)
    for i, res in (done or {}).items():
        slots[i] = res
    todo = [i for i, res in enumerate(slots) if res is None]

    def finish(i: int, res: StagedResult) -> None:
        slots[i] = res
        if progress:
            progress(res)

    try:
        if trial_timeout is not None:
            run_watched(jobs, todo, workers, trial_timeout, _run_one, finish, _lost)
        elif workers <= 1:
            for i in todo:
                finish(i, _run_one(jobs[i]))
        else:
            _run_parallel(jobs, todo, workers, finish)
    except Interrupted as exc:
        exc.results = [r for r in slots if r is not None]
        raise
    return [r for r in slots if r is not None]


def _run_parallel(
    jobs: list[tuple], todo: list[int], workers: int, finish: Callable[[int, StagedResult], None]
) -> None:
    pool = worker_pool(workers, initializer=worker_signals)
    try:
        futures = {pool.submit(_run_one, jobs[i]): i for i in todo}
        for fut in as_completed(futures):
            finish(futures[fut], fut.result())
    except BaseException:
        # Interrupted (or a failure): no queued trial starts, and the running ones are not waited for.
        procs = list((getattr(pool, "_processes", None) or {}).values())  # shutdown forgets them
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.kill()
        raise
    pool.shutdown()


__all__ = ["StagedResult", "run_staged_batch"]
