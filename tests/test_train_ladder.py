"""The evaluation ladder and the experts of training: plugin rungs on the ladder's trials (`axial_base`,
`geometric`, `search`), a teacher in shadow labelling the learner's states, DAgger rounds, and `gt_pose` run
in the staged pipeline, labelled privileged.

Real parts: the MuJoCo workcell, the classical plugins, tiny networks (`tiny` in tests/test_train.py)."""

import dataclasses
import json

import numpy as np
import pytest

from insertkit.lastmile.learned import KINDS, BaseConfig, Featurizer
from insertkit.lastmile.training.rollout import Rollout
from insertkit.lastmile.training.train import TrainConfig, Trainer, TrainingError
from tests.test_train import tiny


def test_a_plugin_rung_runs_on_the_ladder_trials_and_gains_must_be_the_envs(tmp_path):
    from insertkit.geometry_ctrl.impedance import ImpedanceGains
    from insertkit.lastmile.search import SpiralSearch
    from insertkit.lastmile.training.rollout import PluginTakeover

    cfg = tiny(max_episode_steps=160, eval_episodes=1, ladder_rungs=("axial_base", "search"))
    trainer = Trainer(cfg, tmp_path / "rungs")
    lad = trainer.ladder()
    assert list(lad)[-2:] == ["axial_base", "search"] and lad["search"]["n"] == 1
    soft = SpiralSearch(gains=ImpedanceGains.uniform(300.0, 10.0, 50.0, 1.0))
    with pytest.raises(ValueError, match="env's gains"):
        trainer.rollout.episode(
            0,
            lambda x: np.zeros(6),
            Featurizer(KINDS["residual_sac"], cfg.base),
            1,
            intervene_after=0,
            takeover=lambda: PluginTakeover(soft),
        )


def test_a_teacher_in_shadow_labels_the_learners_states(tmp_path):
    """Driven along the teacher's own episode, the shadow teacher labels every step with exactly the
    action it took there (it is told the executed command); driven by the bare base, its labels are
    its corrections, not what was executed."""
    from insertkit.lastmile.search import SpiralSearch
    from insertkit.lastmile.training.rollout import PluginTakeover

    base = BaseConfig(residual_scale=1.0)
    ro = Rollout(dataclasses.replace(tiny().env_config(), max_steps=160), (0.0003, 0.005))
    feat = Featurizer(KINDS["residual_sac"], base)
    search = lambda: PluginTakeover(SpiralSearch())
    own = ro.episode(3, lambda x: np.zeros(6), feat, 5, intervene_after=0, takeover=search)
    replay = iter([t[1] for t in own.transitions])
    shadowed = ro.episode(3, lambda x: next(replay), feat, 5, shadow=search)
    np.testing.assert_allclose(
        np.stack([t[1] for t in shadowed.transitions]), np.stack([t[1] for t in own.transitions]), atol=1e-6
    )
    bare = ro.episode(3, lambda x: np.zeros(6), feat, 5, shadow=search)
    labels = np.stack([t[1] for t in bare.transitions])
    assert np.abs(labels).max() > 0.05  # executed: all zeros

    class Unsynced(PluginTakeover):
        def sync(self, world_T_cmd):  # believes its own commands were executed
            pass

    unsynced = ro.episode(3, lambda x: np.zeros(6), feat, 5, shadow=lambda: Unsynced(SpiralSearch()))
    assert np.abs(np.stack([t[1] for t in unsynced.transitions]) - labels).max() > 0.05
    ro.close()


def test_dagger_rounds_label_the_clone_and_leave_the_prior_alone(tmp_path):
    from insertkit.lastmile.training.dagger import DaggerConfig, DaggerError, aggregate

    cfg = tiny(
        expert_prior=1,
        prior_policy="search",
        base=BaseConfig(residual_scale=1.0),
        max_episode_steps=160,
        eval_episodes=0,
        steps=1,
        warm_start=dataclasses.replace(tiny().warm_start, actor_steps=20),
        dagger=DaggerConfig(rounds=2, episodes=1, updates=5),
    )
    trainer = Trainer(cfg, tmp_path / "dagger")
    n_prior = len(trainer.prior)
    trainer.run()
    log = json.loads((tmp_path / "dagger" / "warm_start.json").read_text())["dagger"]
    assert [row["round"] for row in log] == [0, 1]
    assert 0 < log[0]["labels"] < log[1]["labels"] <= 2 * 160  # one clone episode a round, aggregated
    assert len(trainer.prior) == n_prior  # labels are not executed actions: never in the critic's prior
    assert (tmp_path / "dagger" / "dagger.png").stat().st_size > 0
    both = aggregate(
        trainer.prior,
        [
            (
                trainer.prior.gather(np.array(0))["obs"],
                np.ones(6),
                0.0,
                trainer.prior.gather(np.array(0))["obs"],
                False,
                False,
            )
        ],
    )
    assert len(both) == n_prior + 1 and np.all(both.column("action")[-1] == 1.0)
    with pytest.raises(DaggerError, match="episodes"):
        DaggerConfig(rounds=1, episodes=0)
    with pytest.raises(TrainingError, match="dagger-rounds"):
        Trainer(dataclasses.replace(tiny(), dagger=DaggerConfig(rounds=1)), tmp_path / "noprior")


def test_the_ladder_names_the_axial_base_and_runs_the_geometric_plugin(tmp_path, monkeypatch):
    """The rung that runs the residual's base descent alone is `axial_base`; `geometric` is the plugin."""
    import insertkit.lastmile.training.train as train_mod

    made = []
    real = train_mod.plugin_takeover
    monkeypatch.setattr(
        train_mod, "plugin_takeover", lambda name, options=(): made.append(name) or real(name, options)
    )
    assert TrainConfig().ladder_rungs == ("axial_base", "initial", "trained")
    lad = Trainer(
        tiny(eval_episodes=1, ladder_rungs=("axial_base", "geometric")), tmp_path / "rungs"
    ).ladder()
    assert {"axial_base", "geometric"} <= set(lad) and lad["geometric"]["n"] == 1
    # The plugin is checked at construction and run on its rung; the base is no plugin.
    assert made.count("geometric") == 2 and "axial_base" not in made


def test_gt_pose_in_the_staged_pipeline_reads_the_true_port_labelled_privileged(
    tmp_path, monkeypatch, sample_trials
):
    """In the staged pipeline gt_pose is handed the true port (its correction input is the estimate's
    error, not the estimate compared with itself: zero), and the run says `privileged: port truth`."""
    from insertkit.episodes.staged import staged_factory
    from insertkit.episodes.staged_batch import run_staged_batch
    from insertkit.lastmile.learned import GT_FINE_SCALE, GTPosePolicy, PortTruthMissingError

    Trainer(tiny("gt_pose", steps=1, eval_episodes=0), tmp_path / "run").run()
    deploy = tmp_path / "run" / "deploy"
    with pytest.raises(PortTruthMissingError, match="privileged"):
        GTPosePolicy(path=deploy).act({})
    seen = []
    real = GTPosePolicy.actor_action
    monkeypatch.setattr(
        GTPosePolicy, "actor_action", lambda self, x: seen.append(x["gt"].copy()) or real(self, x)
    )
    factory = staged_factory(
        "gt_pose",
        estimator="noisy",
        plug_pose="nominal",
        handoff=0.01,
        time_cap=0.2,
        lastmile_options={"path": str(deploy)},
    )
    (res,) = run_staged_batch([sample_trials.trials[2]], factory, seed=4)
    assert res.record.privileged == ["port truth"] and res.diagnostics["pipeline"]["privileged"] == [
        "port truth"
    ]
    fine = np.stack(seen)[:, 6:] * np.asarray(GT_FINE_SCALE)  # the true port in the estimate's frame
    assert len(seen) >= 2 and np.abs(fine).max() > 0
    np.testing.assert_allclose(
        np.linalg.norm(fine[:, :3], axis=1) * 1e3, res.diagnostics["port_estimate"]["pos_err_mm"], rtol=1e-3
    )
