"""`insertkit train`'s ladder rungs through the staged pipeline: the deployable handoff.

`StagedRungs` is what `Trainer(..., staged=)` is handed (the trainer sits below the episodes layer and
cannot import the pipeline): it runs one rung's plugin with `staged_factory` and `run_staged_batch`,
exactly as `insertkit episode --policy NAME` does, with the deployable estimators by default, and says
which estimators the pipeline recorded and what ground truth it read.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from insertkit.episodes.privileged import ordered
from insertkit.episodes.staged import StagedConfig, staged_factory
from insertkit.episodes.staged_batch import StagedResult, run_staged_batch
from insertkit.lastmile.training.ladder import RungEpisode, RungRequest, RungRun


@dataclass(frozen=True)
class StagedRungs:
    """Runs a `RungRequest` in the staged pipeline; `workers` parallel processes (parallel == serial)."""

    estimator: str = StagedConfig.estimator
    plug_pose: str = StagedConfig.plug_pose
    workers: int = 1

    def __call__(self, request: RungRequest, tick: Callable[[int], None] | None = None) -> RungRun:
        """The rung's episodes; `tick(n)` after each, n finished so far."""
        factory = staged_factory(
            request.lastmile,
            estimator=self.estimator,
            plug_pose=self.plug_pose,
            handoff=request.handoff,
            time_cap=request.time_cap,
            image_size=request.image_size,
            lastmile_options=dict(request.options),
        )
        done = [0]

        def finished(_result: StagedResult) -> None:
            done[0] += 1
            if tick is not None:
                tick(done[0])

        results = run_staged_batch(
            list(request.trials), factory, request.seed, self.workers, progress=finished
        )
        episodes = []
        for res in results:
            rec = res.record
            if rec.score is None:
                episodes.append(RungEpisode(rec.plug_type, 0.0, rec.status, rec.abort_reason or rec.status))
            else:
                score = rec.score
                episodes.append(
                    RungEpisode(
                        rec.plug_type, float(score["tier3"]), score["tier3_kind"], total=float(score["total"])
                    )
                )
        # What the pipelines recorded they ran (one pipeline per rung: the first trial that got that far).
        pipeline = next((r.diagnostics["pipeline"] for r in results if "pipeline" in r.diagnostics), None)
        estimators = (
            {"estimator": pipeline["estimator"], "plug_pose": pipeline["plug_pose"]}
            if pipeline is not None
            else {"estimator": self.estimator, "plug_pose": self.plug_pose}
        )
        return RungRun(episodes, estimators, ordered(lab for r in results for lab in r.record.privileged))
