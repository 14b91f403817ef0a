"""`insertkit.aic.StagedPolicy`: insertkit's staged pipeline as a challenge policy, through the callbacks only.

The default run checks its configuration and that it cannot reach ground truth (a privileged estimator
fails: the callbacks give none). A whole insertion through the bridge is slow (~1 min of wall time):
`python -m pytest tests/test_aic_staged.py -m slow`; the 40-trial figure is a documented command
(docs/aic.md)."""

from __future__ import annotations

import pytest

from insertkit.aic.bridge import BridgeOptions
from insertkit.aic.run import AicFactory
from insertkit.episodes.runner import RunOptions, run_episode
from insertkit.sim.world import WorldOptions

POLICY = "insertkit.aic.StagedPolicy"


def run(trial, tmp_path, monkeypatch, config: str, seed: int = 0, scale: float = 0.1, **options):
    path = tmp_path / "staged.yaml"
    path.write_text(config)
    monkeypatch.setenv("INSERTKIT_AIC_CONFIG", str(path))
    made = []

    def make():
        made.append(AicFactory(POLICY, BridgeOptions(**options))())
        return made[-1]

    rec = run_episode(trial, make, seed, RunOptions(world=WorldOptions(camera_scale=scale)))
    return rec, made[0].diagnostics


def test_a_privileged_estimator_finds_no_ground_truth_through_the_callbacks(
    sample_trials, tmp_path, monkeypatch
):
    rec, _ = run(sample_trials.trials[0], tmp_path, monkeypatch, "estimator: truth\n", time_limit_s=2.0)
    assert not rec.policy_ok and rec.score["tier1"] == 0.0
    assert "EstimatorUnavailableError" in rec.abort_reason and "reads ground truth" in rec.abort_reason


def test_a_bad_configuration_names_the_known_keys(sample_trials, tmp_path, monkeypatch):
    rec, _ = run(sample_trials.trials[0], tmp_path, monkeypatch, "lastmille: search\n", time_limit_s=1.0)
    assert not rec.policy_ok and "unknown key(s) ['lastmille']" in rec.abort_reason
    assert "lastmile" in rec.abort_reason


@pytest.mark.slow
def test_staged_policy_inserts_through_the_bridge(sample_trials, tmp_path, monkeypatch):
    """An SC trial, deployable pipeline (learned tracker, vision plug pose, search), full-size images."""
    rec, diag = run(sample_trials.trials[2], tmp_path, monkeypatch, "lastmile: search\n", seed=1, scale=1.0)
    assert rec.policy_ok and rec.success_returned and rec.privileged == []
    assert rec.score["tier3_kind"] == "full" and rec.score["contact_penalty"] == 0
    stages = rec.stage_times_s
    assert {"estimate", "approach", "lastmile"} <= set(stages)  # its stages, sent as feedback
    assert stages["approach"] > stages["estimate"] + 0.05  # perception cost task time (wall time charged)
    assert diag["bridge"]["images_rendered"] > 0
